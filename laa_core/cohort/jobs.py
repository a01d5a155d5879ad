"""Background pairwise distances: every missing ordered pair of a project, in worker processes.

:func:`run_distances` is what the GUI (in a worker) and ``laa-studio distances`` call. Design:

- The parent process is the only writer: it reads the meshes, hands each pair to a worker
  process (``ProcessPoolExecutor``, *spawn* context, torch threads per worker = cores / workers)
  or to a Dask cluster (``scheduler="tcp://..."`` or a ``distributed.Client``), and stores each
  result the moment it comes back, in its own short transaction (:meth:`Project.save_pair`).
- At most ``workers`` pairs are in flight. Ctrl-C, a crash or ``kill -9`` therefore loses at
  most those; running again computes exactly the pairs that are still missing (resume).
- ``cancel()`` returning True stops cleanly: no new pair starts, in-flight ones are asked to
  stop (the engine's own ``cancel`` hook) and their results are discarded.
- A pair that fails (bad mesh, NaN distance, engine error) is stored as ``failed`` with its
  message; the run goes on. Failed pairs are not retried unless ``retry_failed=True``.
- A result computed on a mesh that was replaced while it ran is discarded (mesh hashes).

Both directions are computed and stored; the matrix used downstream is their mean
(docs/METHOD.md §4, :meth:`Project.distance_matrix`).
"""
from __future__ import annotations

import importlib
import logging
import math
import os
import signal
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from laa_core import env
from laa_core.cohort.store import Project, ProjectError, RunLock
from laa_core.elastic.presets import get_preset, preset_key
from laa_core.elastic.result import poor_fit
from laa_core.errors import Cancelled
from laa_core.system import format_eta

log = logging.getLogger(__name__)



# ------------------------------------------------------------------------------ keys and matchers
def default_match_fn():
    """The matcher used when none is given: ``$LAA_STUDIO_MATCH_FN`` if set, else the elastic engine."""
    spec = env.get(env.MATCH_FN)
    if spec:
        return _load_callable(spec)
    from laa_core.elastic import match

    return match


def _load_callable(spec: str):
    module, _, name = spec.partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise ProjectError(f"{env.MATCH_FN}={spec!r} does not name a function 'module:function' ({exc})") from None


# ------------------------------------------------------------------------------ the worker side
_WORKER_CANCEL = None  # a multiprocessing Event, set in each worker by _init_worker


def _watch_parent(parent_pid: int) -> None:
    """Exit this worker as soon as its parent is gone (``kill -9`` of the run): no orphan keeps computing."""
    import threading

    def loop():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=loop, name="laa-parent-watch", daemon=True).start()


def _init_worker(threads: int, cancel_event, parent_pid: int | None = None) -> None:
    """Worker process start-up: ignore Ctrl-C (the parent handles it), set torch threads,
    watch the parent."""
    global _WORKER_CANCEL
    _WORKER_CANCEL = cancel_event
    if parent_pid is not None:
        _watch_parent(parent_pid)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread (never in a pool worker, but be safe)
        pass
    # before torch is imported (by the matcher), so its thread pools start at this size
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)


def compute_pair(source, target, preset, device, match_fn, threads=None) -> dict:
    """Match one directed pair (two ``TriMesh``) in this process; never raises (errors come back as
    ``{"error": message}``, a cancelled match as ``{"cancelled": True}``).

    Returns the result's fields (``distance, energy, varifold, iterations, seconds, device,
    converged, params``) plus ``path`` ((T+1, n, 3) float32 mm) and ``faces`` ((f, 3) int32).
    """
    t0 = time.perf_counter()
    try:
        fn = match_fn if callable(match_fn) else (_load_callable(match_fn) if match_fn else default_match_fn())
        torch = sys.modules.get("torch")  # loaded by the real engine; a stand-in may not need it
        if threads and torch is not None and torch.get_num_threads() != threads:
            torch.set_num_threads(threads)
        cancel = _WORKER_CANCEL.is_set if _WORKER_CANCEL is not None else None
        res = fn(source, target, preset=preset, device=device, cancel=cancel)
        out = res.to_dict() if hasattr(res, "to_dict") else dict(res)
        out = {k: out.get(k) for k in ("distance", "energy", "varifold", "iterations", "seconds", "device",
                                       "converged", "params")}
        path = getattr(res, "path", None) if not isinstance(res, dict) else res.get("path")
        faces = getattr(res, "faces", None) if not isinstance(res, dict) else res.get("faces")
        if path is not None:
            out["path"] = np.asarray(path, dtype=np.float32)
            out["faces"] = np.asarray(faces if faces is not None else source.faces, dtype=np.int32)
        if out.get("seconds") is None:
            out["seconds"] = time.perf_counter() - t0
        return out
    except BaseException as exc:  # noqa: BLE001 - a pair's failure must not stop the run
        if isinstance(exc, (Cancelled, KeyboardInterrupt, SystemExit)):
            return {"cancelled": True}
        msg = str(exc) or type(exc).__name__
        if not isinstance(exc, ValueError):  # unexpected: keep the origin for the log
            msg = f"{type(exc).__name__}: {msg}"
            log.debug("pair failed:\n%s", traceback.format_exc())
        return {"error": msg, "seconds": time.perf_counter() - t0, "device": device}


# ------------------------------------------------------------------------------ the parent side
class _Progress:
    """done/total bookkeeping and the ETA (rate of this run's finished pairs times the rest)."""

    def __init__(self, total: int, already: int, callback, workers: int):
        self.total, self.done, self.callback = total, already, callback
        self.t0 = time.monotonic()
        self.finished_here = 0
        self.workers = workers

    def step(self, message: str) -> None:
        self.done += 1
        self.finished_here += 1
        self.report(message)

    def eta(self):
        if self.finished_here == 0:
            return None
        rate = (time.monotonic() - self.t0) / self.finished_here
        return rate * (self.total - self.done)

    def report(self, message: str) -> None:
        if self.callback is not None:
            self.callback(self.done, self.total, self.eta(), message)


#: Most local worker processes per CPU core (``run_distances``): more only fill the memory.
MAX_WORKERS_PER_CORE = 4


def run_distances(project_dir, workers: int = 2, device: str = "cpu", scheduler=None, preset="laa",
                  progress=None, cancel=None, match_fn=None, retry_failed: bool = False,
                  threads_per_worker: int | None = None) -> dict:
    """Compute and store every missing ordered pair of the project's LAA meshes.

    project_dir: the project folder. workers: worker processes (local runs; >= 1).
    device: ``cpu`` or ``cuda`` (passed to the engine). scheduler: None (local processes),
    ``"tcp://host:port"`` or a ``distributed.Client`` (Dask cluster). preset: engine preset
    name or dict; its key (:func:`laa_core.elastic.presets.preset_key`) tags every result.
    progress(done, total, eta_seconds | None, message): after each finished pair.
    cancel() -> bool: polled; True stops the run cleanly.
    match_fn: the matcher ``f(source, target, preset=, device=, cancel=) -> MatchResult``
    (default :func:`default_match_fn`); for Dask and processes it must be importable (picklable).

    Returns ``{"key", "total", "already", "computed", "ok", "failed", "discarded", "cancelled",
    "seconds", "pending"}`` (counts of ordered pairs; ``pending`` = still missing afterwards) and
    ``poor_fit``: ``[{"source", "target", "why"}]`` for the pairs computed in this run whose
    endpoint did not reach the target (:func:`laa_core.elastic.result.poor_fit`).
    """
    t0 = time.monotonic()
    workers = int(workers)
    if workers < 1:
        raise ProjectError(f"workers must be at least 1 (got {workers})")
    if scheduler is None:
        cores = os.cpu_count() or 1
        if workers > MAX_WORKERS_PER_CORE * cores:
            # each worker is a process with its own copy of torch and the engine (hundreds of MB)
            raise ProjectError(f"--workers {workers} is more than {MAX_WORKERS_PER_CORE} per core of this "
                               f"machine's {cores}: each worker is a process of its own; use at most "
                               f"{MAX_WORKERS_PER_CORE * cores} (or --scheduler for a cluster)")
        check_device(device)
    elif device not in ("cpu", "cuda") and not str(device).startswith("cuda:"):
        raise ProjectError(f"device {device!r} unknown; use 'cpu' or 'cuda'")
    project = Project.open(project_dir)
    if project.read_only:
        project.close()
        raise ProjectError(f"the project {project.root} is read-only; distances cannot be stored in it. "
                           "Copy it to a writable folder first")
    lock = RunLock(project.root, "distances")
    try:
        lock.acquire()
    except BaseException:
        project.close()
        raise
    if lock.took_over:
        log.warning("took over a stale distance-run lock of process %s", lock.took_over.get("pid"))
    try:
        key = preset_key(preset)
        if isinstance(preset, dict):  # frozen parameters: keep the key their results were stored under
            used = project.get_setting("distance_key")
            if isinstance(used, dict) and used.get("preset") == preset and used.get("key"):
                key = used["key"]
        params = get_preset(preset).to_dict()
        ids = project.laa_ids()
        if len(ids) < 2:
            raise ProjectError(f"the project {project.root} has {len(ids)} patient(s) with an LAA mesh; "
                               "add at least two ('laa-studio project add') before computing distances")
        todo = project.missing_pairs(key, retry_failed=retry_failed)
        total = len(ids) * (len(ids) - 1)
        summary = {"key": key, "total": total, "already": total - len(todo), "computed": 0, "ok": 0,
                   "failed": 0, "discarded": 0, "cancelled": False, "seconds": 0.0, "pending": len(todo),
                   "poor_fit": []}
        prog = _Progress(total, total - len(todo), progress, workers)
        if not todo:
            prog.report("all pairs already computed")
            summary["seconds"] = time.monotonic() - t0
            return summary
        if match_fn is None:
            match_fn = default_match_fn()
        setting = preset if isinstance(preset, str) else params
        meshes = {pid: project.get_mesh(pid, "laa") for pid in ids}
        shas = project.mesh_shas("laa")
        started = []

        def mark_started():
            """Record the run's preset and key once its first result is in: a run that cannot
            start (no scheduler, a missing mesh) leaves the project's settings as they were."""
            if not started:
                project.set_setting("preset", setting)
                project.set_setting("distance_key", {"preset": setting, "key": key})
                started.append(True)
        prog.report(f"{len(todo)} pairs to compute on {workers if scheduler is None else 'Dask'} worker(s)")

        def store(pair, out):
            try:
                _store(pair, out)
            except ProjectError as exc:  # the patient was removed meanwhile: drop this result
                log.info("result of %s discarded: %s", pair, exc)
                summary["discarded"] += 1

        def _store(pair, out):
            src, tgt = pair
            if out.get("cancelled"):
                summary["discarded"] += 1
                return
            mark_started()
            if "error" in out:
                saved = project.save_failed_pair(src, tgt, key, out["error"], params=params,
                                                 seconds=out.get("seconds"), device=out.get("device"),
                                                 mesh_shas=(shas[src], shas[tgt]))
                msg = f"{src} -> {tgt}: failed ({out['error']})"
                status = "failed"
            else:
                out = dict(out)
                out["params"] = {**params, **(out.get("params") or {})}
                saved = project.save_pair(src, tgt, key, out, mesh_shas=(shas[src], shas[tgt]))
                d = out.get("distance")
                ok = d is not None and math.isfinite(float(d))
                msg = (f"{src} -> {tgt}: d = {float(d):.4g} ({(out.get('seconds') or 0):.1f} s)" if ok
                       else f"{src} -> {tgt}: failed (distance is not finite)")
                status = "ok" if ok else "failed"
                why = poor_fit(out) if ok and saved else None
                if why:  # the endpoint did not reach the target: listed in the summary (elastic/result.py)
                    summary["poor_fit"].append({"source": src, "target": tgt, "why": why})
                    msg += f"; poor fit: {why}"
            if not saved:
                summary["discarded"] += 1
                return
            summary["computed"] += 1
            summary[status] += 1
            prog.step(msg)

        def task_args(pair, pool=meshes):
            return (pool[pair[0]], pool[pair[1]], preset, device, match_fn)

        if scheduler is None:
            cores = os.cpu_count() or 1
            threads = threads_per_worker or max(1, cores // workers)
            cancelled = _run_local(todo, task_args, store, workers, threads, cancel)
        else:
            cancelled = _run_dask(todo, task_args, store, scheduler, cancel, threads_per_worker or 1)
        summary["cancelled"] = cancelled
        summary["pending"] = len(project.missing_pairs(key, retry_failed=retry_failed))
        summary["seconds"] = time.monotonic() - t0
        if cancelled:
            prog.report(f"cancelled; {summary['pending']} pairs left (run again to resume)")
        return summary
    finally:
        lock.release()
        project.close()


def check_device(device) -> str:
    """Raise ProjectError unless ``device`` (``cpu``, ``cuda`` or ``cuda:N``) can be used here.

    Checked before any work is scheduled, so that an unusable device is one clear error rather
    than every pair stored as failed. Returns ``device``.
    """
    device = str(device)
    if device == "cpu":
        return device
    if device != "cuda" and not (device.startswith("cuda:") and device[5:].isdigit()):
        raise ProjectError(f"device {device!r} unknown; use 'cpu' or 'cuda' (or 'cuda:N')")
    import torch

    if not torch.cuda.is_available():
        raise ProjectError(f"--device {device} was asked for but no CUDA GPU is usable here (torch "
                           f"{torch.__version__}); use --device cpu")
    index = int(device[5:]) if ":" in device else 0
    if index >= torch.cuda.device_count():
        raise ProjectError(f"--device {device}: this machine has {torch.cuda.device_count()} CUDA GPU(s) "
                           f"(cuda:0..cuda:{torch.cuda.device_count() - 1})")
    return device


def _cuda_ok(device: str) -> bool:
    """On a Dask worker: can it use ``device``?"""
    try:
        check_device(device)
    except ProjectError:
        return False
    return True


def _run_local(todo, task_args, store, workers, threads, cancel) -> bool:
    """Run pairs on a spawn-context process pool, at most ``workers`` in flight. True if cancelled.

    If a worker process dies (out of memory, a crash in native code), the pool is restarted and
    the pairs that were in flight are run again one at a time; a pair that kills its worker while
    it runs alone is recorded as failed, so one bad pair cannot stop a run.
    """
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    stop = ctx.Event()

    def new_pool():
        return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=(threads, stop, os.getpid()))

    pool = new_pool()
    queue = list(todo)
    running: dict = {}
    suspects: list = []  # pairs in flight during a worker crash: rerun alone to find the culprit
    rerunning: set = set()  # the suspect now running: nothing runs beside it
    cancelled = False
    try:
        while queue or running or suspects:
            if cancel is not None and not cancelled and cancel():
                cancelled = True
                stop.set()
                queue.clear()
                suspects.clear()
            limit = 1 if suspects or rerunning else workers
            broken = False
            while (suspects or queue) and len(running) < limit:
                from_suspects = bool(suspects)
                pair = suspects.pop(0) if from_suspects else queue.pop(0)
                try:
                    running[pool.submit(compute_pair, *task_args(pair), threads)] = pair
                except BrokenProcessPool:  # a worker died since the last wait: not this pair's fault
                    (suspects if from_suspects else queue).insert(0, pair)
                    broken = True
                    break
                if from_suspects:
                    rerunning.add(pair)
            if not running and not broken:
                break
            # (after a failed submit: only collect what has finished, the rest counts as lost)
            done, _ = wait(list(running), timeout=0.0 if broken else 0.2, return_when=FIRST_COMPLETED)
            for fut in done:
                pair = running.pop(fut)
                rerunning.discard(pair)
                try:
                    out = fut.result()
                except BrokenProcessPool:
                    broken = True
                    running[fut] = pair  # handled with the other in-flight pairs below
                    continue
                if not cancelled:  # in-flight results of a cancelled run are discarded
                    store(pair, out)
            if broken:
                log.warning("a distance worker process died; restarting the workers")
                lost = list(running.values())
                running.clear()
                rerunning.clear()
                _shutdown(pool, stop, grace=2.0)
                if len(lost) == 1 and not cancelled:
                    store(lost[0], {"error": "the worker process died while matching this pair (out of memory "
                                             "or a crash in native code); check and resample the two meshes, "
                                             "then retry it with --retry-failed"})
                elif not cancelled:
                    suspects.extend(lost)
                pool = new_pool()
        return cancelled
    except BaseException:
        stop.set()
        raise
    finally:
        for fut in running:
            fut.cancel()
        _shutdown(pool, stop)


def _shutdown(pool: ProcessPoolExecutor, stop, grace: float = 10.0) -> None:
    """Shut the pool down; workers that ignore the stop event for ``grace`` s are terminated."""
    procs = list(getattr(pool, "_processes", {}) .values()) if getattr(pool, "_processes", None) else []
    pool.shutdown(wait=False, cancel_futures=True)
    deadline = time.monotonic() + grace
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
        if p.is_alive():
            p.terminate()
            p.join(2)


def _run_dask(todo, task_args, store, scheduler, cancel, threads) -> bool:
    """Run pairs on a Dask distributed cluster (each mesh scattered once). True if cancelled."""
    try:
        from distributed import Client, wait as dask_wait
    except ImportError:
        raise ProjectError("the Dask scheduler option needs the 'distributed' package; install it") from None
    own = not isinstance(scheduler, Client)
    try:
        client = Client(scheduler, timeout=30) if own else scheduler
    except (OSError, TimeoutError, ValueError) as exc:
        raise ProjectError(f"cannot reach the Dask scheduler at {scheduler} ({exc}); check the address "
                           "and that 'dask scheduler' is running") from None
    cancelled = False
    futures: dict = {}
    try:
        device = task_args(todo[0])[3]
        if str(device) != "cpu":
            ok = client.run(_cuda_ok, device)
            bad = [w for w, good in ok.items() if not good]
            if not ok or bad:
                which = f"{len(bad)} of the Dask cluster's {len(ok)} workers cannot" if ok else \
                    "the Dask cluster has no worker that can"
                raise ProjectError(f"--device {device}: {which} use it; use --device cpu or workers with a GPU")
        remote = {}
        for pair in todo:
            for pid in pair:
                if pid not in remote:
                    remote[pid] = client.scatter(task_args((pid, pid))[0], hash=False)
        for pair in todo:
            args = task_args(pair, pool=remote)
            futures[client.submit(compute_pair, *args, threads, pure=False)] = pair
        remaining = set(futures)
        while remaining:
            if cancel is not None and cancel():
                cancelled = True
                client.cancel(list(remaining))
                break
            try:
                done, remaining = dask_wait(list(remaining), timeout=None if cancel is None else 0.5,
                                            return_when="FIRST_COMPLETED")
            except TimeoutError:  # nothing finished within the polling interval
                continue
            for fut in done:
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker etc.: record the pair as failed
                    out = {"error": f"Dask task failed: {type(exc).__name__}: {exc}"}
                store(futures[fut], out)
            remaining = set(remaining)
        return cancelled
    except BaseException:
        client.cancel(list(futures))
        raise
    finally:
        if own:
            client.close()


def format_progress(done: int, total: int, eta, message: str = "") -> str:
    """One progress line: ``[ 12/190]  6%  ETA 3 min 10 s  LAA-0001 -> LAA-0002: d = 1.2 (4.0 s)``."""
    pct = 100.0 * done / total if total else 100.0
    width = len(str(total))
    return f"[{done:>{width}}/{total}] {pct:3.0f}%  {format_eta(eta) or 'ETA unknown'}  {message}"
