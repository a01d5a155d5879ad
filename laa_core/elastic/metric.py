"""The second-order Sobolev (H2) metric on triangulated surfaces and the path energy.

Normalisation (see docs/ELASTIC.md): for a surface q and a velocity field h,

    G_q(h, h) = sum_faces area_f [ a1 |dh_m|_g^2 + b1 |dh_+|_g^2 + c1 |dh_perp|_g^2 + d1 |dh_0|_g^2 ]
              + a0 sum_faces area_f (|h_0|^2 + |h_1|^2 + |h_2|^2) / 3
              + a2 sum_vertices |(L h)_i|^2 / A_i

which is docs/METHOD.md §2 term by term, with |X|_g^2 = tr(X g^-1 X^T), the split of
dh (3x2 per face) into normal, stretch (trace), shear (g-symmetric traceless) and
rotation (g-antisymmetric) parts, and per face (P = dq^T dh, A = g^-1 (P + P^T),
s = P_12 - P_21, w = n^T dh with the *unit* normal n):

    |dh_+|^2 = (tr A)^2 / 8          |dh_m|^2 = tr(A^2)/4 - (tr A)^2/8
    |dh_0|^2 = s^2 / (2 det g)        |dh_perp|^2 = w g^-1 w^T

L is the symmetric cotangent Laplacian and A_i the mixed Voronoi areas, so
L h / A_i approximates the Laplace-Beltrami operator. With q in mm and h in mm
per unit time, the a0 integral is in mm^4, the four first-order ones in mm^2 and
the Laplacian one is dimensionless; the coefficients of each preset (presets.py)
weigh them.
"""
from __future__ import annotations

import torch

from .presets import H2Coefficients  # noqa: F401  (defined there: importable without torch)

from .geometry import cotan_laplacian_from, interior_vertex_mask, mixed_voronoi_areas_from, safe_det

TERMS = ("a0", "a1", "b1", "c1", "d1", "a2")




def h2_terms(q: torch.Tensor, h: torch.Tensor, faces: torch.Tensor, interior: torch.Tensor | None = None) -> dict:
    """The six unweighted integrals of the H2 metric G_q(h, h), each of shape (...,).

    q: (..., n, 3) vertex positions (mm); h: (..., n, 3) velocity field at each vertex
    (mm per unit time); faces: (f, 3) int64; interior: (n,) bool mask of the vertices over
    which the Laplacian term is summed (default: all non-boundary vertices, see
    :func:`~laa_core.elastic.geometry.interior_vertex_mask`). Returns a dict ``{a0, a1, b1, c1, d1, a2}``
    where e.g. ``terms['b1']`` is the stretch integral ∫ |dh_+|_g^2 vol. Differentiable
    in q and h.
    """
    # components first, corners second, faces last: every per-face quantity below is a
    # contiguous row of f values (the (..., f, 3) layout made most ops strided and ~2x slower)
    fl = faces.T.reshape(-1)  # corner-major: corner k of face j at k * f + j
    nf = faces.shape[0]
    X = torch.index_select(q.movedim(-1, 0).contiguous(), -1, fl).unflatten(-1, (3, nf))  # (3, ..., 3, f)
    H = torch.index_select(h.movedim(-1, 0).contiguous(), -1, fl).unflatten(-1, (3, nf))
    ed = X.roll(-1, -2) - X  # edge k -> k+1 of each face (roll: see geometry.py)
    e1, e2 = ed[..., 0, :], -ed[..., 2, :]  # x1 - x0, x2 - x0, (3, ..., f)
    g11 = (e1 * e1).sum(0)
    g12 = (e1 * e2).sum(0)
    g22 = (e2 * e2).sum(0)
    cross = torch.linalg.cross(e1, e2, dim=0)
    det = safe_det(g11, g22, cross, dim=0)
    sq = torch.sqrt(det)
    area, n = 0.5 * sq, cross / sq
    edh = H.roll(-1, -2) - H
    d1, d2 = edh[..., 0, :], -edh[..., 2, :]
    # inverse metric, closed form (2x2), guarded det
    i11, i12, i22 = g22 / det, -g12 / det, g11 / det
    # P = dq^T dh
    p11 = (e1 * d1).sum(0)
    p12 = (e1 * d2).sum(0)
    p21 = (e2 * d1).sum(0)
    p22 = (e2 * d2).sum(0)
    # S = P + P^T (= δg), A = g^-1 S
    s11, s12, s22 = 2 * p11, p12 + p21, 2 * p22
    a11 = i11 * s11 + i12 * s12
    a12 = i11 * s12 + i12 * s22
    a21 = i12 * s11 + i22 * s12
    a22 = i12 * s12 + i22 * s22
    tr_a = a11 + a22
    tr_a2 = a11 * a11 + 2 * a12 * a21 + a22 * a22
    stretch = tr_a * tr_a / 8
    shear = tr_a2 / 4 - stretch
    s = p12 - p21
    rotation = s * s / (2 * det)
    w1 = (n * d1).sum(0)
    w2 = (n * d2).sum(0)
    bending = i11 * w1 * w1 + 2 * i12 * w1 * w2 + i22 * w2 * w2
    mass = (H * H).sum((0, -2)) / 3
    # cotangent at corner k: (x_{k+1} - x_k) . (x_{k+2} - x_k) / |e1 x e2|, (..., 3, f)
    cot = -(ed * ed.roll(1, -2)).sum(0) / sq.unsqueeze(-2)
    vareas = mixed_voronoi_areas_from(fl, (ed * ed).sum(0), cot, area, q.shape[-2])
    lap = cotan_laplacian_from(fl, edh, cot, q.shape[-2])  # (3, ..., n)
    if interior is None:
        interior = interior_vertex_mask(faces, q.shape[-2])
    lap_sq = torch.where(interior, (lap * lap).sum(0) / vareas, torch.zeros_like(vareas))
    return {
        "a0": (area * mass).sum(-1),
        "a1": (area * shear).sum(-1),
        "b1": (area * stretch).sum(-1),
        "c1": (area * bending).sum(-1),
        "d1": (area * rotation).sum(-1),
        "a2": lap_sq.sum(-1),
    }


def h2_metric(q: torch.Tensor, h: torch.Tensor, faces: torch.Tensor, coeffs,
              interior: torch.Tensor | None = None) -> torch.Tensor:
    """G_q(h, h), the H2 metric of docs/METHOD.md §2, shape (...,).

    q: (..., n, 3) mm; h: (..., n, 3); faces (f, 3) int64; coeffs: :class:`H2Coefficients`
    (or a dict / 6-sequence a0, a1, b1, c1, d1, a2). Batched over leading dimensions.
    """
    c = H2Coefficients.from_any(coeffs)
    t = h2_terms(q, h, faces, interior)
    total = 0
    for k in TERMS:
        w = getattr(c, k)
        if w != 0:
            total = total + w * t[k]
    if isinstance(total, int):
        return torch.zeros(q.shape[:-2], dtype=q.dtype, device=q.device)
    return total


def path_velocities(path: torch.Tensor):
    """Midpoints m_i = (q_i + q_{i+1})/2 and velocities v_i = T (q_{i+1} - q_i), each (T, n, 3)."""
    T = path.shape[0] - 1
    return 0.5 * (path[1:] + path[:-1]), T * (path[1:] - path[:-1])


def path_energy(path: torch.Tensor, faces: torch.Tensor, coeffs, interior: torch.Tensor | None = None) -> torch.Tensor:
    """E = (1/T) sum_i G_{m_i}(v_i, v_i) for a discrete path (docs/METHOD.md §3), a scalar.

    path: (T+1, n, 3) mm, on the connectivity ``faces`` (f, 3). All T steps are
    evaluated in one batched computation.
    """
    if path.shape[0] < 2:
        raise ValueError("a path needs at least two time points")
    m, v = path_velocities(path)
    return h2_metric(m, v, faces, coeffs, interior).sum() / (path.shape[0] - 1)
