"""Background pairwise distances: worker processes, resume, cancel, failures, Dask, the real engine."""
from __future__ import annotations

import functools
import importlib
import threading

import numpy as np
import pytest
from tests.core.cohort.cohort_testkit import cohort_meshes, cup, stubborn_match

from laa_core.cohort.jobs import format_progress, run_distances
from laa_core.cohort.standin import fake_distance, fake_match
from laa_core.cohort.store import Project, ProjectError
from laa_core.elastic.presets import preset_key
from laa_core.io.mesh import TriMesh


def _expected(meshes):
    n = len(meshes)
    D = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j:
                D[i, j] = fake_distance(meshes[i], meshes[j])
    return D


def test_computes_every_ordered_pair_in_worker_processes_and_resumes(cohort_project):
    key = preset_key("test")
    with Project.open(cohort_project) as p:       # two pairs already there: they are not recomputed
        p.save_pair("LAA-0001", "LAA-0002", key, {"distance": 123.0})
        p.save_pair("LAA-0003", "LAA-0001", key, {"distance": 321.0})
    calls = []
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=fake_match,
                      progress=lambda *a: calls.append(a))
    assert (s["total"], s["already"], s["computed"], s["ok"], s["failed"], s["pending"]) == (12, 2, 10, 10, 0, 0)
    assert not s["cancelled"] and s["key"] == key
    done = [c[0] for c in calls]
    assert done == sorted(done) and done[-1] == 12 and all(c[1] == 12 for c in calls)
    assert calls[-1][2] == pytest.approx(0.0, abs=1e-6)   # ETA at the end
    assert "->" in calls[-1][3]
    with Project.open(cohort_project) as p:
        ids, D, Dd = p.distance_matrix(key)
        meshes = [p.get_mesh(i, "laa") for i in ids]
        exp = _expected(meshes)
        exp[0, 1], exp[2, 0] = 123.0, 321.0
        np.testing.assert_allclose(Dd, exp)
        np.testing.assert_allclose(D, (exp + exp.T) / 2)
        rows = p.pair_results(key)
        assert len(rows) == 12 and len({(r["source"], r["target"]) for r in rows}) == 12
        path, faces = p.load_path("LAA-0002", "LAA-0004", key)
        assert path.shape == (3, meshes[1].n_verts, 3) and faces.shape == meshes[1].faces.shape
        assert all(st.state["distances"] for st in p.patients())   # the current preset is "test"
    # nothing left: a second run does no work and starts no worker
    s2 = run_distances(cohort_project, workers=2, preset="test", match_fn=fake_match)
    assert (s2["computed"], s2["pending"], s2["already"]) == (0, 0, 12)
    assert "ETA 5 s" in format_progress(3, 12, 5.2, "x") and "[ 3/12]" in format_progress(3, 12, None)


def test_failed_and_nan_pairs_are_recorded_and_the_run_goes_on(cohort_project):
    with Project.open(cohort_project) as p:
        nv = [p.get_mesh(i, "laa").n_verts for i in p.laa_ids()]
    fn = functools.partial(fake_match, fail_for_n_verts=nv[0], nan_for_n_verts=nv[1])
    s = run_distances(cohort_project, workers=1, preset="test", match_fn=fn)
    assert (s["computed"], s["ok"], s["failed"], s["pending"]) == (12, 6, 6, 0)
    with Project.open(cohort_project) as p:
        failed = p.pair_results(preset_key("test"), status="failed")
        assert {r["source"] for r in failed} == {"LAA-0001", "LAA-0002"}
        msgs = {r["source"]: r["error"] for r in failed}
        assert "degenerate" in msgs["LAA-0001"] and "not finite" in msgs["LAA-0002"]
        _, D, _ = p.distance_matrix(preset_key("test"))
        assert np.isnan(D[0, 1]) and np.isfinite(D[2, 3])
        assert p.check() == []
    # retried with a matcher that works: only the failed pairs are computed
    s = run_distances(cohort_project, workers=1, preset="test", match_fn=fake_match, retry_failed=True)
    assert (s["computed"], s["ok"], s["pending"]) == (6, 6, 0)


def test_cancel_stops_cleanly_and_a_rerun_completes(cohort_project):
    seen = []
    stop = threading.Event()

    def progress(done, total, eta, msg):
        seen.append(done)
        if done >= 2:
            stop.set()

    fn = functools.partial(fake_match, delay=0.4)
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=fn, progress=progress, cancel=stop.is_set)
    assert s["cancelled"] and 2 <= s["computed"] <= 4 and s["pending"] == 12 - s["computed"]
    with Project.open(cohort_project) as p:
        assert len(p.pair_results()) == s["computed"] and p.check() == []
    s2 = run_distances(cohort_project, workers=2, preset="test", match_fn=fake_match)
    assert s2["computed"] == 12 - s["computed"] and s2["pending"] == 0


def test_results_in_flight_at_cancel_are_discarded(cohort_project):
    """Cancel after the first result while a second pair is still running in the other worker, in a
    matcher that ignores the cancel hook: that late result must not be stored."""
    with Project.open(cohort_project) as p:
        ids = p.laa_ids()
        n1 = p.get_mesh(ids[1], "laa").n_verts
    stop = threading.Event()
    stored_at_cancel = []

    def cancel():
        if stop.is_set() and not stored_at_cancel:
            with Project.open(cohort_project) as q:
                stored_at_cancel.append(len(q.pair_results()))
        return stop.is_set()

    fn = functools.partial(stubborn_match, fast_target_n_verts=n1, delay=1.5)
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=fn,
                      progress=lambda done, *a: stop.set() if done >= 1 else None, cancel=cancel)
    assert s["cancelled"] and stored_at_cancel == [1]
    with Project.open(cohort_project) as p:
        rows = p.pair_results()
        assert [(r["source"], r["target"]) for r in rows] == [(ids[0], ids[1])]   # (0 -> 2) was discarded
        assert p.check() == [] and not list((p.root / "arrays" / "paths").glob("*LAA-0001-LAA-0003*"))
    assert (s["computed"], s["pending"]) == (1, 11)


def test_empty_and_single_patient_projects_and_bad_arguments(tmp_path):
    root = tmp_path / "empty"
    Project.create(root).close()
    with pytest.raises(ProjectError, match="0 patient"):
        run_distances(root, match_fn=fake_match)
    with Project.open(root) as p:
        p.set_mesh(p.add_patient(), "laa", cohort_meshes(1)[0])
    with pytest.raises(ProjectError, match="at least two"):
        run_distances(root, match_fn=fake_match)
    with pytest.raises(ProjectError, match="workers"):
        run_distances(root, workers=0, match_fn=fake_match)
    # a typo (--workers 1000) started a process per pair in flight, each with its own torch
    import os

    too_many = 4 * (os.cpu_count() or 1) + 1
    with pytest.raises(ProjectError, match=f"--workers {too_many} is more than 4 per core"):
        run_distances(root, workers=too_many, match_fn=fake_match)
    with pytest.raises(ProjectError, match="device"):
        run_distances(root, device="tpu", match_fn=fake_match)
    with pytest.raises(ProjectError, match="not an LAA Studio project"):
        run_distances(tmp_path / "nope", match_fn=fake_match)
    with pytest.raises(ValueError, match="preset"):
        run_distances(root, preset="no-such-preset", match_fn=fake_match)


def test_dask_local_cluster_gives_the_same_matrix(cohort_project, tmp_path):
    distributed = pytest.importorskip("distributed")
    import shutil

    other, third = tmp_path / "copy", tmp_path / "third"
    shutil.copytree(cohort_project, other)
    shutil.copytree(cohort_project, third)
    run_distances(cohort_project, workers=2, preset="test", match_fn=fake_match)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as cluster:
        s = run_distances(other, preset="test", match_fn=fake_match, scheduler=cluster.scheduler_address)
        with distributed.Client(cluster) as client:      # a Client the caller owns works too
            s3 = run_distances(third, preset="test", match_fn=fake_match, scheduler=client)
            assert client.status == "running"            # ... and is left open for its owner
    assert (s["computed"], s["ok"], s["pending"]) == (12, 12, 0) and s3["computed"] == 12
    key = preset_key("test")
    with Project.open(cohort_project) as a, Project.open(other) as b, Project.open(third) as c:
        ia, Da, Dda = a.distance_matrix(key)
        ib, Db, Ddb = b.distance_matrix(key)
        assert ia == ib
        np.testing.assert_allclose(Ddb, Dda, rtol=1e-12)
        np.testing.assert_allclose(c.distance_matrix(key)[2], Dda, rtol=1e-12)
        np.testing.assert_allclose(b.load_path("LAA-0001", "LAA-0003", key)[0],
                                   a.load_path("LAA-0001", "LAA-0003", key)[0])


@pytest.mark.skipif(not hasattr(importlib.import_module("laa_core.elastic"), "match"),
                    reason="the elastic engine's match() is not available yet")
def test_real_engine_test_preset_on_tiny_meshes(tmp_path):
    """The default matcher (laa_core.elastic.match) in a worker process (one: each worker imports
    torch and the engine; the pool itself is tested in test_jobs_inprocess.py); an unusable pair is recorded."""
    root = tmp_path / "real"
    a, b = cup(radius=8, depth=12, n_around=8, n_rings=4), cup(radius=9, depth=15, n_around=9, n_rings=4, bend=4)
    huge = TriMesh(a.verts * 100.0, a.faces)          # metres-vs-mm style mistake: the engine refuses it
    with Project.create(root) as p:
        for m in (a, b, huge):
            p.set_mesh(p.add_patient(), "laa", m)
    s = run_distances(root, workers=1, preset="test")
    assert (s["computed"], s["ok"], s["failed"], s["pending"]) == (6, 2, 4, 0), s
    key = preset_key("test")
    with Project.open(root) as p:
        ids, D, Dd = p.distance_matrix(key)
        ok = {(r["source"], r["target"]): r for r in p.pair_results(key, status="ok")}
        assert set(ok) == {(ids[0], ids[1]), (ids[1], ids[0])}
        assert np.all(np.isfinite(Dd[:2, :2])) and Dd[0, 1] > 0 and Dd[1, 0] > 0
        assert D[0, 1] == pytest.approx((Dd[0, 1] + Dd[1, 0]) / 2)
        assert np.isnan(D[0, 2]) and np.isnan(D[2, 1])
        for r in ok.values():
            assert r["energy"] == pytest.approx(r["distance"] ** 2, rel=1e-6)
            assert r["iterations"] > 0 and r["device"] == "cpu" and r["params"]["name"] == "test"
        failed = p.pair_results(key, status="failed")
        assert len(failed) == 4 and all(r["error"] and "Traceback" not in r["error"] for r in failed)
        path, faces = p.load_path(ids[0], ids[1])
        assert path.shape[1:] == (a.n_verts, 3) and np.all(np.isfinite(path))
        assert p.check() == []


def test_a_pair_that_kills_its_worker_is_recorded_and_the_run_goes_on(cohort_project):
    with Project.open(cohort_project) as p:
        n0 = p.get_mesh("LAA-0001", "laa").n_verts
    fn = functools.partial(fake_match, crash_for_n_verts=n0)
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=fn)
    assert (s["computed"], s["pending"]) == (12, 0)
    with Project.open(cohort_project) as p:
        failed = p.pair_results(preset_key("test"), status="failed")
        assert {r["source"] for r in failed} == {"LAA-0001"} and len(failed) == 3   # its 3 pairs only
        assert all("worker process died" in r["error"] for r in failed)
        assert len(p.pair_results(preset_key("test"), status="ok")) == 9
        assert p.check() == []


def test_an_unreachable_scheduler_is_one_clear_error_and_loses_nothing(cohort_project, capsys, monkeypatch):
    """A Dask address where nothing listens: one error line that names it, exit 2; the results
    already stored stay, nothing is half-written. The real client's connection attempt, with a
    timeout of 1 s instead of the run's 30 s (test_jobs_mutants.py checks that the run asks for 30)."""
    distributed = pytest.importorskip("distributed")
    import socket

    class QuickClient(distributed.Client):
        def __init__(self, address, timeout=None, **kw):
            assert timeout == 30
            super().__init__(address, timeout=1, **kw)

    monkeypatch.setattr(distributed, "Client", QuickClient)

    from laa_core.cli import main

    with socket.socket() as s:                      # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    key = preset_key("test")
    with Project.open(cohort_project) as p:
        p.save_pair("LAA-0001", "LAA-0002", key, {"distance": 5.0})
    capsys.readouterr()
    assert main(["distances", str(cohort_project), "--preset", "test", "--scheduler", address]) == 2
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if "error" in ln]
    assert len(errors) == 1 and f"cannot reach the Dask scheduler at {address}" in errors[0]
    assert "Traceback" not in err
    with Project.open(cohort_project) as p:
        assert [(r["source"], r["target"], r["distance"]) for r in p.pair_results()] == [("LAA-0001", "LAA-0002", 5.0)]
        assert p.check() == []
