"""Prolongation of path displacements from a coarse mesh to a fine one, with a metric low-pass filter.

Coarse-to-fine matching (matching.py) moves the path found on a decimated source onto the
next, finer mesh. Barycentric interpolation (:func:`~laa_core.elastic.multires.upsample_displacements`)
gives a field P u_c that is linear on each coarse triangle: on the fine mesh its gradient
jumps at every coarse edge, and the Laplacian term of the H2 metric (a2, the largest weight
of the ``laa`` coefficients) charges each jump at every fine vertex along it. On the timing
pair of benchmarks/bench_elastic_converge.py the last stage then needs ~80 evaluations at 1k
vertices and ~100 at 3k (issue 13).

:class:`MetricProlongation` filters the interpolant with the metric's own Laplacian term:

    (M + ε B) u = M P u_c,        B = Sᵀ P_int M⁻¹ P_int S    (precondition.bilaplacian)

M the lumped vertex areas (mm²) and S the cotangent stiffness matrix of the *fine* mesh,
P_int its interior vertices (the metric's boundary rule). This is one implicit step of the
bi-harmonic (H2) flow: a mode with Laplace-Beltrami eigenvalue μ (1/mm²) is multiplied by
1 / (1 + ε μ²). With ε = ``strength`` · ℓ⁴, ℓ the fine mesh's mean edge length (mm), the
response is 1 / (1 + strength (μ ℓ²)²): scale-free, flat for the smooth modes that the
coarse mesh resolves (a wave of 10 fine edges has μ ℓ² ≈ 0.4: damped by 2 % at strength
0.13, the ``laa`` value), strong for the kinks, which live on the fine mesh's shortest
waves (μ ℓ² ≈ 10–40: damped 14- to 200-fold). Only the second-order term is used: the a0
and first-order parts of the metric (precondition.metric_operator) would also shrink
translations and smooth bends, so the endpoint would move off the target (measured: with
the whole K the last stage needed as many evaluations as without a filter). Constants are
kept exactly (S·1 = 0).

The same operator is applied to every time point of the path (so to every step too).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .multires import mean_edge_length, transfer_matrix, upsample_displacements
from .precondition import bilaplacian, cotan_parts


class MetricProlongation:
    """The filtered prolongation from a coarse mesh's vertices to a fine mesh's (numpy / scipy).

    fine_verts (n, 3) mm, fine_faces (f, 3): the mesh the next stage optimises on;
    coarse_verts (m, 3) mm, coarse_faces (g, 3): the mesh the displacements are given on
    (close to the fine surface: a decimation of it, moved by the same rigid motion);
    strength > 0: the filter's dimensionless strength (module doc); 0 gives the plain
    barycentric interpolation. One sparse LU factorisation of M + εB (n x n) at construction;
    :meth:`__call__` then costs two triangular solves per column.
    """

    def __init__(self, fine_verts, fine_faces, coarse_verts, coarse_faces, strength: float):
        if not strength >= 0:
            raise ValueError(f"the prolongation filter's strength must be >= 0, got {strength!r}")
        fv, cv = np.asarray(fine_verts, float), np.asarray(coarse_verts, float)
        ff, cf = np.asarray(fine_faces, np.int64), np.asarray(coarse_faces, np.int64)
        self.index, self.weights = transfer_matrix(fv, cv, cf)  # P: (n, 3) coarse vertices and weights
        self.edge_mm = mean_edge_length(fv, ff)
        self.eps = float(strength) * self.edge_mm ** 4  # mm^4
        self._lu = None
        if strength > 0:
            mass, S, interior = cotan_parts(fv, ff)
            self.mass = mass
            self._lu = splu((sp.diags(mass) + self.eps * bilaplacian(mass, S, interior)).tocsc())

    def interpolate(self, disp: np.ndarray) -> np.ndarray:
        """P u_c: displacements (..., m, 3) barycentrically interpolated to (..., n, 3), mm."""
        return upsample_displacements(np.asarray(disp, float), self.index, self.weights)

    def smooth(self, u: np.ndarray) -> np.ndarray:
        """The filter (M + εB)⁻¹ M applied to a fine field u (..., n, 3), mm -> mm."""
        u = np.asarray(u, float)
        if self._lu is None:
            return u.copy()
        lead, n = u.shape[:-2], u.shape[-2]
        cols = np.moveaxis(u.reshape(-1, n, 3), 1, 0).reshape(n, -1)  # (n, k*3)
        out = self._lu.solve(self.mass[:, None] * cols)
        return np.moveaxis(out.reshape(n, -1, 3), 0, 1).reshape(*lead, n, 3)

    def __call__(self, disp: np.ndarray) -> np.ndarray:
        """Displacements (..., m, 3) on the coarse vertices -> filtered (..., n, 3) on the fine ones (mm)."""
        return self.smooth(self.interpolate(disp))


__all__ = ["MetricProlongation"]
