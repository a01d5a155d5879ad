"""Mesh resolutions for coarse-to-fine matching, and moving paths between them (numpy)."""
from __future__ import annotations

import numpy as np


def decimate(verts: np.ndarray, faces: np.ndarray, max_faces: int):
    """A coarse copy with about ``max_faces`` faces (:func:`laa_core.io.mesh_check.decimate`).

    verts (n, 3) mm, faces (f, 3). Returns (verts (m, 3) float64, faces (g, 3) int64), the
    input unchanged when it has at most ``max_faces`` faces.
    """
    if faces.shape[0] <= max_faces:
        return verts, faces
    from laa_core.io.mesh import TriMesh
    from laa_core.io.mesh_check import decimate as decimate_mesh

    out = decimate_mesh(TriMesh(np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64)),
                        max_faces)
    return out.verts, out.faces


def mean_edge_length(verts: np.ndarray, faces: np.ndarray) -> float:
    """Mean length (mm) of the edges of a mesh: verts (n, 3) mm, faces (f, 3); interior edges count twice."""
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    e = v[np.roll(f, -1, axis=1)] - v[f]
    return float(np.linalg.norm(e, axis=-1).mean())


def closest_barycentric(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, k: int = 8):
    """For each point (p, 3), a face of the mesh (verts, faces) near it and barycentric weights.

    Candidates are the ``k`` faces with the nearest centres; the point is projected on each
    candidate's plane, its barycentric coordinates clipped to the triangle, and the candidate
    with the nearest such point kept. Returns (face_index (p,), weights (p, 3), >= 0, sum 1).
    """
    from scipy.spatial import cKDTree

    tri = verts[faces]  # (f, 3, 3)
    centres = tri.mean(1)
    k = min(k, faces.shape[0])
    _, cand = cKDTree(centres).query(points, k=k)
    cand = cand.reshape(points.shape[0], k)
    a, b, c = tri[cand, 0], tri[cand, 1], tri[cand, 2]  # (p, k, 3)
    v0, v1, v2 = b - a, c - a, points[:, None] - a
    d00, d01, d11 = (v0 * v0).sum(-1), (v0 * v1).sum(-1), (v1 * v1).sum(-1)
    d20, d21 = (v2 * v0).sum(-1), (v2 * v1).sum(-1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-30, den, 1e-30)
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    w = np.stack([1 - wb - wc, wb, wc], -1).clip(0, None)
    w /= np.maximum(w.sum(-1, keepdims=True), 1e-30)
    proj = w[..., 0:1] * a + w[..., 1:2] * b + w[..., 2:3] * c
    best = ((proj - points[:, None]) ** 2).sum(-1).argmin(1)
    rows = np.arange(points.shape[0])
    return cand[rows, best], w[rows, best]


def transfer_matrix(fine_verts: np.ndarray, coarse_verts: np.ndarray, coarse_faces: np.ndarray):
    """Interpolation from coarse vertices to fine ones as (index (p, 3), weights (p, 3)).

    A field u on the coarse mesh becomes ``(u[index] * weights[..., None]).sum(-2)`` on the
    fine vertices (barycentric interpolation at each fine vertex's closest coarse point).
    """
    fidx, w = closest_barycentric(fine_verts, coarse_verts, coarse_faces)
    return coarse_faces[fidx], w


def upsample_displacements(disp: np.ndarray, index: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Displacements (..., n_coarse, 3) interpolated to the fine mesh: (..., n_fine, 3)."""
    return (disp[..., index, :] * weights[..., None]).sum(-2)


def resample_time(path: np.ndarray, time_steps: int) -> np.ndarray:
    """A path (T+1, n, 3) linearly re-sampled to ``time_steps`` + 1 equally spaced points."""
    T = path.shape[0] - 1
    if T == time_steps:
        return path.copy()
    t = np.linspace(0, T, time_steps + 1)
    i0 = np.minimum(np.floor(t).astype(int), T - 1)
    frac = (t - i0)[:, None, None]
    return (1 - frac) * path[i0] + frac * path[i0 + 1]
