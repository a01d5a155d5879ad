"""The production ``laa`` preset (what every real cohort uses) once, on a small pair of tubes.

The other matcher tests use the fast ``test`` preset; this one checks that the preset the users
run gives a distance that behaves like one: ~0 for a shape and itself, the same after a rigid
motion of one shape (the preset aligns first), growing with the deformation, and consistent
with its own path (distance² = path energy; the path starts on the source)."""
from __future__ import annotations

import numpy as np
import pytest

from laa_core.elastic import get_preset, match, preset_key
from laa_core.elastic.shapes import tube
from laa_core.io.mesh import TriMesh


def _rotation(deg_z=35.0, deg_x=20.0):
    a, b = np.radians(deg_z), np.radians(deg_x)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return Rz @ Rx


def test_laa_preset_on_a_small_pair():
    v, f = tube(12, 10)                                    # 121 vertices: a few seconds per match
    a = TriMesh(v, f)
    b = TriMesh(v * np.array([1.0, 1.0, 1.25]), f)         # 25 % longer
    c = TriMesh(v * np.array([1.0, 1.0, 1.6]), f)          # 60 % longer
    preset = get_preset("laa")
    assert len(preset.stages) >= 2                          # the multi-resolution schedule runs
    r_ab = match(a, b, preset="laa")
    assert r_ab.params["preset_key"] == preset_key("laa") and r_ab.iterations > 0
    # every stage ran but those the schedule skips for a source this small (``skip_below``
    # faces; the last stage always runs)
    last = len(preset.stages) - 1
    ran = [k for k, st in enumerate(preset.stages)
           if not (st.skip_below is not None and a.faces.shape[0] < st.skip_below and k < last)]
    assert len(r_ab.params["stages"]) == len(ran) >= 2
    assert r_ab.distance > 0 and r_ab.energy == pytest.approx(r_ab.distance ** 2, rel=1e-5)
    path = np.asarray(r_ab.path)
    assert path.shape[1:] == (a.n_verts, 3) and np.all(np.isfinite(path))
    # the path starts on the source (up to the preset's rigid alignment of the source frame)
    start = path[0] - path[0].mean(0)
    assert np.ptp(start, axis=0).max() == pytest.approx(np.ptp(a.verts, axis=0).max(), rel=0.05)
    # a shape and itself: far below any real pair (5 % of the 25 % stretch)
    assert match(a, a, preset="laa").distance < 0.05 * r_ab.distance
    # more deformation, more distance
    assert match(a, c, preset="laa").distance > 1.3 * r_ab.distance


def test_laa_preset_distance_is_invariant_to_a_rigid_motion():
    # this tube's triangles (3.7 mm mean edge) are coarser than the last stage's kernel
    # (0.05 x 43 mm): without the preset's floor on sigma (sigma_min_edges) the optimum depended
    # on how the rotated target's faces interleave with the source's (15.1 vs 13.9, issue 13)
    v, f = tube(12, 10)
    a = TriMesh(v, f)
    b = TriMesh(v * np.array([1.0, 1.0, 1.25]), f)
    moved = TriMesh(b.verts @ _rotation().T + np.array([12.0, -7.0, 30.0]), f)
    # the same distance (alignment + relaxed matching): measured 13.61 vs 13.67 (0.4 %); 3 % leaves
    # room for float32 round-off and catches the 15 % of a kernel below the mesh resolution
    assert match(a, moved, preset="laa").distance == pytest.approx(match(a, b, preset="laa").distance,
                                                                    rel=0.03)
