"""Tiny open meshes built with numpy for the cohort tests (no VTK, milliseconds)."""
from __future__ import annotations

import numpy as np

from laa_core.io.mesh import TriMesh


def cup(radius=10.0, depth=15.0, n_around=12, n_rings=6, bend=0.0) -> TriMesh:
    """An open cup (an appendage-like pouch, open at z = 0, apex at z = depth), mm.

    (n_around * n_rings + 1) vertices; ``bend`` shifts the apex sideways (mm).
    """
    verts = []
    for k in range(n_rings):
        t = k / n_rings                      # 0 at the ostium, -> 1 at the apex
        r = radius * np.cos(0.5 * np.pi * t)
        z = depth * np.sin(0.5 * np.pi * t)
        a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
        verts += [[r * np.cos(x) + bend * t * t, r * np.sin(x), z] for x in a]
    verts.append([bend, 0.0, depth])
    faces = []
    for k in range(n_rings - 1):
        for i in range(n_around):
            a, b = k * n_around + i, k * n_around + (i + 1) % n_around
            c, d = a + n_around, b + n_around
            faces += [[a, b, d], [a, d, c]]
    apex = len(verts) - 1
    base = (n_rings - 1) * n_around
    faces += [[base + i, base + (i + 1) % n_around, apex] for i in range(n_around)]
    return TriMesh(np.array(verts), np.array(faces))


def cohort_meshes(n=4):
    """``n`` distinct cups (different sizes, resolutions and bends)."""
    return [cup(radius=8 + 1.5 * i, depth=12 + 2 * i, n_around=10 + i, n_rings=5 + (i % 2), bend=2.0 * i)
            for i in range(n)]


def stubborn_match(source, target, fast_target_n_verts=None, delay=1.5, **kw):
    """A matcher that ignores the cancel hook (an engine stuck in native code): ``delay`` s per pair,
    except pairs whose target has ``fast_target_n_verts`` vertices, which return at once."""
    import time

    from laa_core.cohort.standin import fake_match

    kw.pop("cancel", None)
    if target.n_verts != fast_target_n_verts:
        time.sleep(delay)
    return fake_match(source, target, delay=0.0, **kw)


def recording_match(source, target, folder=None, delay=0.3, **kw):
    """The stand-in matcher that records, per pair, when it ran and the worker's thread setting:
    a file ``<pid>-<t0>-<t1>`` in ``folder``, and ``params["omp"]`` (``$OMP_NUM_THREADS``)."""
    import os
    import time
    from pathlib import Path

    from laa_core.cohort.standin import fake_match

    t0 = time.monotonic()
    res = fake_match(source, target, delay=delay, **kw)
    (Path(folder) / f"{os.getpid()}-{t0:.4f}-{time.monotonic():.4f}").touch()
    res.params = {**(res.params or {}), "omp": os.environ.get("OMP_NUM_THREADS")}
    return res
