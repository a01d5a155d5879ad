"""Per-face and per-vertex geometry of triangle meshes, in torch, batched over leading dims.

The functions take per-face quantities gathered at a face index tensor ``faces`` of shape
``(f, 3)`` (int64), batched over leading dimensions, and are differentiable.

Degenerate faces are guarded *relatively*: the squared double area ``det g`` of a
face gets a floor proportional to the square of its own squared edge lengths
(``EPS_REL * tr(g)^2``) plus a tiny fraction of the mesh's mean, so the guard does
not depend on the unit of length and a collapsed face gives finite values.
"""
from __future__ import annotations

import torch

#: Relative floor on det(g) for degenerate faces (dimensionless).
EPS_REL = 1e-6


def safe_det(g11: torch.Tensor, g22: torch.Tensor, cross: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """det(g) = |e1 x e2|^2 with a relative floor (same shape as ``g11``), mm^4.

    ``cross``: e1 x e2 with its 3 components along ``dim``; faces along the last axis of ``g11``."""
    tr = g11 + g22
    det = (cross * cross).sum(dim)
    floor = EPS_REL * tr * tr + (EPS_REL * 1e-3) * (tr.mean(-1, keepdim=True) ** 2).detach()
    return det + floor


# On a (..., 3, f) corner axis, ``x.roll(-1, -2)`` holds corner k+1 at corner k and ``x.roll(1, -2)`` corner
# k+2 (= k-1): a copy, bitwise the same values as the index gathers ``x[..., [1, 2, 0], :]`` /
# ``x[..., [2, 0, 1], :]`` it replaces, and cheaper (advanced indexing is a gather; ~0.06 s per 1k pair)


def mixed_voronoi_areas_from(corners: torch.Tensor, sq_edges: torch.Tensor, cot: torch.Tensor, area: torch.Tensor,
                             n_verts: int) -> torch.Tensor:
    """Mixed Voronoi vertex areas (Meyer et al. 2003), (..., n), mm^2.

    corners (3 f,): the vertex of corner k of face j at k f + j (``faces.T.reshape(-1)``);
    sq_edges (..., 3, f): squared length of edge k -> k+1 of each face (mm^2); cot (..., 3, f)
    the cotangent at each corner; area (..., f) mm^2. Non-obtuse faces give each corner its
    Voronoi part; an obtuse face gives half its area to the obtuse corner and a quarter to the
    other two. Vertices in no face get a small relative floor so that divisions stay finite.
    """
    # corner k: |x_{k+1} - x_k|^2 cot_{k+2} + |x_{k+2} - x_k|^2 cot_{k+1}, over 8
    vor = (sq_edges * cot.roll(1, -2) + sq_edges.roll(1, -2) * cot.roll(-1, -2)) / 8.0
    obtuse = cot < 0
    any_obtuse = obtuse.any(-2, keepdim=True)
    a = area.unsqueeze(-2)
    mixed = torch.where(any_obtuse, torch.where(obtuse, a / 2, a / 4), vor)
    out = area.new_zeros(area.shape[:-1] + (n_verts,))
    out = out.index_add(-1, corners, mixed.flatten(-2))
    return out + 1e-9 * out.mean(-1, keepdim=True).detach()


def cotan_laplacian_from(corners: torch.Tensor, dh: torch.Tensor, cot: torch.Tensor, n_verts: int) -> torch.Tensor:
    """The symmetric cotangent Laplacian of a field h: (L h)_i = sum_j (cot a_ij + cot b_ij)/2 (h_j - h_i).

    corners (3 f,) as in :func:`mixed_voronoi_areas_from`; dh (3, ..., 3, f): the components
    of h_{k+1} - h_k along edge k -> k+1 of each face; cot (..., 3, f) the cotangent at each
    corner. Returns (3, ..., n) (components first) in units of h (the weights are
    dimensionless); divide by vertex areas for Δh. Both ends of every edge receive the weight
    (a symmetric operator): the edge opposite corner k, from x_{k+1} to x_{k+2}, adds
    cot_k / 2 (h_{k+2} - h_{k+1}) at x_{k+1} and its negative at x_{k+2}.
    """
    diff = 0.5 * cot * dh.roll(-1, -2)  # edge opposite corner k
    contrib = diff.roll(1, -2) - diff.roll(-1, -2)  # what each corner receives
    out = dh.new_zeros(dh.shape[:-2] + (n_verts,))
    return out.index_add(-1, corners, contrib.flatten(-2))


def interior_vertex_mask(faces: torch.Tensor, n_verts: int) -> torch.Tensor:
    """(n,) bool: True for vertices not on the boundary (no boundary edge) and used by a face.

    The cotangent Laplacian at a boundary vertex carries the boundary flux (it is not
    zero for a linear field on a flat open patch), so the second-order term integrates
    over interior vertices only; their share of the area tends to 1 under refinement.
    """
    e = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).sort(1).values
    code = e[:, 0] * n_verts + e[:, 1]  # one integer per undirected edge (1-D unique is ~50x faster)
    uniq, counts = torch.unique(code, return_counts=True)
    once = uniq[counts == 1]
    bnd = torch.cat([once // n_verts, once % n_verts])
    mask = torch.zeros(n_verts, dtype=torch.bool, device=faces.device)
    mask[faces.flatten()] = True
    mask[bnd] = False
    return mask
