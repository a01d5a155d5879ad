"""The local worker pool's promises, run in this process: at most ``workers`` pairs in flight,
cancel (no new pair, the workers told to stop, in-flight results discarded), a worker that dies
(pool restarted, the pairs in flight rerun alone, the culprit recorded), Ctrl-C in the parent,
resume, a mesh replaced mid-run, and Dask task failures.

``_run_local`` is the real one; only ``ProcessPoolExecutor`` is replaced by :class:`ThreadPool`,
a thread pool with the same calls that can "lose a worker" on a chosen pair the way a spawn pool
does (every future in flight fails with ``BrokenProcessPool``, later submits raise it). So these
tests take milliseconds and are the ones benchmarks/mutation_score.py runs for cohort/jobs.py;
test_jobs.py checks the same on real process pools.
"""
from __future__ import annotations

import functools
import os
import signal
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

import numpy as np
import pytest
from tests.core.cohort.cohort_testkit import cup

from laa_core.cohort import jobs
from laa_core.cohort.jobs import run_distances
from laa_core.cohort.standin import fake_distance, fake_match
from laa_core.cohort.store import Project, ProjectError, RunLock
from laa_core.elastic.presets import preset_key

KEY = preset_key("test")

# a broken polling loop hangs instead of failing (three of mutmut's mutants of _run_local do: a crash that
# never restarts the pool); each test here takes under 5 s, so a hang fails after 60 s instead of stalling CI
pytestmark = pytest.mark.timeout(60)


class FakeProcess:
    """A pool "process" for ``_shutdown``: alive while its pool has work running, unless terminated."""

    def __init__(self, pool):
        self.pool, self.terminated, self.joins = pool, False, []

    def join(self, timeout=None):
        self.joins.append(timeout)
        if not self.terminated:
            self.pool.idle.wait(timeout)

    def is_alive(self):
        return not self.terminated and not self.pool.idle.is_set()

    def terminate(self):
        self.terminated = True


class ThreadPool:
    """``ProcessPoolExecutor(max_workers, mp_context=, initializer=, initargs=)`` in threads.

    ``crash``: pairs (source n_verts, target n_verts) whose worker "dies": that future and every
    other one in flight fail with ``BrokenProcessPool`` and the pool refuses new work.
    ``refuse_submits``: a list of one item shared by the pools: while it holds a number > 0, the
    next ``submit`` of a new pool raises ``BrokenProcessPool`` (a worker that died while idle) and
    the number goes down by one. Every pool made is appended to ``made``; each records its tasks' spans.
    """

    def __init__(self, max_workers, mp_context=None, initializer=None, initargs=(), *, crash=(), made=None,
                 refuse_submits=None):
        self.max_workers, self.initargs, self.crash = max_workers, initargs, set(crash)
        self.context = mp_context
        self.threads_asked: set = set()   # compute_pair's last argument: the worker's torch threads
        self._ex = ThreadPoolExecutor(max_workers, initializer=initializer, initargs=initargs)
        self.broken = threading.Event()
        self.idle = threading.Event()
        self.idle.set()
        self.full = threading.Event()  # max_workers tasks running: a crash then takes them all
        self.active = 0
        self.lock = threading.Lock()
        self.spans: list = []          # (pair as n_verts, t0, t1)
        self.shutdowns: list = []
        self.refuse = refuse_submits
        self.submits = 0
        self.crashing = False          # a crash pair was submitted to this pool
        self._processes = {i: FakeProcess(self) for i in range(max_workers)}
        if made is not None:
            made.append(self)

    def submit(self, fn, *args):
        self.submits += 1
        if self.submits == 1 and self.refuse and self.refuse[0] > 0:
            self.refuse[0] -= 1
            self.broken.set()
        if self.broken.is_set():
            raise BrokenProcessPool("a process in the pool was terminated abruptly")
        pair = (args[0].n_verts, args[1].n_verts)
        self.threads_asked.add(args[-1])
        self.crashing = self.crashing or pair in self.crash
        with self.lock:
            self.active += 1
            self.idle.clear()
            if self.active >= self.max_workers:
                self.full.set()

        def task():
            t0 = time.monotonic()
            try:
                if pair in self.crash:
                    self.full.wait(0.3)
                    self.broken.set()
                    time.sleep(0.3)                  # the others' futures fail first: the culprit is lost
                    raise BrokenProcessPool("a process in the pool was terminated abruptly")   # in flight
                out = fn(*args)
                if self.crashing:                    # a crash of another pair in flight takes this one too
                    self.broken.wait(0.3)
                if self.broken.is_set():
                    raise BrokenProcessPool("a process in the pool was terminated abruptly")
                return out
            finally:
                self.spans.append((pair, t0, time.monotonic()))
                with self.lock:
                    self.active -= 1
                    if not self.active:
                        self.idle.set()

        return self._ex.submit(task)

    def shutdown(self, wait=True, cancel_futures=False):
        self.shutdowns.append((wait, cancel_futures))
        self._ex.shutdown(wait=wait, cancel_futures=cancel_futures)


@pytest.fixture
def pools(monkeypatch):
    """Replace the process pool by :class:`ThreadPool`; returns ``(made, configure, watched)``:
    ``configure(**kw)`` sets the options of the pools made from then on; ``watched``: the parent
    pids the workers were told to watch."""
    made: list = []
    opts: dict = {}
    watched = []
    monkeypatch.setattr(jobs, "ProcessPoolExecutor",
                        lambda *a, **kw: ThreadPool(*a, **kw, **opts, made=made))
    monkeypatch.setattr(jobs, "_watch_parent", watched.append)     # a thread's parent is not this process
    monkeypatch.setattr(jobs, "_WORKER_CANCEL", None)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.setenv(var, "1")                                # _init_worker sets them: restored after
    return made, opts.update, watched


def _recording_match(seen: list):
    """The stand-in matcher, appending each pair's (source, target) vertex counts to ``seen``."""
    def match(s, t, **kw):
        seen.append((s.n_verts, t.n_verts))
        return fake_match(s, t, **kw)
    return match


def _nv(project_dir):
    with Project.open(project_dir) as p:
        return {pid: p.get_mesh(pid, "laa").n_verts for pid in p.laa_ids()}


def _pairs_of(rows):
    return {(r["source"], r["target"]) for r in rows}


# ------------------------------------------------------------------------------ the pool
def test_at_most_workers_pairs_run_at_once_and_each_worker_gets_its_threads_and_the_stop_event(
        cohort_project, pools):
    made, _, watched = pools
    now = {"n": 0, "most": 0, "hooks": set()}
    lock = threading.Lock()

    def counting(s, t, cancel=None, **kw):
        with lock:
            now["n"] += 1
            now["most"] = max(now["most"], now["n"])
            now["hooks"].add(cancel)
        time.sleep(0.03)
        with lock:
            now["n"] -= 1
        return fake_match(s, t, cancel=cancel, **kw)

    s = run_distances(cohort_project, workers=2, preset="test", match_fn=counting, threads_per_worker=3)
    assert (s["computed"], s["ok"], s["pending"]) == (12, 12, 0)
    assert now["most"] == 2                                   # both workers used, never a third pair
    assert len(made) == 1 and made[0].max_workers == 2
    assert made[0].context.get_start_method() == "spawn"     # never fork a process that holds torch threads
    assert made[0].threads_asked == {3}                       # each pair sets its worker's torch threads
    threads, stop, parent = made[0].initargs
    assert threads == 3 and parent == os.getpid() and watched and set(watched) == {os.getpid()}
    assert not stop.is_set() and now["hooks"] == {stop.is_set}   # the engine's cancel hook is the stop event
    assert os.environ["OMP_NUM_THREADS"] == os.environ["MKL_NUM_THREADS"] == "3"
    assert made[0].shutdowns and all(p.joins for p in made[0]._processes.values())
    assert not any(p.terminated for p in made[0]._processes.values())   # idle workers are not killed
    with Project.open(cohort_project) as p:
        assert len(p.pair_results(KEY, status="ok")) == 12 and p.check() == []


def test_cancel_starts_no_new_pair_tells_the_workers_and_discards_the_results_in_flight(cohort_project, pools):
    """Two workers: the first result comes in while the second pair is still running in a matcher
    that ignores the cancel hook; cancel then. That late result is not stored, no third pair starts,
    and the workers' stop event is set (what a cooperative engine polls)."""
    made, _, _ = pools
    nv = _nv(cohort_project)
    ids = list(nv)
    stop = threading.Event()
    started, hook_at_end = [], []

    def stubborn(s, t, cancel=None, **kw):
        started.append((s.n_verts, t.n_verts))
        if t.n_verts == nv[ids[2]]:                  # (0 -> 2): runs until the run was cancelled
            deadline = time.monotonic() + 5
            while not cancel() and time.monotonic() < deadline:
                time.sleep(0.01)
            hook_at_end.append(cancel())
        return fake_match(s, t, **kw)

    s = run_distances(cohort_project, workers=2, preset="test", match_fn=stubborn,
                      progress=lambda done, *a: stop.set() if done >= 1 else None, cancel=stop.is_set)
    assert s["cancelled"] is True and (s["computed"], s["pending"]) == (1, 11)
    assert started == [(nv[ids[0]], nv[ids[1]]), (nv[ids[0]], nv[ids[2]])]     # nothing new after the cancel
    assert hook_at_end == [True] and made[0].initargs[1].is_set()
    with Project.open(cohort_project) as p:
        assert _pairs_of(p.pair_results()) == {(ids[0], ids[1])} and p.check() == []
    # resume: the run computes the 11 missing pairs, the stored one is not redone
    s2 = run_distances(cohort_project, workers=2, preset="test", match_fn=fake_match)
    assert (s2["already"], s2["computed"], s2["pending"]) == (1, 11, 0)


def test_cancel_is_noticed_while_every_worker_is_busy(cohort_project, pools):
    """The cancel button pressed while both workers are in 3 s pairs (an engine that polls its
    cancel hook): the run stops within a fraction of a second, not when a pair ends."""
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=functools.partial(fake_match, delay=3.0),
                      cancel=stop.is_set)
    assert s["cancelled"] is True and (s["computed"], s["pending"]) == (0, 12)
    assert time.monotonic() - t0 < 1.5


def test_a_pair_that_kills_its_worker_is_found_by_rerunning_the_pairs_in_flight_alone(cohort_project, pools, caplog):
    """(1 -> 2) kills its worker while (1 -> 3) runs beside it: both are lost; the pool restarts,
    the two are rerun one at a time; (1 -> 2) kills the worker alone, so it is recorded as failed;
    (1 -> 3) and the rest are computed, two at a time again."""
    made, configure, _ = pools
    nv = _nv(cohort_project)
    ids = list(nv)
    configure(crash={(nv[ids[0]], nv[ids[1]])})

    runs = []

    def match(s, t, **kw):                       # (1 -> 3) rerun as a suspect outlasts the pool's 0.2 s wait
        runs.append((s.n_verts, t.n_verts))
        slow = runs.count((nv[ids[0]], nv[ids[2]])) == 2 and runs[-1] == (nv[ids[0]], nv[ids[2]])
        return fake_match(s, t, delay=0.4 if slow else 0.02, **kw)

    s = run_distances(cohort_project, workers=2, preset="test", match_fn=match)
    assert (s["computed"], s["ok"], s["failed"], s["pending"]) == (12, 11, 1, 0)
    assert len(made) == 3, [[p for p, *_ in pool.spans] for pool in made]   # restarted after each crash
    culprit = (nv[ids[0]], nv[ids[1]])
    first, alone, rest = ([p for p, *_ in pool.spans] for pool in made)
    assert sorted(first) == sorted([culprit, (nv[ids[0]], nv[ids[2]])])
    # the two suspects one at a time (in either order): the culprit kills the second pool alone
    assert alone == [culprit]                                   # lost while still in flight: it goes first
    spans = sorted(made[1].spans, key=lambda x: x[1])
    assert all(b[1] >= a[2] for a, b in zip(spans, spans[1:]))
    assert len(alone) + len(rest) == 12 and set(alone) | set(rest) == {(nv[a], nv[b]) for a in ids for b in ids if a != b}
    spans = sorted(made[2].spans, key=lambda x: x[1])
    assert spans[0][0] == (nv[ids[0]], nv[ids[2]]) and spans[1][1] >= spans[0][2]   # the last suspect alone too
    assert any(b[1] < a[2] for a, b in zip(spans[1:], spans[2:]))          # then two at once again
    # a crashed pool's workers get 2 s to exit (not the 10 s of the end of a run)
    assert made[0]._processes[0].joins[0] == pytest.approx(2.0, abs=0.1)
    assert sum("a distance worker process died; restarting the workers" in r.getMessage()
               for r in caplog.records) == 2
    assert all(pool.shutdowns for pool in made)
    with Project.open(cohort_project) as p:
        failed = p.pair_results(KEY, status="failed")
        assert _pairs_of(failed) == {(ids[0], ids[1])}
        assert "worker process died" in failed[0]["error"] and "--retry-failed" in failed[0]["error"]
        assert len(p.pair_results(KEY, status="ok")) == 11 and p.check() == []


def test_a_pool_that_broke_while_idle_loses_no_pair(cohort_project, pools):
    """The first submit finds the pool broken (a worker died between pairs): the pair goes back to
    the queue, the pool restarts, and nothing is recorded as failed."""
    made, configure, _ = pools
    configure(refuse_submits=[1])
    first = []
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=_recording_match(first))
    assert (s["computed"], s["ok"], s["failed"], s["pending"]) == (12, 12, 0, 0)
    nv = _nv(cohort_project)
    ids = list(nv)
    assert len(made) == 2 and made[0].spans == [] and first[0] == (nv[ids[0]], nv[ids[1]])


def test_a_cancel_after_a_worker_crash_blames_no_pair(cohort_project, pools):
    """A crash with two pairs in flight, then cancel before the suspects are rerun: neither is
    recorded as failed (the culprit is unknown), both stay missing for the next run."""
    made, configure, _ = pools
    nv = _nv(cohort_project)
    ids = list(nv)
    configure(crash={(nv[ids[0]], nv[ids[1]])})
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=fake_match, cancel=lambda: len(made) >= 2)
    assert s["cancelled"] is True and (s["computed"], s["failed"], s["pending"]) == (0, 0, 12)
    assert len(made) == 2 and made[1].spans == []              # nothing ran after the restart
    with Project.open(cohort_project) as p:
        assert p.pair_results() == []


def test_ctrl_c_in_the_parent_stops_the_workers_keeps_what_was_stored_and_releases_the_project(
        cohort_project, pools):
    made, _, _ = pools

    def progress(done, total, eta, msg):
        if done >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_distances(cohort_project, workers=2, preset="test", match_fn=functools.partial(fake_match, delay=0.05),
                      progress=progress)
    pool = made[0]
    assert pool.initargs[1].is_set() and pool.shutdowns                # the workers were told to stop
    assert not RunLock(cohort_project, "distances").path.exists()
    with Project.open(cohort_project) as p:
        assert len(p.pair_results()) == 1 and p.check() == []
    assert run_distances(cohort_project, workers=2, preset="test", match_fn=fake_match)["computed"] == 11


def test_shutdown_terminates_only_the_workers_that_ignore_the_stop_event():
    class Pool:
        def __init__(self, alive):
            self.idle = threading.Event()
            if not alive:
                self.idle.set()
            self._processes = {0: FakeProcess(self), 1: FakeProcess(self)}
            self.calls = []

        def shutdown(self, wait=True, cancel_futures=False):
            self.calls.append((wait, cancel_futures))

    stop = threading.Event()
    busy = Pool(alive=True)
    t0 = time.monotonic()
    jobs._shutdown(busy, stop, grace=0.2)
    assert busy.calls == [(False, True)]
    assert all(p.terminated for p in busy._processes.values())
    assert 0.15 <= time.monotonic() - t0 < 2.0                   # one grace period for all, not one each
    first, second = (p.joins for p in busy._processes.values())
    assert first[0] == pytest.approx(0.2, abs=0.05) and second[0] < 0.1 and first[1] == second[1] == 2
    done = Pool(alive=False)
    jobs._shutdown(done, stop, grace=5.0)
    assert not any(p.terminated for p in done._processes.values()) and done.calls == [(False, True)]
    empty = Pool(alive=False)
    empty._processes = None                                       # a pool that never started a process
    jobs._shutdown(empty, stop)
    assert empty.calls == [(False, True)]


def test_a_worker_starts_with_its_threads_its_stop_event_and_ignores_ctrl_c(monkeypatch):
    watched = []
    monkeypatch.setattr(jobs, "_watch_parent", watched.append)
    monkeypatch.setattr(jobs, "_WORKER_CANCEL", None)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.setenv(var, "1")
    before = signal.getsignal(signal.SIGINT)
    ev = threading.Event()
    try:
        jobs._init_worker(4, ev, 1234)
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
    assert jobs._WORKER_CANCEL is ev and watched == [1234]
    assert [os.environ[v] for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")] == ["4"] * 3
    jobs._init_worker(2, ev)                                      # no parent given: none watched
    assert watched == [1234]
    t = threading.Thread(target=jobs._init_worker, args=(1, ev))  # not the main thread: no signal change
    t.start()
    t.join()
    assert os.environ["OMP_NUM_THREADS"] == "1"


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")   # the SystemExit below
def test_a_worker_exits_when_its_parent_is_gone(monkeypatch):
    """The watch thread polls the parent's pid; once it changes (the run was killed), the worker exits."""
    parent = [4321]
    exits = []
    gone = threading.Event()
    monkeypatch.setattr(jobs.os, "getppid", lambda: parent[0])

    def fake_exit(code):
        exits.append(code)
        gone.set()
        raise SystemExit(code)                                    # ends the watch thread

    monkeypatch.setattr(jobs.os, "_exit", fake_exit)
    jobs._watch_parent(4321)
    watch = [t for t in threading.enumerate() if t.name == "laa-parent-watch"]
    assert len(watch) == 1 and watch[0].daemon                    # never keeps a worker alive by itself
    assert not gone.wait(1.3) and exits == []                     # the parent is there: nothing happens
    parent[0] = 1                                                 # re-parented to init
    assert gone.wait(3.0) and exits == [1]
    watch[0].join(2.0)


# ------------------------------------------------------------------------------ the run around it
def test_resume_computes_exactly_the_missing_pairs_and_keeps_the_stored_ones(cohort_project, pools):
    with Project.open(cohort_project) as p:
        p.save_pair("LAA-0001", "LAA-0002", KEY, {"distance": 123.0})
        p.save_failed_pair("LAA-0003", "LAA-0001", KEY, "stand-in failure")
    made, _, _ = pools
    seen = []
    match = _recording_match(seen)
    s = run_distances(cohort_project, preset="test", match_fn=match)
    assert (s["total"], s["already"], s["computed"], s["pending"]) == (12, 2, 10, 0)
    assert s["cancelled"] is False and made[0].max_workers == 2      # two workers unless told otherwise
    nv = _nv(cohort_project)
    assert len(seen) == 10 and (nv["LAA-0001"], nv["LAA-0002"]) not in seen
    with Project.open(cohort_project) as p:
        ids, _, Dd = p.distance_matrix(KEY)
        assert Dd[0, 1] == 123.0 and Dd[0, 2] == pytest.approx(fake_distance(p.get_mesh(ids[0], "laa"),
                                                                             p.get_mesh(ids[2], "laa")))
        assert _pairs_of(p.pair_results(KEY, status="failed")) == {("LAA-0003", "LAA-0001")}
    s = run_distances(cohort_project, workers=2, preset="test", match_fn=match, retry_failed=True)
    assert (s["already"], s["computed"], s["ok"], s["pending"]) == (11, 1, 1, 0)


def test_a_mesh_replaced_mid_run_discards_the_results_of_the_old_mesh(cohort_project, pools):
    ids = list(_nv(cohort_project))
    new_mesh = cup(radius=20, depth=30, n_around=14, n_rings=7, bend=6.0)
    replaced = []

    def progress(done, total, eta, msg):
        if done >= 1 and not replaced:
            with Project.open(cohort_project) as q:
                q.set_mesh(ids[3], "laa", new_mesh)
            replaced.append(done)

    s = run_distances(cohort_project, workers=1, preset="test", match_fn=fake_match, progress=progress)
    assert replaced == [1] and (s["computed"], s["discarded"], s["pending"]) == (6, 6, 6)
    with Project.open(cohort_project) as p:
        assert not [r for r in p.pair_results(KEY) if ids[3] in (r["source"], r["target"])]
    s = run_distances(cohort_project, workers=1, preset="test", match_fn=fake_match)
    assert (s["computed"], s["pending"]) == (6, 0)
    with Project.open(cohort_project) as p:
        _, _, Dd = p.distance_matrix(KEY)
        assert Dd[3, 0] == pytest.approx(fake_distance(new_mesh, p.get_mesh(ids[0], "laa")))
        assert Dd[0, 3] == pytest.approx(fake_distance(p.get_mesh(ids[0], "laa"), new_mesh))


def test_failures_on_a_mesh_replaced_mid_run_are_discarded_too(cohort_project, pools):
    """A pair that failed on the old mesh must not be kept as failed: failed pairs are not retried,
    so the new mesh's pair would never be computed."""
    ids = list(_nv(cohort_project))
    replaced = []

    def failing(s, t, **kw):
        raise ValueError("degenerate mesh (stand-in)")

    def progress(done, total, eta, msg):
        if done >= 1 and not replaced:
            with Project.open(cohort_project) as q:
                q.set_mesh(ids[3], "laa", cup(radius=20, depth=30, n_around=14, n_rings=7, bend=6.0))
            replaced.append(done)

    s = run_distances(cohort_project, workers=1, preset="test", match_fn=failing, progress=progress)
    assert (s["computed"], s["failed"], s["discarded"], s["pending"]) == (6, 6, 6, 6)
    with Project.open(cohort_project) as p:
        assert not [r for r in p.pair_results(KEY) if ids[3] in (r["source"], r["target"])]
    s = run_distances(cohort_project, workers=1, preset="test", match_fn=fake_match)     # no --retry-failed
    assert (s["computed"], s["ok"]) == (6, 6)


def test_a_frozen_preset_keeps_the_key_its_results_were_stored_under(cohort_project, pools):
    """An engine update that changes preset_key must not orphan a project's results (the demo)."""
    from laa_core.elastic.presets import get_preset

    frozen = get_preset("test").to_dict()
    run_distances(cohort_project, workers=1, preset=frozen, match_fn=fake_match)
    with Project.open(cohort_project) as p:
        assert p.get_setting("distance_key")["key"] == p.current_key() == preset_key(frozen)
        # pretend the results were stored by an older engine whose key function differed
        p._conn.execute("UPDATE pairs SET key = 'OLDKEY'")  # noqa: SLF001
        p.set_setting("distance_key", {"preset": p.get_setting("preset"), "key": "OLDKEY"})
        assert p.current_key() == "OLDKEY"
        assert np.all(np.isfinite(p.distance_matrix()[1]))
        setting = p.get_setting("preset")
    assert run_distances(cohort_project, workers=1, preset=setting, match_fn=fake_match)["computed"] == 0
    s = run_distances(cohort_project, workers=1, preset="test", match_fn=fake_match)  # a name: today's key
    assert s["computed"] == 12 and s["key"] == preset_key("test")
    with Project.open(cohort_project) as p:
        assert p.current_key() == preset_key("test") and p.pair_keys() == {"OLDKEY": 12, s["key"]: 12}


# ------------------------------------------------------------------------------ Dask, in this process
def test_dask_a_failed_task_is_a_failed_pair_and_only_the_runs_own_client_is_closed(
        cohort_project, dask_cluster, monkeypatch):
    distributed = pytest.importorskip("distributed")
    nv = _nv(cohort_project)
    real = jobs.compute_pair

    def flaky(source, target, *a):
        if source.n_verts == nv["LAA-0002"] and target.n_verts == nv["LAA-0003"]:
            raise RuntimeError("worker lost")
        out = real(source, target, *a)           # (a copy runs in the worker: what it saw goes in the result)
        out["params"] = {**(out.get("params") or {}), "threads": a[-1]}   # compute_pair's torch threads
        return out

    monkeypatch.setattr(jobs, "compute_pair", flaky)
    closed = []
    real_close = distributed.Client.close
    monkeypatch.setattr(distributed.Client, "close", lambda self, *a, **kw: (closed.append(self),
                                                                              real_close(self, *a, **kw))[1])
    submitted = []
    real_submit = distributed.Client.submit
    monkeypatch.setattr(distributed.Client, "submit", lambda self, fn, *a, **kw: (submitted.append(a[:2]),
                                                                                   real_submit(self, fn, *a, **kw))[1])
    calls = []
    s = run_distances(cohort_project, preset="test", match_fn=fake_match, scheduler=dask_cluster.scheduler_address,
                      progress=lambda *a: calls.append(a))
    assert (s["computed"], s["ok"], s["failed"], s["pending"]) == (12, 11, 1, 0) and s["cancelled"] is False
    assert calls[0] == (0, 12, None, "12 pairs to compute on Dask worker(s)")
    assert len(closed) == 1                                        # the client the run opened
    # each mesh went to the cluster once (scattered); the tasks carry references, not 12 x 2 copies
    assert len(submitted) == 12 and all(isinstance(m, distributed.Future) for pair in submitted for m in pair)
    assert len({m.key for pair in submitted for m in pair}) == 4
    with Project.open(cohort_project) as p:
        assert {r["params"]["threads"] for r in p.pair_results(KEY, status="ok")} == {1}   # one a Dask task by default
        (row,) = p.pair_results(KEY, status="failed")
        assert (row["source"], row["target"]) == ("LAA-0002", "LAA-0003")
        assert row["error"] == "Dask task failed: RuntimeError: worker lost"
    monkeypatch.setattr(jobs, "compute_pair", real)                 # the failed pair alone, retried
    s = run_distances(cohort_project, preset="test", match_fn=fake_match, scheduler=dask_cluster.scheduler_address,
                      retry_failed=True)
    assert (s["already"], s["computed"], s["ok"], s["pending"]) == (11, 1, 1, 0)
    with Project.open(cohort_project) as p:
        p.invalidate_pairs()
    closed.clear()
    with distributed.Client(dask_cluster) as client:
        s = run_distances(cohort_project, preset="test", match_fn=fake_match, scheduler=client)
        assert s["computed"] == 12 and client not in closed and client.status == "running"


def test_dask_ctrl_c_cancels_the_submitted_tasks(cohort_project, dask_cluster, monkeypatch):
    distributed = pytest.importorskip("distributed")
    cancelled = []
    real_cancel = distributed.Client.cancel
    monkeypatch.setattr(distributed.Client, "cancel", lambda self, futs, *a, **kw: (cancelled.append(len(futs)),
                                                                                     real_cancel(self, futs, *a, **kw))[1])

    def progress(done, total, eta, msg):
        if done >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_distances(cohort_project, preset="test", match_fn=functools.partial(fake_match, delay=0.1),
                      scheduler=dask_cluster.scheduler_address, progress=progress)
    assert cancelled == [12]                                       # every task the run submitted
    assert not RunLock(cohort_project, "distances").path.exists()
    with Project.open(cohort_project) as p:
        assert len(p.pair_results()) == 1


_RELEASE = threading.Event()   # module level: the Dask workers find it by reference


def _held_match(source, target, **kw):
    """A matcher that ignores the cancel hook (a Dask task gets none) and runs until released."""
    _RELEASE.wait(10)
    return fake_match(source, target, **kw)


def test_dask_cancel_is_noticed_while_every_worker_is_busy(cohort_project, dask_cluster):
    """Cancel pressed while both Dask workers are in long pairs: the run returns at its next poll,
    without waiting for a pair to finish, and stores nothing."""
    stop = threading.Event()
    _RELEASE.clear()
    timer = threading.Timer(0.3, stop.set)
    timer.start()
    try:
        s = run_distances(cohort_project, preset="test", match_fn=_held_match,
                          scheduler=dask_cluster.scheduler_address, cancel=stop.is_set)
    finally:
        _RELEASE.set()
        timer.cancel()
    assert s["cancelled"] is True and (s["computed"], s["pending"]) == (0, 12)
    with Project.open(cohort_project) as p:
        assert p.pair_results() == []


def test_dask_on_a_gpu_the_workers_can_use_and_a_cluster_without_workers(cohort_project, dask_cluster, monkeypatch):
    """device cuda:0 on workers that have one (a GPU pretended in this process, where the in-process
    workers run): the pairs run there; a cluster with no worker at all is one clear error."""
    torch = pytest.importorskip("torch")
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    s = run_distances(cohort_project, preset="test", match_fn=fake_match, device="cuda:0",
                      scheduler=dask_cluster.scheduler_address)
    assert (s["computed"], s["ok"]) == (12, 12)
    with Project.open(cohort_project) as p:
        assert {r["device"] for r in p.pair_results(KEY)} == {"cuda:0"}
        p.invalidate_pairs()
    monkeypatch.setattr(distributed.Client, "run", lambda self, fn, *a, **kw: {})    # no worker answers
    with pytest.raises(ProjectError, match=r"^--device cuda:0: the Dask cluster has no worker that can use it; "
                                           r"use --device cpu or workers with a GPU$"):
        run_distances(cohort_project, preset="test", match_fn=fake_match, device="cuda:0",
                      scheduler=dask_cluster.scheduler_address)
    with Project.open(cohort_project) as p:
        assert p.pair_results() == []


def test_a_dask_run_without_the_distributed_package_is_one_clear_error(cohort_project, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)          # import distributed -> ImportError
    with pytest.raises(ProjectError, match="^the Dask scheduler option needs the 'distributed' package; install it"):
        run_distances(cohort_project, preset="test", match_fn=fake_match, scheduler="tcp://127.0.0.1:8786")
    with Project.open(cohort_project) as p:
        assert p.pair_results() == [] and p.get_setting("distance_key") is None
    assert not RunLock(cohort_project, "distances").path.exists()
