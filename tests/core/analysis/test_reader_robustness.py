"""Reader robustness (issue 15 item 3): re-clip with the ostium plane shifted / tilted, place, compare.

A small cohort of synthetic atria (a ball with a finger-shaped appendage, two families: short
thin fingers and long thick ones), each stored with its atrium and a known ostium plane.
Most tests use a cheap shape distance (a symmetric chamfer distance) in place of the elastic
engine; one uses the real elastic engine on coarse meshes with a cut-down ``test`` preset (the
heavy real-engine run, 1 mm meshes and the full ``test`` preset, is
``benchmarks/bench_reader_robustness.py``).
"""
from __future__ import annotations

import numpy as np
import pytest

from laa_core.analysis import reader_robustness as rr
from laa_core.analysis.errors import MissingStepError

AXIS = np.array([0.6, -0.8, 0.0])
R_BALL = 25.0
#: (id, finger radius mm, finger length mm): family A short and thin, family B long and thick.
SHAPES = [("A1", 6.0, 14.0), ("A2", 6.5, 15.0), ("A3", 6.0, 16.0),
          ("B1", 9.0, 32.0), ("B2", 9.5, 34.0)]


class _Res:
    def __init__(self, d):
        self.distance = d


def chamfer(source, target, preset=None, **kw):
    """A cheap symmetric shape distance (mean nearest-vertex distance both ways, mm)."""
    from scipy.spatial import cKDTree

    a, b = source.verts, target.verts
    return _Res(0.5 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean()))


def _atrium(r_finger, length):
    from tests.core.surface.surface_shapes import ball_with_finger

    from laa_core.surface import mask_to_mesh

    img, _, _ = ball_with_finger(r_ball=R_BALL, r_finger=r_finger, length=length, spacing=1.5, axis=AXIS)
    return mask_to_mesh(img)


def _plane():
    from laa_core.surface import Plane

    return Plane((R_BALL + 3.0) * AXIS, AXIS, "user")


def _build(root, shapes, match_fn, key="chamfer", preset_name="chamfer", cluster=True, edge_mm=1.5):
    from laa_core.analysis import analyse
    from laa_core.cohort.store import Project
    from laa_core.pipeline import clip_and_store

    p = Project.create(root)
    for pid, r, length in shapes:
        p.add_patient(pid)
        atrium = _atrium(r, length)
        p.set_mesh(pid, "atrium", atrium)
        clip_and_store(p, pid, atrium, _plane(), target_edge_mm=edge_mm)
    if cluster:
        ids = p.laa_ids()
        for s in ids:
            for t in ids:
                if s != t:
                    p.save_pair(s, t, key, {"distance": match_fn(p.get_mesh(s), p.get_mesh(t)).distance})
        ids, D, _ = p.distance_matrix(key)
        res = analyse(D, ids, k=2, n_runs=10)
        res["key"], res["preset"] = key, preset_name
        p.save_clustering(res)
    return p


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    p = _build(tmp_path_factory.mktemp("rr") / "p", SHAPES, chamfer)
    yield p
    p.close()


def test_families_are_the_clusters(cohort):
    lab = cohort.latest_clustering()["labels"]
    assert lab["A1"] == lab["A2"] == lab["A3"] != lab["B1"] == lab["B2"]


def test_zero_perturbation_changes_nothing(cohort):
    res = rr.run(cohort, shift_mm=0, tilt_deg=0, match_fn=chamfer, store=False)
    assert res["perturbations"] == ["none"]
    for pid, p in res["patients"].items():
        (row,) = p["perturbed"]
        assert row["cluster"] == p["cluster"] and not row["changed"]
        assert abs(row["volume_change_ml"]) < 1e-9
        assert p["baseline_agrees"] is True
    assert res["summary"]["keep_fraction"] == 1.0


def test_large_shift_changes_volume_in_the_expected_direction(cohort):
    res = rr.run(cohort, shift_mm=6.0, tilt_deg=0, patients=["B1"], match_fn=chamfer, store=False)
    rows = {r["name"]: r for r in res["patients"]["B1"]["perturbed"]}
    deeper, out = rows["shift +6 mm"], rows["shift -6 mm"]
    # B1 is a cylinder of radius 9 mm: 6 mm of it is pi * 81 * 6 mm^3 = 1.53 mL
    assert deeper["volume_change_ml"] < -1.0  # the plane moved into the LAA: a smaller LAA
    assert out["volume_change_ml"] > 1.0  # moved toward the atrial body: a larger one
    assert deeper["volume_change_pct"] < -5.0
    assert abs(deeper["volume_change_ml"] + 1.53) < 0.4


def test_well_separated_cohort_keeps_its_clusters_and_is_stored(cohort):
    res = rr.run(cohort, match_fn=chamfer, progress=lambda f, m: seen.append(f))
    assert len(res["perturbations"]) == 6
    s = res["summary"]
    assert s["n_failed"] == 0 and s["n_reclips"] == 6 * len(SHAPES)
    assert s["keep_fraction"] == 1.0 and s["patients_changed"] == 0
    tilts = [r for p in res["patients"].values() for r in p["perturbed"] if "tilt" in r["name"]]
    assert all(abs(r["volume_change_ml"]) > 0 for r in tilts)  # the tilt really moved the plane
    stored = rr.latest(cohort, clustering_run=cohort.latest_clustering()["run_id"])
    assert stored["summary"] == s and stored["id"] == res["id"]
    assert seen[-1] == 1.0 and seen == sorted(seen)
    assert "100% of 30" in rr.summary_sentence(res)
    lines = rr.report_lines(cohort, cohort.latest_clustering())  # the cohort report's section
    assert lines and "100% of 30" in lines[0]
    assert rr.report_lines(cohort, {"run_id": None}) == []  # a clustering on screen: no section


seen: list = []


def test_a_shape_between_families_changes_cluster_under_a_large_shift(tmp_path):
    """M (r 7.6, l 23) lies between the families: cut 12 mm deeper, it is placed with the other family."""
    p = _build(tmp_path / "m", SHAPES + [("M", 7.6, 23.0)], chamfer)
    try:
        res = rr.run(p, shift_mm=12.0, tilt_deg=0, patients=["M", "B1"], match_fn=chamfer, store=False)
        m, b = res["patients"]["M"], res["patients"]["B1"]
        assert m["baseline_agrees"] and m["n_changed"] == 1 and b["n_changed"] == 0
        rows = {r["name"]: r for r in m["perturbed"]}
        assert rows["shift +12 mm"]["changed"] and rows["shift +12 mm"]["cluster"] == b["cluster"]
        assert res["summary"]["keep_fraction"] == 0.75 and res["summary"]["patients_changed"] == 1
    finally:
        p.close()


def test_cancel(cohort):
    from laa_core.errors import Cancelled

    with pytest.raises(Cancelled):
        rr.run(cohort, match_fn=chamfer, cancel=lambda: True, store=False)


def test_refuses_a_project_without_planes_or_clustering(tmp_path):
    from laa_core.cohort.store import Project
    from laa_core.synthetic import make_laa

    with Project.create(tmp_path / "noplanes") as p:
        for i in range(3):
            pid = p.add_patient(f"L{i}")
            p.set_mesh(pid, "laa", make_laa("windsock", seed=i, n_verts=300))
        ids = p.laa_ids()
        for s in ids:
            for t in ids:
                if s != t:
                    p.save_pair(s, t, "k", {"distance": 1.0 + (s < t)})
        from laa_core.analysis import analyse

        ids, D, _ = p.distance_matrix("k")
        res = analyse(D, ids, k=2, n_runs=5)
        res["key"] = "k"
        p.save_clustering(res)
        with pytest.raises(MissingStepError, match="atrium surface and an ostium plane"):
            rr.run(p, match_fn=chamfer)
    p2 = _build(tmp_path / "nocl", SHAPES[:2], chamfer, cluster=False)
    try:
        with pytest.raises(MissingStepError, match="no saved clustering"):
            rr.run(p2, match_fn=chamfer)
    finally:
        p2.close()


def test_cli(cohort, tmp_path, capsys, monkeypatch):
    from laa_core.cli import main

    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", f"{__name__}:chamfer")
    out = tmp_path / "rr.json"
    assert main(["robustness", str(cohort.root), "--shift", "1", "--tilt", "5", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "changed in 0 of 6" in text and out.exists()
    assert main(["robustness", str(cohort.root), "--tilt", "90"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("laa-studio robustness: error:") and "tilt" in err and "\n" not in err


#: The real engine, cut down for the suite: the ``test`` preset's two stages both on at most 300
#: faces, one alignment start (about 1 s CPU per match on the 2.5 mm meshes below, where the full
#: ``test`` preset on 1 mm meshes takes about 16 s; that run is benchmarks/bench_reader_robustness.py).
def _cheap_preset():
    from dataclasses import asdict

    from laa_core.elastic.presets import PRESETS

    s0, s1 = PRESETS["test"].stages[:2]
    return {"base": "test", "name": "test-coarse", "align_starts": 1,
            "stages": [asdict(s0), {**asdict(s1), "max_faces": 300, "max_iter": 60}]}


def test_real_elastic_engine(tmp_path):
    """The elastic engine itself on 3 coarse patients, one patient's ±2.5 mm shifts (6 + 8 matches).

    The families are 13-14 apart within and 72-81 apart between with this preset, so the shifted
    A1 must stay with A3; a broken study (wrong placement, wrong re-clip, distances of the wrong
    meshes) moves it or fails.
    """
    from laa_core.elastic import match
    from laa_core.elastic.presets import preset_key

    preset = _cheap_preset()

    def m(a, b, **kw):
        return match(a, b, preset=preset)

    shapes = [SHAPES[0], SHAPES[2], SHAPES[3]]
    p = _build(tmp_path / "e", shapes, m, key=preset_key(preset), preset_name=preset, edge_mm=2.5)
    try:
        D = p.distance_matrix(preset_key(preset))[1]
        assert max(D[0, 1], D[1, 0]) < 0.5 * min(D[0, 2], D[2, 0], D[1, 2], D[2, 1])
        res = rr.run(p, tilt_deg=0, patients=["A1"])  # the engine itself (no match_fn), preset from the run
        assert res["preset"] == str(preset)
        pa = res["patients"]["A1"]
        assert pa["baseline_agrees"] and pa["n_failed"] == 0 and len(pa["perturbed"]) == 2
        assert pa["n_changed"] == 0
        assert all(abs(r["volume_change_ml"]) > 0.05 for r in pa["perturbed"])  # the plane really moved
        # the store keeps no mesh metadata: re-clips take the stored LAA's resolution (not the ~0.5 mm default)
        assert abs(rr.reclip_edge_mm(p.get_mesh("A1", "laa")) - 2.5) < 0.15
    finally:
        p.close()
