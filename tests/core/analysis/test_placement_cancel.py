"""Cancelling a placement (the GUI's Cancel, Ctrl-C): it stops between matches and leaves the
project untouched."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from laa_core.analysis import analyse, place
from laa_core.errors import Cancelled


class _Project:
    """The two reads place() makes; any write would fail the test."""

    def __init__(self, result, meshes):
        self.result, self.meshes, self.reads = result, meshes, []

    def latest_clustering(self):
        return self.result

    def get_setting(self, key, default=None):
        return default

    def get_mesh(self, pid, kind="laa"):
        self.reads.append(pid)
        return self.meshes[pid]

    def __getattr__(self, name):
        raise AssertionError(f"place() must only read the project (it called {name})")


def test_cancel_stops_between_matches_and_changes_nothing(block_matrix):
    D, _, ids = block_matrix()
    result = analyse(D, ids, k=4, n_runs=3)
    meshes = {pid: SimpleNamespace(pid=pid, row=D[j]) for j, pid in enumerate(ids)}
    new = SimpleNamespace(pid="NEW", row=D[0])
    calls, progress = [], []

    def match(a, b, **kw):
        calls.append((a.pid, b.pid))
        other = b if a is new else a
        return SimpleNamespace(distance=float(new.row[ids.index(other.pid)]))

    project = _Project(result, meshes)
    stop_after = 3                                       # the user cancels during the 4th landmark
    with pytest.raises(Cancelled, match="cancelled"):
        place(project, new, match_fn=match, progress=lambda f, m: progress.append(f),
              cancel=lambda: len(calls) >= 2 * stop_after)
    assert len(calls) == 2 * stop_after                  # both directions of 3 landmarks, no more
    assert len(project.reads) == stop_after and progress == sorted(progress) and 1.0 not in progress
    before = dict(result)
    full = place(project, new, match_fn=match)           # not cancelled: the whole placement
    assert full["cluster"] == int(result["labels"][ids[0]]) and result == before
