"""Distance runs, the promises one at a time: what one pair returns, the run's summary and progress,
the device check, the worker pool's limits, and Dask (cancel, an unusable device, an unreachable
scheduler).

Written against the surviving mutants of benchmarks/mutation_score.py (cohort/jobs.py). Most tests
run the pairs in this process (``_run_local`` replaced by a loop that calls the same
``compute_pair``), so the run's bookkeeping is checked in milliseconds; the pool and Dask tests
start real workers.
"""
from __future__ import annotations

import functools
import re
import threading
import time

import numpy as np
import pytest
from tests.core.cohort.cohort_testkit import cohort_meshes, recording_match

from laa_core.cohort import jobs
from laa_core.cohort.jobs import check_device, compute_pair, format_progress, run_distances
from laa_core.cohort.standin import FakeResult, fake_distance, fake_match
from laa_core.cohort.store import Project, ProjectError, RunLock
from laa_core.elastic.presets import get_preset, preset_key
from laa_core.errors import Cancelled


@pytest.fixture
def in_process(monkeypatch):
    """Run the pairs in this process, in order; records the workers and threads the run asked for."""
    asked = {}

    def run_here(todo, task_args, store, workers, threads, cancel):
        asked.update(workers=workers, threads=threads, todo=list(todo))
        for pair in todo:
            if cancel is not None and cancel():
                return True
            store(pair, compute_pair(*task_args(pair), threads))
        return False

    monkeypatch.setattr(jobs, "_run_local", run_here)
    return asked


# ------------------------------------------------------------------------------ one pair
def test_compute_pair_returns_the_result_fields_the_path_as_float32_and_the_faces_as_int32():
    a, b = cohort_meshes(2)
    out = compute_pair(a, b, "test", "cpu", fake_match)
    assert set(out) == {"distance", "energy", "varifold", "iterations", "seconds", "device", "converged",
                        "params", "path", "faces"}
    assert out["distance"] == pytest.approx(fake_distance(a, b)) and out["energy"] == pytest.approx(out["distance"] ** 2)
    assert out["iterations"] == 3 and out["device"] == "cpu" and out["converged"] is True
    assert out["path"].dtype == np.float32 and out["path"].shape == (3, a.n_verts, 3)
    assert out["faces"].dtype == np.int32 and np.array_equal(out["faces"], a.faces)
    assert out["params"] == {"preset": "test"}


def test_compute_pair_takes_a_dict_or_a_record_and_fills_what_is_missing():
    a, b = cohort_meshes(2)
    path = np.zeros((2, a.n_verts, 3))
    out = compute_pair(a, b, "test", "cpu", lambda s, t, **kw: {"distance": 2.0, "path": path, "extra": 1})
    assert out["distance"] == 2.0 and "extra" not in out
    assert out["seconds"] is not None and 0 <= out["seconds"] < 5          # measured when the matcher gives none
    assert np.array_equal(out["faces"], a.faces) and out["faces"].dtype == np.int32   # the source's faces
    out = compute_pair(a, b, "test", "cpu", lambda s, t, **kw: {"distance": 2.0, "path": path, "faces": b.faces[:3]})
    assert np.array_equal(out["faces"], b.faces[:3])                  # a dict's own faces, when it has them
    out = compute_pair(a, b, "test", "cpu", lambda s, t, **kw: {"distance": 2.0, "seconds": 7.5})
    assert out["seconds"] == 7.5 and "path" not in out and "faces" not in out
    rec = FakeResult(distance=1.0, energy=1.0, varifold=0.0, iterations=1, seconds=0.5, device="cpu",
                     converged=False, path=path, faces=b.faces[:3], params={})
    out = compute_pair(a, b, "test", "cpu", lambda s, t, **kw: rec)
    assert out["converged"] is False and out["seconds"] == 0.5 and np.array_equal(out["faces"], b.faces[:3])

    class NoPath:                                     # a record without path or faces attributes: distances only
        def to_dict(self):
            return {"distance": 3.0, "seconds": 0.1}

    out = compute_pair(a, b, "test", "cpu", lambda s, t, **kw: NoPath())
    assert "error" not in out and out["distance"] == 3.0 and "path" not in out and "faces" not in out


def test_compute_pair_turns_failures_and_cancels_into_records():
    a, b = cohort_meshes(2)

    def raising(exc):
        def fn(s, t, **kw):
            raise exc
        return fn

    out = compute_pair(a, b, "test", "cuda", raising(ValueError("mesh is degenerate")))
    assert out["error"] == "mesh is degenerate" and out["device"] == "cuda" and 0 <= out["seconds"] < 60
    assert set(out) == {"error", "seconds", "device"}
    assert compute_pair(a, b, "test", "cpu", raising(RuntimeError("boom")))["error"] == "RuntimeError: boom"
    assert compute_pair(a, b, "test", "cpu", raising(ValueError()))["error"] == "ValueError"
    assert compute_pair(a, b, "test", "cpu", raising(MemoryError()))["error"] == "MemoryError: MemoryError"
    for exc in (Cancelled("stop"), KeyboardInterrupt(), SystemExit(1)):
        assert compute_pair(a, b, "test", "cpu", raising(exc)) == {"cancelled": True}


def test_an_unexpected_matcher_error_leaves_its_traceback_in_the_debug_log(caplog):
    """The stored message is one line; where the error came from is in the debug log."""
    a, b = cohort_meshes(2)

    def engine_with_a_bug(s, t, **kw):
        raise RuntimeError("boom")

    caplog.set_level("DEBUG", logger=jobs.log.name)
    assert compute_pair(a, b, "test", "cpu", engine_with_a_bug)["error"] == "RuntimeError: boom"
    (msg,) = [r.getMessage() for r in caplog.records if r.name == jobs.log.name]
    assert msg.startswith("pair failed:\nTraceback (most recent call last):")
    assert "in engine_with_a_bug" in msg and msg.rstrip().endswith("RuntimeError: boom")


def test_compute_pair_passes_the_preset_device_and_the_workers_cancel_hook(monkeypatch):
    a, b = cohort_meshes(2)
    seen = {}

    def spy(s, t, preset=None, device=None, cancel=None):
        seen.update(preset=preset, device=device, cancel=cancel, s=s, t=t)
        return {"distance": 1.0}

    compute_pair(a, b, {"name": "x"}, "cuda:1", spy)
    assert seen["preset"] == {"name": "x"} and seen["device"] == "cuda:1" and seen["cancel"] is None
    assert seen["s"] is a and seen["t"] is b
    stop = threading.Event()
    monkeypatch.setattr(jobs, "_WORKER_CANCEL", stop)
    compute_pair(a, b, "test", "cpu", spy)
    assert seen["cancel"]() is False
    stop.set()
    assert seen["cancel"]() is True


def test_compute_pair_loads_a_matcher_by_name_and_sets_torch_threads(monkeypatch):
    torch = pytest.importorskip("torch")
    a, b = cohort_meshes(2)
    out = compute_pair(a, b, "test", "cpu", "laa_core.cohort.standin:fake_match")
    assert out["distance"] == pytest.approx(fake_distance(a, b))
    bad = compute_pair(a, b, "test", "cpu", "laa_core.cohort.standin:no_such")
    assert "LAA_STUDIO_MATCH_FN='laa_core.cohort.standin:no_such' does not name a function" in bad["error"]
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    assert compute_pair(a, b, "test", "cpu", None)["distance"] == out["distance"]     # the default matcher
    before = torch.get_num_threads()
    try:
        want = 1 if before != 1 else 2
        compute_pair(a, b, "test", "cpu", fake_match, threads=want)
        assert torch.get_num_threads() == want
    finally:
        torch.set_num_threads(before)


# ------------------------------------------------------------------------------ progress and device
def test_progress_line_and_eta():
    assert format_progress(3, 12, 5.2, "A -> B") == "[ 3/12]  25%  ETA 5 s  A -> B"
    assert format_progress(12, 12, None) == "[12/12] 100%  ETA unknown  "
    assert format_progress(0, 0, None).startswith("[0/0] 100%")
    assert format_progress(1, 3, None).startswith("[1/3]  33%")
    calls = []
    p = jobs._Progress(10, 4, lambda *a: calls.append(a), workers=2)
    assert p.eta() is None                                   # nothing finished in this run yet
    p.report("start")
    assert calls[-1] == (4, 10, None, "start")
    p.t0 -= 6.0                                              # two pairs in 6 s: 3 s each, 4 pairs left
    p.step("a")
    p.step("b")
    assert (p.done, p.finished_here) == (6, 2) and calls[-1][:2] == (6, 10) and calls[-1][3] == "b"
    assert calls[-1][2] == pytest.approx(12.0, rel=0.05)
    jobs._Progress(3, 0, None, workers=1).step("no callback")   # no callback: nothing to call


def test_check_device_names_what_is_wrong(monkeypatch):
    torch = pytest.importorskip("torch")
    assert check_device("cpu") == "cpu"
    for bad in ("tpu", "cuda:x", "cuda:", "gpu", "CPU"):
        with pytest.raises(ProjectError, match=f"device '{bad}' unknown; use 'cpu' or 'cuda'"):
            check_device(bad)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ProjectError, match="--device cuda:0 was asked for but no CUDA GPU is usable here"):
        check_device("cuda:0")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert check_device("cuda") == "cuda" and check_device("cuda:1") == "cuda:1"
    with pytest.raises(ProjectError, match=r"--device cuda:2: this machine has 2 CUDA GPU\(s\) \(cuda:0..cuda:1\)"):
        check_device("cuda:2")
    assert jobs._cuda_ok("cuda:1") is True and jobs._cuda_ok("cuda:2") is False
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert check_device("cuda") == "cuda"                            # plain "cuda" is GPU 0


# ------------------------------------------------------------------------------ the run's bookkeeping
def test_the_summary_progress_and_stored_params_of_a_run(cohort_project, in_process):
    calls = []
    with Project.open(cohort_project) as p:
        nv = p.get_mesh("LAA-0002", "laa").n_verts
        assert p.get_setting("distance_key") is None
    fn = functools.partial(fake_match, nan_for_n_verts=nv)
    s = run_distances(cohort_project, workers="3", preset="test", match_fn=fn,
                      progress=lambda *a: calls.append(a), threads_per_worker=5)
    assert in_process["workers"] == 3 and in_process["threads"] == 5 and len(in_process["todo"]) == 12
    assert {k: s[k] for k in ("total", "already", "computed", "ok", "failed", "discarded", "pending")} == \
        {"total": 12, "already": 0, "computed": 12, "ok": 9, "failed": 3, "discarded": 0, "pending": 0}
    assert s["cancelled"] is False and 0 < s["seconds"] < 60 and s["key"] == preset_key("test")   # the run's wall time
    assert set(s) == {"key", "total", "already", "computed", "ok", "failed", "discarded", "cancelled", "seconds",
                      "pending", "poor_fit"}                       # the documented keys, no others
    assert calls[0] == (0, 12, None, "12 pairs to compute on 3 worker(s)")
    msgs = [c[3] for c in calls[1:]]
    assert len(msgs) == 12 and [c[0] for c in calls[1:]] == list(range(1, 13))
    assert sum("failed (distance is not finite)" in m for m in msgs) == 3
    ok = [m for m in msgs if "d = " in m]
    line = re.compile(r"LAA-\d{4} -> LAA-\d{4}: d = [\d.]+ \([\d.]+ s\)(; poor fit: relative residual [\d.]+)?")
    assert len(ok) == 9 and all(line.fullmatch(m) for m in ok), ok
    with Project.open(cohort_project) as p:
        assert p.get_setting("preset") == "test"
        assert p.get_setting("distance_key") == {"preset": "test", "key": preset_key("test")}
        row = [r for r in p.pair_results() if (r["source"], r["target"]) == ("LAA-0001", "LAA-0003")][0]
        # the stored params: the preset's, overridden by what the matcher reported
        assert row["params"]["preset"] == "test" and row["params"]["name"] == get_preset("test").to_dict()["name"]
        assert set(get_preset("test").to_dict()) <= set(row["params"])
        assert row["distance"] == pytest.approx(fake_distance(p.get_mesh("LAA-0001", "laa"),
                                                              p.get_mesh("LAA-0003", "laa")))
        # the stand-in's residual is 1 % of its distance: pairs over 0.02 are poor fits; failed ones are not listed
        poor = {(r["source"], r["target"]) for r in p.pair_results(status="ok") if r["varifold"] > 0.02}
    assert poor and {(x["source"], x["target"]) for x in s["poor_fit"]} == poor
    assert sum("; poor fit: " in m for m in msgs) == len(poor)
    calls.clear()
    s = run_distances(cohort_project, preset="test", match_fn=fn, progress=lambda *a: calls.append(a))
    assert calls == [(12, 12, None, "all pairs already computed")] and s["computed"] == 0 and s["pending"] == 0
    assert s["cancelled"] is False and 0 < s["seconds"] < 60          # a run with nothing to do was not cancelled
    # retry_failed: the three NaN pairs again (now with a matcher that works)
    s = run_distances(cohort_project, preset="test", match_fn=fake_match, retry_failed=True)
    assert (s["already"], s["computed"], s["ok"], s["failed"]) == (9, 3, 3, 0)


def test_failed_pairs_keep_their_message_seconds_and_device(cohort_project, in_process):
    with Project.open(cohort_project) as p:
        nv = p.get_mesh("LAA-0003", "laa").n_verts
    calls = []
    s = run_distances(cohort_project, preset="test", match_fn=functools.partial(fake_match, fail_for_n_verts=nv),
                      progress=lambda *a: calls.append(a))
    assert (s["ok"], s["failed"], s["computed"]) == (9, 3, 12)
    failed = [c[3] for c in calls if "failed" in c[3]]
    assert len(failed) == 3 and all(m.startswith("LAA-0003 -> ") and "degenerate" in m for m in failed)
    with Project.open(cohort_project) as p:
        rows = p.pair_results(preset_key("test"), status="failed")
        # seconds: how long the failed match ran (the stand-in takes milliseconds), not a clock reading
        assert len(rows) == 3 and all(r["device"] == "cpu" and 0 <= r["seconds"] < 60 for r in rows)
        assert all(r["params"]["name"] == "test" for r in rows)


def test_poor_fits_are_listed_in_the_summary(cohort_project, in_process):
    """A pair whose endpoint stayed 3 mm from a 50 mm target (6 %, the limit is 1 %) is listed."""
    def far(s, t, **kw):
        res = fake_match(s, t, **kw)
        res.params = {"fit": {"mean_mm": 3.0, "p95_mm": 5.0}, "target_diameter_mm": 50.0}
        res.seconds = 2.5
        return res

    calls = []
    s = run_distances(cohort_project, preset="test", match_fn=far, progress=lambda *a: calls.append(a))
    assert len(s["poor_fit"]) == 12 and s["ok"] == 12
    first = s["poor_fit"][0]
    assert set(first) == {"source", "target", "why"} and "3.00 mm from the target" in first["why"]
    assert (first["source"], first["target"]) == in_process["todo"][0]
    assert all("; poor fit: endpoint 3.00 mm" in c[3] for c in calls[1:])
    assert all(re.search(r": d = [\d.]+ \(2\.5 s\)", c[3]) for c in calls[1:])      # the engine's own time


def test_cancelled_and_refused_results_are_discarded_and_a_run_that_stores_nothing_records_nothing(
        cohort_project, in_process, monkeypatch):
    s = run_distances(cohort_project, preset="test", match_fn=lambda *a, **k: (_ for _ in ()).throw(Cancelled()))
    assert (s["computed"], s["discarded"], s["pending"]) == (0, 12, 12)
    with Project.open(cohort_project) as p:               # no result: the run's preset is not recorded
        assert p.get_setting("distance_key") is None and p.get_setting("preset") is None
        p.remove_patient("LAA-0004")                      # a patient removed meanwhile: its results are dropped
    with Project.open(cohort_project) as p:
        assert p.laa_ids() == ["LAA-0001", "LAA-0002", "LAA-0003"]
    real_store = Project.save_pair

    def refuse_some(self, src, tgt, *a, **kw):
        if tgt == "LAA-0002":
            raise ProjectError("no patient LAA-0002")
        if tgt == "LAA-0003":
            return False                                   # a mesh replaced meanwhile: refused
        return real_store(self, src, tgt, *a, **kw)

    monkeypatch.setattr(Project, "save_pair", refuse_some)
    s = run_distances(cohort_project, preset="test", match_fn=fake_match)
    assert (s["total"], s["computed"], s["ok"], s["discarded"], s["pending"]) == (6, 2, 2, 4, 4)
    # a discarded result is not listed as a poor fit (the stand-in's residuals make every pair one)
    assert {(x["source"], x["target"]) for x in s["poor_fit"]} == {("LAA-0002", "LAA-0001"), ("LAA-0003", "LAA-0001")}


def test_a_two_patient_project_computes_its_two_pairs(tmp_path, in_process):
    root = tmp_path / "two"
    with Project.create(root) as p:
        for m in cohort_meshes(2):
            p.set_mesh(p.add_patient(), "laa", m)
    s = run_distances(root, preset="test", match_fn=fake_match)
    assert (s["total"], s["computed"], s["ok"], s["pending"]) == (2, 2, 2, 0)


def test_a_bad_matcher_setting_is_one_error_before_any_pair(cohort_project, in_process, monkeypatch):
    """$LAA_STUDIO_MATCH_FN naming nothing: one clear error, not every pair stored as failed."""
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:no_such")
    with pytest.raises(ProjectError, match="does not name a function"):
        run_distances(cohort_project, preset="test")
    assert "todo" not in in_process
    with Project.open(cohort_project) as p:
        assert p.pair_results() == [] and p.get_setting("distance_key") is None
    assert not RunLock(cohort_project, "distances").path.exists()


def test_a_preset_built_on_a_base_is_recorded_as_its_full_parameters(cohort_project, in_process):
    """{"base": "test", ...} is recorded as the parameters it stands for, so a later change of the
    base preset cannot change what the project's results were computed with."""
    preset = {"base": "test", "name": "mine"}
    s = run_distances(cohort_project, preset=preset, match_fn=fake_match)
    full = get_preset(preset).to_dict()
    assert s["computed"] == 12 and "base" not in full
    with Project.open(cohort_project) as p:
        assert p.get_setting("preset") == full
        assert p.get_setting("distance_key") == {"preset": full, "key": s["key"]}


def test_a_stale_lock_is_taken_over_and_its_process_named_in_the_log(cohort_project, in_process, caplog):
    """A run killed with -9 left its lock: the next run takes it over and says whose it was."""
    import json
    import socket
    import subprocess
    import sys

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    RunLock(cohort_project, "distances").path.write_text(json.dumps(
        {"pid": gone.pid, "host": socket.gethostname(), "started": "2026-01-01T00:00:00"}))
    caplog.set_level("WARNING", logger=jobs.log.name)
    assert run_distances(cohort_project, preset="test", match_fn=fake_match)["computed"] == 12
    assert [r.getMessage() for r in caplog.records if r.name == jobs.log.name] == \
        [f"took over a stale distance-run lock of process {gone.pid}"]
    assert not RunLock(cohort_project, "distances").path.exists()


def test_cancel_is_reported_with_the_pairs_left(cohort_project, in_process):
    calls = []
    n = []
    s = run_distances(cohort_project, preset="test", match_fn=fake_match, progress=lambda *a: calls.append(a),
                      cancel=lambda: (n.append(1), len(n) > 3)[1])
    assert s["cancelled"] is True and (s["computed"], s["pending"]) == (3, 9)
    assert calls[-1][3] == "cancelled; 9 pairs left (run again to resume)"


def test_default_threads_share_the_cores_between_workers(cohort_project, in_process, monkeypatch):
    monkeypatch.setattr(jobs.os, "cpu_count", lambda: 8)
    run_distances(cohort_project, workers=3, preset="test", match_fn=fake_match)
    assert in_process["threads"] == 2
    with Project.open(cohort_project) as p:
        p.invalidate_pairs()
    monkeypatch.setattr(jobs.os, "cpu_count", lambda: None)       # unknown: assume one core, not more
    run_distances(cohort_project, workers=1, preset="test", match_fn=fake_match)
    assert in_process["threads"] == 1


def test_a_read_only_or_busy_project_is_refused_before_any_work(cohort_project, in_process, monkeypatch):
    with RunLock(cohort_project, "distances"):
        with pytest.raises(ProjectError, match="another distances run holds the project"):
            run_distances(cohort_project, preset="test", match_fn=fake_match)
    assert "todo" not in in_process
    s = run_distances(cohort_project, preset="test", match_fn=fake_match)   # the lock was released, the project closed
    assert s["computed"] == 12
    from laa_core.cohort import store

    monkeypatch.setattr(store, "_writable", lambda root: False)
    with pytest.raises(ProjectError, match="is read-only; distances cannot be stored in it. Copy it to a writable "
                                           "folder first"):      # the way out, not only the refusal
        run_distances(cohort_project, preset="test", match_fn=fake_match)
    monkeypatch.undo()
    with pytest.raises(ProjectError, match="device 'tpu' unknown"):   # checked before the scheduler is called
        run_distances(cohort_project, preset="test", match_fn=fake_match, scheduler="tcp://127.0.0.1:9",
                      device="tpu")


# ------------------------------------------------------------------------------ the worker pool
def test_the_pool_runs_at_most_workers_pairs_at_once_with_the_threads_it_was_given(cohort_project, tmp_path):
    """Two workers, twelve pairs of 0.3 s each: never three at once, both workers used; each worker's
    thread setting ($OMP_NUM_THREADS, set before the matcher loads torch) is threads_per_worker."""
    log = tmp_path / "log"
    log.mkdir()
    fn = functools.partial(recording_match, folder=str(log), delay=0.3)
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=fn, threads_per_worker=3)
    assert (s["computed"], s["pending"]) == (12, 0)
    spans = [tuple(float(x) for x in f.name.split("-")[1:]) for f in log.iterdir()]
    assert len(spans) == 12 and len({f.name.split("-")[0] for f in log.iterdir()}) == 2
    most = max(sum(a <= t < b for a, b in spans) for t, _ in spans)
    assert most == 2
    with Project.open(cohort_project) as p:
        assert {r["params"]["omp"] for r in p.pair_results()} == {"3"}


# ------------------------------------------------------------------------------ Dask
def test_dask_cancel_stops_the_run_and_a_rerun_completes(cohort_project, dask_cluster):
    stored = []

    def progress(done, total, eta, msg):
        if " -> " in msg:
            stored.append(done)

    s = run_distances(cohort_project, preset="test", match_fn=functools.partial(fake_match, delay=0.4),
                      scheduler=dask_cluster.scheduler_address, progress=progress, cancel=lambda: len(stored) >= 2)
    # two results in when the cancel came; the two pairs then running may still arrive before the poll
    assert s["cancelled"] is True and 2 <= s["computed"] <= 4 and s["pending"] == 12 - s["computed"]
    with Project.open(cohort_project) as p:
        assert len(p.pair_results()) == s["computed"] and p.check() == []
    time.sleep(0.5)                                        # nothing arrives after the run returned
    with Project.open(cohort_project) as p:
        assert len(p.pair_results()) == s["computed"]
    s2 = run_distances(cohort_project, preset="test", match_fn=fake_match, scheduler=dask_cluster.scheduler_address)
    assert s2["computed"] == 12 - s["computed"] and s2["pending"] == 0


def test_dask_workers_that_cannot_use_the_device_are_one_clear_error(cohort_project, dask_cluster):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("the workers of this machine can use CUDA")
    with pytest.raises(ProjectError, match="--device cuda: 2 of the Dask cluster's 2 workers cannot use it"):
        run_distances(cohort_project, preset="test", match_fn=fake_match, device="cuda",
                      scheduler=dask_cluster.scheduler_address)
    with Project.open(cohort_project) as p:
        assert p.pair_results() == [] and p.get_setting("distance_key") is None


def test_an_unreachable_scheduler_is_one_error_that_changes_nothing(cohort_project, monkeypatch):
    distributed = pytest.importorskip("distributed")

    class Unreachable(distributed.Client):
        def __init__(self, address, timeout=None, **kw):
            assert timeout == 30                           # the connection timeout the docs promise
            assert address == "tcp://10.0.0.1:8786"        # the scheduler asked for, not a new local cluster
            raise OSError(f"Timed out trying to connect to {address}")

    monkeypatch.setattr(distributed, "Client", Unreachable)
    with pytest.raises(ProjectError, match=r"cannot reach the Dask scheduler at tcp://10.0.0.1:8786 .Timed out.*"
                                           r"check the address and that 'dask scheduler' is running"):
        run_distances(cohort_project, preset="test", match_fn=fake_match, scheduler="tcp://10.0.0.1:8786")
    with Project.open(cohort_project) as p:
        assert p.pair_results() == [] and p.get_setting("distance_key") is None
    assert not RunLock(cohort_project, "distances").path.exists()        # the run's lock is released
