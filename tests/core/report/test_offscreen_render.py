"""Off-screen rendering: not blank, ostium drawn, rigid-motion invariant, reused window = new window."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laa_core import render
from laa_core.io.mesh import TriMesh

from tests.core.report.report_fixtures import cheap_laa


@pytest.fixture(scope="module")
def laa():
    return cheap_laa(1, 0)


def test_views_are_not_blank_and_show_the_ostium(laa):
    imgs = render.render_views(laa, size=(120, 120))
    assert len(imgs) == 3 and all(im.shape == (120, 120, 3) and im.dtype == np.uint8 for im in imgs)
    for im in imgs:
        assert render.image_variance(im) > 500
    red = [np.mean((im[..., 0] > 150) & (im[..., 1] < 80) & (im[..., 2] < 80)) for im in imgs]
    assert red[2] > 0.003                      # the ostium contour seen face on
    plain = render.render_mesh(laa, view="ostium", size=(120, 120), show_ostium=False)
    assert np.mean((plain[..., 0] > 150) & (plain[..., 1] < 80) & (plain[..., 2] < 80)) < red[2] / 5


def test_canonical_frame_makes_images_rigid_invariant(laa):
    R = Rotation.from_euler("xyz", [40, -70, 15], degrees=True).as_matrix()
    moved = TriMesh(laa.verts @ R.T + [30.0, -12.0, 100.0], laa.faces)
    a = render.thumbnail(laa, size=100).astype(float)
    b = render.thumbnail(moved, size=100).astype(float)
    assert np.mean(np.abs(a - b) > 40) < 0.01


def test_reused_window_matches_a_new_one(laa):
    other = cheap_laa(3, 1)
    batch = render.thumbnails([laa, other, laa], size=90)
    assert np.array_equal(batch[1], render.thumbnail(other, size=90))
    assert np.array_equal(batch[0], batch[2])


def test_bad_view():
    with pytest.raises(ValueError, match="unknown view"):
        render.render_mesh(cheap_laa(0, 0), view="top")
