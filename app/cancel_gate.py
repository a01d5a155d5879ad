"""The cancel callback of a background job, with a point of no return (Qt-free, picklable).

A job's work receives ``cancel`` and polls ``cancel() -> bool`` (the core's convention). Work
that stores a result calls ``cancel.commit()`` just before it writes: from then on a cancel
is refused and the job finishes, so that "cancelled" always means "nothing was stored" and a
result that was stored is never reported as cancelled. ``commit()`` returns False when the
cancel came first: the work must then stop without writing.

The two flags and the lock that orders them are threading objects for a job in a thread and
``multiprocessing`` objects (passed to the child at spawn) for a job in a process.
"""
from __future__ import annotations

import threading


class CancelGate:
    """``cancel() -> bool`` for the work, ``request()`` for the GUI, ``commit()`` before a write."""

    def __init__(self, lock=None, requested=None, committed=None):
        self._lock = lock if lock is not None else threading.Lock()
        self.requested = requested if requested is not None else threading.Event()
        self.committed = committed if committed is not None else threading.Event()

    @classmethod
    def for_processes(cls, ctx) -> "CancelGate":
        """A gate shared with a child process of multiprocessing context ``ctx``."""
        return cls(ctx.Lock(), ctx.Event(), ctx.Event())

    def __call__(self) -> bool:
        """True once a cancel was accepted: the work should stop (and store nothing)."""
        return self.requested.is_set()

    def stopped(self) -> bool:
        """True when a cancel was accepted before the work committed: it stored nothing."""
        return self.requested.is_set() and not self.committed.is_set()

    def request(self) -> bool:
        """Ask the work to stop. False (and nothing changes) once the work has committed."""
        with self._lock:
            if self.committed.is_set():
                return False
            self.requested.set()
            return True

    def commit(self) -> bool:
        """Pass the point of no return before storing. False: a cancel came first, store nothing."""
        with self._lock:
            if self.requested.is_set():
                return False
            self.committed.set()
            return True


def may_store(cancel) -> bool:
    """Whether work given the callback ``cancel`` (a :class:`CancelGate`, a plain callable or
    None) may store its result now; with a gate this passes its point of no return."""
    if cancel is None:
        return True
    if isinstance(cancel, CancelGate):
        return cancel.commit()
    return not cancel()
