"""Metric preconditioning of the path optimisation: a change of variables (numpy / torch).

The path energy is, to second order around the source q0, E ≈ T Σ_i u_iᵀ K u_i with u_i =
q_{i+1} − q_i the steps and K the H2 metric at q0. We approximate K per coordinate by

    K = a0 M + κ S + a2 Sᵀ P M⁻¹ P S

(M the lumped vertex areas, S the cotangent stiffness matrix, P the interior-vertex
selection of the Laplacian term, κ the mean of the four first-order coefficients), factor
K = C Cᵀ (dense Cholesky, float64) and optimise z_i with u_i = C⁻ᵀ z_i: the energy's
Hessian in z is then close to the identity for every frequency (the raw vertex coordinates
have a condition number of ~10⁶ from the Laplacian term alone), so L-BFGS takes few
iterations. The varifold gradient is smoothed by C⁻¹ in the same change of variables,
which is the Sobolev gradient of the fidelity term.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch

#: above this many vertices the dense factor is not built (memory n² · 8 bytes)
MAX_DENSE = 6000


def cotan_parts(verts: np.ndarray, faces: np.ndarray):
    """The scalar pieces of :func:`metric_operator`: (M, S, interior).

    verts (n, 3) mm, faces (f, 3). M (n,): lumped vertex areas (mm², a third of the adjacent
    faces' areas, floored at 1e-9 of the mean); S (n, n) sparse csr: the cotangent stiffness
    matrix (dimensionless, positive semi-definite, S·1 = 0); interior (n,) bool: the vertices
    not on a boundary edge (those over which the metric's Laplacian term is summed).
    """
    v = np.asarray(verts, float)
    f = np.asarray(faces, np.int64)
    n = v.shape[0]
    x = [v[f[:, k]] for k in range(3)]
    cr = np.cross(x[1] - x[0], x[2] - x[0])
    dbl = np.maximum(np.linalg.norm(cr, axis=1), 1e-12 * np.linalg.norm(cr, axis=1).mean())
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j = f[:, (k + 1) % 3], f[:, (k + 2) % 3]
        a, b = x[(k + 1) % 3] - x[k], x[(k + 2) % 3] - x[k]
        w = 0.5 * (a * b).sum(1) / dbl  # half the cotangent of the angle at corner k
        rows += [i, j, i, j]
        cols += [j, i, i, j]
        vals += [-w, -w, w, w]
    S = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    mass = np.bincount(f.ravel(), np.repeat(dbl / 6, 3), minlength=n)
    mass = np.maximum(mass, 1e-9 * mass.mean())
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(1)
    uniq, cnt = np.unique(e, axis=0, return_counts=True)
    interior = np.zeros(n, bool)
    interior[f.ravel()] = True
    interior[uniq[cnt == 1].ravel()] = False
    return mass, S, interior


def bilaplacian(mass: np.ndarray, S: sp.csr_matrix, interior: np.ndarray) -> sp.csr_matrix:
    """Sᵀ P M⁻¹ P S (n, n) sparse, 1/mm²: the scalar form of the metric's Laplacian term (a2 = 1),
    from :func:`cotan_parts`; P selects the interior vertices (the metric's boundary rule)."""
    return (S.T @ (sp.diags(interior / mass) @ S)).tocsr()


def metric_operator(verts: np.ndarray, faces: np.ndarray, coeffs) -> sp.csr_matrix:
    """The scalar approximation K (n, n) of the H2 metric at ``verts`` (see the module doc), sparse."""
    mass, S, interior = cotan_parts(verts, faces)
    kappa = (coeffs.a1 + coeffs.b1 + coeffs.c1 + coeffs.d1) / 4
    return (coeffs.a0 * sp.diags(mass) + kappa * S + coeffs.a2 * bilaplacian(mass, S, interior)).tocsr()


class StepBasis:
    """The change of variables between path displacements D (T, n, 3) and variables Z (T, n, 3).

    D_k = q_k − q_0 = Σ_{i<k} u_i, u_i = C⁻ᵀ z_i with K = C Cᵀ (:func:`metric_operator`).
    ``to_disp(Z)`` is differentiable (torch); ``from_disp(D)`` is its inverse (no gradient).
    """

    def __init__(self, verts, faces, coeffs, dtype=torch.float32, device="cpu", factor="dense"):
        self.order = self.inverse = None  # the rows' permutation of a sparse factor (None: the identity)
        if factor == "sparse":
            R = _sparse_factor(metric_operator(verts, faces, coeffs))
            if R is not None:
                R, order = R
                self.CT = torch.as_tensor(R).to(dtype=dtype, device=device)
                self.order = torch.as_tensor(order, device=device)
                self.inverse = torch.as_tensor(np.argsort(order), device=device)
                return
        elif factor != "dense":
            raise ValueError(f"unknown factor {factor!r} (use 'dense' or 'sparse')")
        K = torch.as_tensor(metric_operator(verts, faces, coeffs).toarray())
        scale = float(torch.diagonal(K).abs().mean())
        for jitter in (0.0, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2):  # degenerate faces can make K indefinite
            C, info = torch.linalg.cholesky_ex(K + jitter * scale * torch.eye(K.shape[0], dtype=K.dtype))
            if int(info) == 0:
                break
        else:
            C = torch.diag(torch.sqrt(torch.diagonal(K).abs() + scale))  # a diagonal scaling at worst
        self.CT = C.T.contiguous().to(dtype=dtype, device=device)  # upper

    def solve(self, Z: torch.Tensor) -> torch.Tensor:
        """C⁻ᵀ applied to each (n, 3) slice of Z (T, n, 3), as one 2-D triangular solve."""
        T, n, _ = Z.shape
        W = torch.linalg.solve_triangular(self.CT, Z.permute(1, 0, 2).reshape(n, 3 * T), upper=True)
        if self.inverse is not None:  # Cᵀ = R P: u = P⁻¹ R⁻¹ z
            W = W[self.inverse]
        return W.reshape(n, T, 3).permute(1, 0, 2)  # a batched solve is ~70x slower on the CPU

    def to_disp(self, Z: torch.Tensor) -> torch.Tensor:
        return torch.cumsum(self.solve(Z), 0)

    def from_disp(self, D: torch.Tensor) -> torch.Tensor:
        U = torch.diff(D, dim=0, prepend=torch.zeros_like(D[:1]))
        if self.order is not None:
            U = U[:, self.order]
        return self.CT @ U


def _sparse_factor(K: sp.spmatrix):
    """A factor of the sparse symmetric positive definite K (n, n): (R (n, n) dense upper triangular, order (n,))
    with K[order][:, order] = Rᵀ R, i.e. K = C Cᵀ for Cᵀ = R P (P x = x[order]), from a fill-reducing sparse LDLᵀ
    (SuperLU in symmetric mode, R = D^½ Lᵀ); None when K is not safely positive definite (then the dense
    Cholesky with its jitter is used). ~40x faster to build than the dense Cholesky at 3k vertices (0.02 vs
    0.7 s); C differs from the dense Cholesky factor by an orthogonal matrix, so the optimisation in its
    variables is the same problem (L-BFGS and its line search are invariant under orthogonal changes of
    variables but for the first step's 1-norm scaling) up to round-off: a preset that uses it has its own key
    (``Preset.sparse_basis_above``)."""
    import scipy.sparse.linalg as spl

    K = sp.csc_matrix(K)
    try:
        lu = spl.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    except RuntimeError:  # exactly singular
        return None
    if not np.array_equal(lu.perm_r, lu.perm_c):  # pivoting happened: not an LDLᵀ
        return None
    L, U = lu.L.tocsc(), lu.U.tocsc()
    d = U.diagonal()
    scale = float(np.abs(K.diagonal()).mean())
    if not np.all(np.isfinite(d)) or d.min() <= 1e-10 * scale:  # not safely positive definite
        return None
    order = np.empty_like(lu.perm_c)
    order[lu.perm_c] = np.arange(K.shape[0])  # K[order][:, order] = L U
    R = (sp.diags(np.sqrt(d)) @ L.T).toarray()
    return R, order
