"""Appendage-like pouches from a generator of their own, for generalisation tests.

Not laa_core.synthetic (whose families the segmentation network and the method were tuned on) and
not the cohort tests' ``cup``: each shape is a tube swept along a centreline with parallel-transported
frames, a radius profile and an elliptic cross-section, closed by an apex vertex and open at the
ostium. Four kinds, written from the textbook descriptions rather than from our families:

- ``cone``: straight, tapering evenly (a windsock without a bend);
- ``hook``: the centreline turns back on itself by ~150 degrees in one plane;
- ``bulb``: a narrow neck that opens into a wide, short lobe;
- ``ribbon``: straight but flat (cross-section 3:1), widening towards the tip.

numpy only, millimetres, ~75 vertices a shape: small enough for the ``test`` preset in about a
second per pair.
"""
from __future__ import annotations

import numpy as np

from laa_core.io.mesh import TriMesh

KINDS = ("cone", "hook", "bulb", "ribbon")
N_AROUND, N_RINGS = 10, 7


def _centreline(kind: str, length: float, t: np.ndarray) -> np.ndarray:
    if kind == "hook":
        a = np.deg2rad(150.0) * t
        r = length / np.deg2rad(150.0)
        return np.column_stack([r * (1 - np.cos(a)), 0 * t, r * np.sin(a)])
    return np.column_stack([0 * t, 0 * t, length * t])


def _profile(kind: str, radius: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Half-widths (a, b) of the cross-section along t (0 = ostium, 1 = apex)."""
    if kind == "cone":
        a = radius * (1 - 0.75 * t)
        return a, a
    if kind == "hook":
        a = radius * (0.8 - 0.45 * t)
        return a, a
    if kind == "bulb":
        a = radius * (0.45 + 1.1 * np.sin(np.pi * np.clip((t - 0.2) / 0.8, 0, 1)) ** 1.5)
        return a, a
    # ribbon
    a = radius * (0.9 + 0.5 * t)
    return a, a / 3.0


def _frames(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal and binormal along the polyline P by parallel transport of a first normal."""
    T = np.gradient(P, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    n = np.cross(T[0], [0.0, 1.0, 0.0])
    if np.linalg.norm(n) < 1e-6:
        n = np.cross(T[0], [1.0, 0.0, 0.0])
    n /= np.linalg.norm(n)
    N = [n]
    for k in range(1, len(P)):
        n = N[-1] - np.dot(N[-1], T[k]) * T[k]
        N.append(n / np.linalg.norm(n))
    N = np.array(N)
    return N, np.cross(T, N)


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def pouch(kind: str, rng, length: float = 30.0, radius: float = 10.0, moved: bool = True) -> TriMesh:
    """One shape of ``kind``; size jittered by +-8 %, vertices by 0.2 mm, then a random rigid motion
    (``moved``), so that only the kind is shared between two shapes."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    length *= rng.uniform(0.92, 1.08)
    radius *= rng.uniform(0.92, 1.08)
    t = np.linspace(0.0, 1.0, N_RINGS + 1)
    P = _centreline(kind, length, t)
    N, B = _frames(P)
    a, b = _profile(kind, radius, t)
    phi = np.linspace(0, 2 * np.pi, N_AROUND, endpoint=False)
    rings = [P[k] + a[k] * np.cos(phi)[:, None] * N[k] + b[k] * np.sin(phi)[:, None] * B[k]
             for k in range(N_RINGS)]
    tip = P[-1]
    verts = np.vstack(rings + [tip[None]])
    verts = verts + rng.normal(0, 0.2, verts.shape)
    faces = []
    for k in range(N_RINGS - 1):
        for i in range(N_AROUND):
            p, q = k * N_AROUND + i, k * N_AROUND + (i + 1) % N_AROUND
            faces += [[p, q, q + N_AROUND], [p, q + N_AROUND, p + N_AROUND]]
    apex, base = len(verts) - 1, (N_RINGS - 1) * N_AROUND
    faces += [[base + i, base + (i + 1) % N_AROUND, apex] for i in range(N_AROUND)]
    if moved:
        verts = verts @ _rotation(rng).T + rng.uniform(-40, 40, 3)
    return TriMesh(verts, np.array(faces))


def cohort(per_kind: int = 3, seed: int = 2026) -> tuple[list[TriMesh], list[str]]:
    """``per_kind`` shapes of every kind (kinds in order), one seeded generator."""
    rng = np.random.default_rng(seed)
    shapes, kinds = [], []
    for kind in KINDS:
        for _ in range(per_kind):
            shapes.append(pouch(kind, rng))
            kinds.append(kind)
    return shapes, kinds
