"""A fast, deterministic stand-in for :func:`laa_core.elastic.match`, for tests and benchmarks only.

It has the engine's signature and returns an object with the ``MatchResult`` fields, so the
store and the job runner can be exercised in milliseconds. Select it for a ``laa-studio
distances`` run with ``LAA_STUDIO_MATCH_FN=laa_core.cohort.standin:fake_match``; the environment
variable ``LAA_STUDIO_STANDIN_DELAY`` (seconds) makes each pair that slow (it honours ``cancel``).
"""
from __future__ import annotations

import os
import time

import numpy as np

from laa_core import env
from laa_core.elastic.errors import MatchCancelled


def FakeResult(**fields):  # noqa: N802 - the engine's own result record, filled by the stand-in
    from laa_core.elastic.result import MatchResult

    return MatchResult(**fields)


def fake_distance(source, target) -> float:
    """A deterministic, slightly asymmetric 'distance' from simple shape descriptors (mm)."""
    def desc(m):
        c = m.verts.mean(axis=0)
        spread = np.sqrt(((m.verts - c) ** 2).sum(axis=1)).mean()
        return np.array([spread, np.sqrt(m.area), *np.ptp(m.verts, axis=0)])

    a, b = desc(source), desc(target)
    return float(np.linalg.norm(a - b) + 1e-3 * source.n_verts / max(target.n_verts, 1))


def fake_match(source, target, preset="test", device="cpu", cancel=None, delay=None, nan_for_n_verts=None,
               fail_for_n_verts=None, crash_for_n_verts=None, **_):
    """Stand-in matcher. ``delay`` (s, default ``$LAA_STUDIO_STANDIN_DELAY`` or 0) per pair;
    a source with ``nan_for_n_verts`` vertices gives a NaN distance, one with ``fail_for_n_verts``
    raises ``ValueError``, one with ``crash_for_n_verts`` kills its process (like an out-of-memory kill)."""
    t0 = time.perf_counter()
    if crash_for_n_verts is not None and source.n_verts == crash_for_n_verts:
        os._exit(137)
    delay = float(env.get(env.STANDIN_DELAY, "0") if delay is None else delay)
    end = time.monotonic() + delay
    while time.monotonic() < end:
        if cancel is not None and cancel():
            raise MatchCancelled("cancelled")
        time.sleep(min(0.05, max(0.0, end - time.monotonic())))
    if fail_for_n_verts is not None and source.n_verts == fail_for_n_verts:
        raise ValueError(f"source mesh with {source.n_verts} vertices is degenerate (stand-in failure)")
    d = fake_distance(source, target)
    if nan_for_n_verts is not None and source.n_verts == nan_for_n_verts:
        d = float("nan")
    path = np.stack([source.verts, source.verts + 0.5 * (target.verts.mean(0) - source.verts.mean(0)),
                     source.verts + (target.verts.mean(0) - source.verts.mean(0))])
    return FakeResult(distance=d, energy=d * d, varifold=0.01 * d, iterations=3,
                      seconds=time.perf_counter() - t0, device=device, converged=True, path=path,
                      faces=source.faces.copy(), params={"preset": preset if isinstance(preset, str) else "dict"})
