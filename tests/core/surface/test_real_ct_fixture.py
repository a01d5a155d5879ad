"""The shipped real-anatomy fixture (tests/data/real_ct_atrium.vtp, a real CT's atrium through our
network, decimated to 4,000 triangles). On this surface alone the automatic plane lands where the
lobulated appendage meets the body at a slant (an ostium 44 mm across with a notched outline,
11 mm from the reader's plane on the full-resolution atrium): the import must refuse it, saying
why and asking for the tip, not store a wrong LAA. From the tip it is kept, flagged unsure.
Runs without ../shared/data."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def apex():
    return np.asarray(json.loads((DATA / "real_ct_atrium_apex.json").read_text())["apex_mm"])


def test_real_ct_fixture_automatic_cut_is_refused_with_its_reason(tmp_path):
    from laa_core.cohort.store import Project
    from laa_core.pipeline import import_atrium
    from laa_core.surface.errors import SurfaceError

    with pytest.raises(SurfaceError) as exc:
        import_atrium(tmp_path / "p", "RCT-1", DATA / "real_ct_atrium.vtp")
    msg = str(exc.value)
    assert "\n" not in msg and "refused" in msg and ("mm across" in msg or "notched" in msg)
    assert "--apex" in msg                       # it asks for the tip
    with Project.open(tmp_path / "p") as p:      # the atrium is kept, no LAA entered the cohort
        assert p.get_mesh("RCT-1", "atrium") is not None
        assert p.get_mesh("RCT-1", "laa") is None


def test_real_ct_fixture_from_the_tip_is_kept_but_flagged(tmp_path, apex):
    from laa_core.pipeline import import_atrium
    from laa_core.surface import Plane

    res = import_atrium(tmp_path / "p", "RCT-1", DATA / "real_ct_atrium.vtp", apex=apex)
    plane = Plane.from_dict(res["plane"])
    # the appendage followed is the one the network labelled: its tip is beyond the plane, in the LAA
    assert plane.signed_distance(apex[None])[0] > 5.0
    # (the label tip is a voxel inside the appendage: within five 1.5 mm voxels of its smoothed wall)
    assert np.min(np.linalg.norm(res["laa"].verts - apex, axis=1)) < 7.5
    assert any("unsure" in w for w in res["warnings"])
    assert res["confidence"] < 0.6
