"""The geodesic from the cohort's centre to each cluster medoid (issue 15, item 2).

A 5-patient project of synthetic LAAs (3 windsocks, 2 cauliflowers; 300 vertices, random rigid
poses). Its distances are a cheap stand-in (a symmetric chamfer distance, stored without paths),
so the one path that is missing is computed by the real elastic engine with a cut-down ``test``
preset (~1-2 s CPU).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from laa_core.analysis import analyse
from laa_core.analysis import centre_paths as cp
from laa_core.analysis.errors import AnalysisError

SHAPES = [("W1", "windsock", 1), ("W2", "windsock", 2), ("W3", "windsock", 3),
          ("C1", "cauliflower", 1), ("C2", "cauliflower", 2)]


def _cheap_preset():
    from dataclasses import asdict

    from laa_core.elastic.presets import PRESETS

    s0, s1 = PRESETS["test"].stages[:2]
    return {"base": "test", "name": "test-coarse", "align_starts": 1,
            "stages": [asdict(s0), {**asdict(s1), "max_faces": 300, "max_iter": 60}]}


def _chamfer(a, b):
    return 0.5 * (cKDTree(b.verts).query(a.verts)[0].mean() + cKDTree(a.verts).query(b.verts)[0].mean())


@pytest.fixture()
def project(tmp_path):
    from laa_core.cohort.store import Project
    from laa_core.elastic.presets import preset_key
    from laa_core.synthetic import make_laa

    preset = _cheap_preset()
    key = preset_key(preset)
    p = Project.create(tmp_path / "p")
    for pid, fam, seed in SHAPES:
        p.add_patient(pid)
        p.set_mesh(pid, "laa", make_laa(fam, seed=seed, n_verts=300))
    p.set_setting("preset", preset)
    p.set_setting("distance_key", {"preset": preset, "key": key})
    meshes = {pid: p.get_mesh(pid, "laa") for pid, _, _ in SHAPES}
    for s in meshes:
        for t in meshes:
            if s != t:
                p.save_pair(s, t, key, {"distance": _chamfer(meshes[s], meshes[t])})
    ids, D, _ = p.distance_matrix(key)
    res = analyse(D, ids, k=2, n_runs=10)
    res["key"] = key
    yield p, res, D, ids
    p.close()


def test_centre_is_the_cohort_medoid():
    D = np.array([[0, 1, 4, 5], [1, 0, 2, 3], [4, 2, 0, 1], [5, 3, 1, 0]], dtype=float)
    assert cp.cohort_centre(D, list("abcd")) == "b"            # row sums 10, 6, 7, 9
    with pytest.raises(AnalysisError, match="missing"):
        cp.cohort_centre(np.where(np.eye(4) > 0, 0, np.nan), list("abcd"))


def test_path_runs_from_the_centre_to_the_medoid_and_is_cached(project):
    p, res, D, ids = project
    centre = ids[int(np.argmin(D.sum(axis=1)))]
    plan = cp.plan(p, res)
    assert plan["centre"] == centre and set(plan["clusters"]) == {"1", "2"}
    own = str(res["labels"][centre])
    assert plan["clusters"][own]["stored"] == "centre"         # the centre is its own cluster's medoid
    (other,) = plan["to_compute"]
    medoid = res["medoids"][other]
    seen = []
    out = cp.centre_paths(p, res, progress=lambda f, m: seen.append(f))
    v = out["clusters"][other]
    assert v["source"] == "computed" and v["medoid"] == medoid
    path, faces = v["path"], v["faces"]
    src, tgt = p.get_mesh(centre, "laa"), p.get_mesh(medoid, "laa")
    assert path.ndim == 3 and path.shape[1:] == src.verts.shape and path.shape[0] >= 3
    assert np.array_equal(faces, src.faces)
    # it starts at the centre's LAA, rigidly moved (the alignment keeps every vertex distance)
    assert np.allclose(pdist(path[0]), pdist(src.verts), atol=1e-3 * np.ptp(src.verts))
    # ... and ends near the medoid's (symmetric mean surface distance, mm)
    from laa_core.elastic.fit import surface_distance

    diam = float(np.linalg.norm(np.ptp(tgt.verts, axis=0)))
    end = surface_distance(path[-1], faces, tgt.verts, tgt.faces)["mean_mm"]
    start = surface_distance(path[0], faces, tgt.verts, tgt.faces)["mean_mm"]
    # within the engine's own good-fit bound (1 % of the size; 0.11 mm here), from ~1 mm at the start
    assert end < 0.01 * diam and end < 0.3 * start
    assert seen[-1] == 1.0 and seen == sorted(seen)
    # centre's own cluster: a one-frame path, the centre's mesh itself
    assert out["clusters"][own]["source"] == "centre" and out["clusters"][own]["path"].shape[0] == 1
    # cached under the key: the next call reads it and runs no engine; the stored distance is kept
    d_before = D[ids.index(centre), ids.index(medoid)]

    def no_engine(*a, **k):
        raise AssertionError("the engine ran again")

    again = cp.centre_paths(p, res, match_fn=no_engine)
    assert again["clusters"][other]["source"] == "stored"
    assert np.allclose(again["clusters"][other]["path"], path, atol=1e-3)   # stored as float32
    assert np.isclose(p.distance_matrix(res["key"])[1][ids.index(centre), ids.index(medoid)], d_before)


def test_reverse_path_is_played_backwards_and_agglomerative_medoids(project):
    p, res, D, ids = project
    plan = cp.plan(p, res, method="agglomerative")
    centre = plan["centre"]
    (c,) = plan["to_compute"] or [next(iter(plan["clusters"]))]
    medoid = plan["clusters"][c]["medoid"]
    if medoid == centre:
        pytest.skip("the centre is every medoid")
    m = p.get_mesh(medoid, "laa")
    fake = np.stack([m.verts + 3.0, m.verts + 1.0, m.verts])        # medoid -> centre, 3 points
    row = next(r for r in p.pair_results(res["key"]) if r["source"] == medoid and r["target"] == centre)
    p.save_pair(medoid, centre, res["key"], {"distance": row["distance"], "path": fake, "faces": m.faces})
    out = cp.centre_paths(p, res, method="agglomerative", match_fn=lambda *a, **k: 1 / 0)
    v = out["clusters"][c]
    assert v["source"] == "stored, reversed"
    assert np.allclose(v["path"][0], m.verts) and np.allclose(v["path"][-1], m.verts + 3.0)


def test_unknown_preset_and_cancel(project):
    p, res, D, ids = project
    p.set_setting("distance_key", None)
    p.set_setting("preset", "laa")                      # another key than the stored distances'
    with pytest.raises(AnalysisError, match="no longer records"):
        cp.centre_paths(p, res)
    p.set_setting("preset", _cheap_preset())
    with pytest.raises(cp.CentrePathsCancelled):
        cp.centre_paths(p, res, cancel=lambda: True)
