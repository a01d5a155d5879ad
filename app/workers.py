"""The one place where Qt meets background work.

A :class:`Job` runs ``fn(progress, cancel)`` off the GUI thread and reports
through Qt signals, which Qt delivers on the GUI thread:

- ``progress(fraction, eta_seconds, message)``: fraction in [0, 1], ETA in
  seconds or -1 when unknown;
- ``finished(result)``, ``failed(message)``, ``cancelled()``.

``progress(fraction, message="", eta=None)`` and ``cancel() -> bool`` are the
callbacks ``fn`` receives: the core's own ``progress``/``cancel`` convention.
A function that stops on ``cancel()`` raises a ``laa_core.errors.Cancelled``
(any subclass); the job then ends ``cancelled``, not ``failed``. ``cancel`` is an
``app.cancel_gate.CancelGate``: work that stores its result calls ``cancel.commit()``
just before writing; a cancel after that is refused (``Job.cancel()`` returns False) and
the job ends ``done``. So ``cancelled`` always means that the work stored nothing.

Two drivers, same interface:

- ``ThreadJob``: a Python thread in this process. For work that itself fans
  out to worker processes (``laa_core.cohort.jobs.run_distances``) or is
  short (a clip preview).
- ``ProcessJob``: a separate ``spawn`` process (CNN segmentation, training):
  the target is a module-level function named ``"module:function"``, progress
  comes back through a queue polled on the GUI thread, cancel sets an event
  (and the process is terminated if it does not stop in time).

VTK objects are never touched here; results are plain arrays / TriMesh /
dicts, and the GUI thread turns them into pictures.
"""
from __future__ import annotations

import importlib
import logging
import multiprocessing as mp
import queue
import threading
import time
import traceback
import weakref

from PySide6 import QtCore

from app.cancel_gate import CancelGate
from app.core_api import user_message
from laa_core.errors import Cancelled

LOG = logging.getLogger("laa_studio.jobs")

CANCEL_GRACE_S = 10.0


class Job(QtCore.QObject):
    """A unit of background work with progress, ETA and cancel (see module doc)."""

    progress = QtCore.Signal(float, float, str)
    finished = QtCore.Signal(object)
    failed = QtCore.Signal(str)
    cancelled = QtCore.Signal()
    state_changed = QtCore.Signal(str)

    STATES = ("queued", "running", "done", "failed", "cancelled")

    def __init__(self, name: str, kind: str = "", resume: dict | None = None, parent=None,
                 gate: CancelGate | None = None):
        super().__init__(parent)
        self.name = name
        self.kind = kind or name
        self.resume = resume  # a JSON dict that lets a later session start this job again
        self.state = "queued"
        self.fraction = 0.0
        self.eta = -1.0
        self.message = ""
        self.result = None
        self.error = ""
        self.t_start = None
        self._gate = gate or CancelGate()
        self._cancel = self._gate.requested  # set: a cancel was accepted (or the app exits)

    # -- callbacks for the work function --------------------------------------------------
    def _report(self, fraction: float, message: str = "", eta: float | None = None):
        fraction = float(min(max(fraction, 0.0), 1.0))
        if eta is None or eta < 0:
            elapsed = time.monotonic() - (self.t_start or time.monotonic())
            eta = elapsed * (1 - fraction) / fraction if fraction > 0.02 else -1.0
        self.progress.emit(fraction, float(eta), str(message))

    def is_cancel_requested(self) -> bool:
        return self._cancel.is_set()

    # -- GUI side -------------------------------------------------------------------------
    def cancel(self) -> bool:
        """Ask the work to stop; it ends with ``cancelled``, having stored nothing.

        False when the job is not running or is already storing its result (past
        ``cancel.commit()``): it then finishes as ``done``.
        """
        if self.state not in ("queued", "running"):
            return False
        if not self._gate.request():
            LOG.info("cancel refused (already storing its result): %s", self.name)
            return False
        LOG.info("cancel requested: %s", self.name)
        return True

    @property
    def committed(self) -> bool:
        """True once the work passed its point of no return (it is storing its result)."""
        return self._gate.committed.is_set()

    @property
    def active(self) -> bool:
        return self.state in ("queued", "running")

    def _set_state(self, state: str):
        self.state = state
        self.state_changed.emit(state)

    @QtCore.Slot(float, float, str)
    def _on_progress(self, fraction, eta, message):
        self.fraction, self.eta, self.message = fraction, eta, message

    def _finish(self, kind: str, payload=None):
        if not self.active:
            return
        if kind == "done":
            self.result = payload
            self.fraction = 1.0
            self._set_state("done")
            self.finished.emit(payload)
        elif kind == "cancelled":
            self._set_state("cancelled")
            self.cancelled.emit()
        else:
            self.error = str(payload)
            self._set_state("failed")
            self.failed.emit(self.error)
        LOG.info("job %s: %s%s", self.name, self.state, f" ({self.error})" if self.error else "")

    def start(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def wait(self, timeout: float = 30.0) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError


class _Relay(QtCore.QObject):
    """Carries a worker thread's end to the GUI thread (queued connection)."""

    ended = QtCore.Signal(str, object)


class ThreadJob(Job):
    """Runs ``fn(progress, cancel)`` in a Python thread of this process."""

    def __init__(self, name, fn, kind="", resume=None, parent=None):
        super().__init__(name, kind, resume, parent)
        self.fn = fn
        self._thread = None
        self._relay = _Relay()
        self._relay.ended.connect(self._finish, QtCore.Qt.QueuedConnection)
        self.progress.connect(self._on_progress)

    def start(self):
        self.t_start = time.monotonic()
        self._set_state("running")
        self._thread = threading.Thread(target=self._run, name=f"job-{self.name}", daemon=True)
        _THREAD_JOBS.add(self)
        self._thread.start()

    def _run(self):
        try:
            result = self.fn(self._report, self._gate)
            if self._gate.stopped():
                self._relay.ended.emit("cancelled", None)
            else:
                self._relay.ended.emit("done", result)
        except BaseException as exc:  # noqa: BLE001 - every failure is shown to the user
            if isinstance(exc, Cancelled) or self._gate.stopped():
                self._relay.ended.emit("cancelled", None)
            else:
                LOG.error("job %s failed:\n%s", self.name, traceback.format_exc())
                self._relay.ended.emit("failed", user_message(exc))

    def wait(self, timeout: float = 30.0) -> bool:
        """Block until the thread ends (False on timeout)."""
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()


#: Every ThreadJob started in this process, also those a panel starts itself (previews, outside
#: any JobManager), while it exists: :func:`wait_for_threads` ends them before the exit.
_THREAD_JOBS: "weakref.WeakSet[ThreadJob]" = weakref.WeakSet()


def wait_for_threads(timeout_s: float = 5.0) -> bool:
    """Cancel every running ThreadJob of this process and wait up to ``timeout_s`` for their
    threads (False if one is still running). A daemon thread still inside a C++ library (VTK,
    pymeshlab) when the interpreter exits aborts the process: closing the window while the
    Ostium preview clipped ended in 'terminate called without an active exception' (exit code 134)."""
    live = [j for j in list(_THREAD_JOBS) if j._thread is not None and j._thread.is_alive()]
    for j in live:
        j._gate.request()
    t0 = time.monotonic()
    for j in live:
        j._thread.join(max(0.0, timeout_s - (time.monotonic() - t0)))
    return not any(j._thread.is_alive() for j in live)


# ---- process driver ------------------------------------------------------------------------
def _child_main(target: str, args: tuple, kwargs: dict, q, gate: CancelGate):
    """Entry point of a ProcessJob's child: runs target(*args, progress=, cancel=gate, **kwargs)."""
    def progress(fraction, message="", eta=None):
        q.put(("progress", float(fraction), -1.0 if eta is None else float(eta), str(message)))

    try:
        module, func = target.split(":")
        fn = getattr(importlib.import_module(module), func)
        result = fn(*args, progress=progress, cancel=gate, **kwargs)
        q.put(("cancelled",) if gate.stopped() else ("done", result))
    except BaseException as exc:  # noqa: BLE001
        if isinstance(exc, Cancelled) or gate.stopped():
            q.put(("cancelled",))
        else:
            msg = str(exc) if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            q.put(("failed", msg, traceback.format_exc()))


class ProcessJob(Job):
    """Runs ``"module:function"(*args, progress=, cancel=, **kwargs)`` in a spawned process.

    The result must be picklable and small (write large results to the project
    store from the child and return a summary).
    """

    POLL_MS = 100

    def __init__(self, name, target: str, args=(), kwargs=None, kind="", resume=None, parent=None):
        ctx = mp.get_context("spawn")
        super().__init__(name, kind, resume, parent, gate=CancelGate.for_processes(ctx))
        self.target, self.args, self.kwargs = target, tuple(args), dict(kwargs or {})
        self._q = ctx.Queue()
        self._proc = ctx.Process(target=_child_main, name=f"job-{name}", daemon=True,
                                 args=(target, self.args, self.kwargs, self._q, self._gate))
        self._timer = QtCore.QTimer(self)
        self._timer.setInterval(self.POLL_MS)
        self._timer.timeout.connect(self._poll)
        self._cancel_at = None
        self.progress.connect(self._on_progress)

    def start(self):
        self.t_start = time.monotonic()
        self._set_state("running")
        self._proc.start()
        self._timer.start()

    def cancel(self) -> bool:
        accepted = super().cancel()
        if accepted:
            self._cancel_at = time.monotonic()
        return accepted

    def _poll(self):
        while True:
            try:
                msg = self._q.get_nowait()
            except queue.Empty:
                break
            except (EOFError, OSError):
                break
            if msg[0] == "progress":
                self._report(msg[1], msg[3], msg[2] if msg[2] >= 0 else None)
            elif msg[0] == "done":
                self._end("done", msg[1])
                return
            elif msg[0] == "cancelled":
                self._end("cancelled")
                return
            else:
                LOG.error("job %s failed in its process:\n%s", self.name, msg[2])
                self._end("failed", msg[1])
                return
        if not self._proc.is_alive():
            code = self._proc.exitcode
            stopped = self._gate.stopped()
            self._end("cancelled" if stopped else "failed", None if stopped else
                      f"the worker process of '{self.name}' stopped unexpectedly (exit code {code}).")
        elif self._cancel_at is not None and time.monotonic() - self._cancel_at > CANCEL_GRACE_S:
            LOG.warning("job %s did not stop in %.0f s: terminating its process", self.name,
                        CANCEL_GRACE_S)
            self._proc.terminate()

    def _end(self, kind, payload=None):
        self._timer.stop()
        self._proc.join(2.0)
        if self._proc.is_alive():
            self._proc.terminate()
        self._finish(kind, payload)

    def wait(self, timeout: float = 30.0) -> bool:
        """Pump the queue until the process ends (False on timeout)."""
        t0 = time.monotonic()
        while self.active and time.monotonic() - t0 < timeout:
            self._poll()
            time.sleep(0.05)
        return not self.active

    def kill(self):
        """Stop the process now (application exit; a result being stored may be lost, never half
        written: the store writes atomically)."""
        self._cancel.set()
        if self._proc.is_alive():
            self._proc.join(1.0)
            if self._proc.is_alive():
                self._proc.terminate()
        self._end("cancelled")


class JobManager(QtCore.QObject):
    """Holds the jobs of a window; the jobs panel listens to ``job_added``."""

    job_added = QtCore.Signal(object)
    job_ended = QtCore.Signal(object)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.jobs: list[Job] = []

    def submit(self, job: Job) -> Job:
        self.jobs.append(job)
        job.state_changed.connect(lambda s, j=job: self.job_ended.emit(j)
                                  if s in ("done", "failed", "cancelled") else None)
        self.job_added.emit(job)
        job.start()
        return job

    def active(self, kind: str | None = None) -> list[Job]:
        return [j for j in self.jobs if j.active and (kind is None or j.kind == kind)]

    def cancel_all(self, wait_s: float = 5.0):
        """Cancel every running job and wait a little for them (application exit)."""
        for j in self.active():
            j.cancel()
        t0 = time.monotonic()
        for j in list(self.jobs):
            if isinstance(j, ProcessJob) and j.active:
                j.kill()
            elif isinstance(j, ThreadJob):
                j.wait(max(0.1, wait_s - (time.monotonic() - t0)))

