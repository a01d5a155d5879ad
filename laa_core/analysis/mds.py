"""Metric multidimensional scaling (MDS) of a distance matrix, and placing a new point.

Implemented here (NumPy only) so the result does not depend on scikit-learn's
changing MDS defaults:

1. classical MDS (Torgerson): double-centre -D²/2, keep the top-m eigenvectors;
2. metric SMACOF (Guttman transform, unit weights) started from the classical
   solution, so no random start is involved and the result is deterministic.

The stress reported is **Kruskal's stress-1**,
``sqrt(sum_{i<j} (d_ij - D_ij)^2 / sum_{i<j} D_ij^2)`` where d are the
Euclidean distances of the embedding and D the input distances (0 = perfect).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from .errors import AnalysisError


def classical_mds(D: np.ndarray, m: int = 2) -> np.ndarray:
    """Torgerson MDS. ``D``: (n, n) symmetric distances -> (n, m) coordinates (same unit as D).

    Axes are ordered by decreasing eigenvalue and their sign is fixed (largest
    absolute coordinate positive) so the output is deterministic. Dimensions
    with non-positive eigenvalues are returned as zeros.
    """
    D = np.asarray(D, dtype=np.float64)
    n = D.shape[0]
    from scipy.linalg import eigh

    S = D ** 2
    B = -0.5 * (S - S.mean(axis=0)[None, :] - S.mean(axis=1)[:, None] + S.mean())
    w, V = eigh((B + B.T) / 2, subset_by_index=[n - m, n - 1])
    order = np.argsort(w)[::-1]
    w, V = w[order], V[:, order]
    X = V * np.sqrt(np.clip(w, 0.0, None))
    return _fix_signs(X)


def _fix_signs(X: np.ndarray) -> np.ndarray:
    X = X.copy()
    for j in range(X.shape[1]):
        i = int(np.argmax(np.abs(X[:, j])))
        if X[i, j] < 0:
            X[:, j] = -X[:, j]
    return X


def kruskal_stress(X: np.ndarray, D: np.ndarray) -> float:
    """Kruskal stress-1 of coordinates ``X`` (n, m) against distances ``D`` (n, n)."""
    d = _pdist_full(X)
    iu = np.triu_indices(D.shape[0], 1)
    den = float(np.sum(D[iu] ** 2))
    if den == 0.0:
        return 0.0
    return float(np.sqrt(np.sum((d[iu] - D[iu]) ** 2) / den))


def _pdist_full(X: np.ndarray) -> np.ndarray:
    """(n, n) Euclidean distances of the rows of X via the Gram matrix (fast for small m)."""
    sq = np.sum(X * X, axis=1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (X @ X.T)
    np.maximum(d2, 0.0, out=d2)
    np.fill_diagonal(d2, 0.0)
    return np.sqrt(d2, out=d2)


def smacof(D: np.ndarray, X0: np.ndarray, max_iter: int = 300, eps: float = 1e-5):
    """Metric SMACOF with unit weights from the start ``X0`` (n, m).

    Each step is the Guttman transform X <- B(X) X / n. Stops when the relative
    decrease of raw stress (sum over i<j of (d_ij - D_ij)^2) falls below ``eps``
    or after ``max_iter`` transforms. Returns ``(X, n_iter)``. In-place
    NumPy: ~3 passes over an (n, n) array per step (n = 1,000: ~20-30 ms).
    """
    D = np.asarray(D, dtype=np.float64)
    n = D.shape[0]
    X = np.array(X0, dtype=np.float64)
    work = np.empty_like(D)
    tiny = 1e-12 * max(float(D.max()), 1e-300)
    prev = None
    it = 0
    for it in range(1, max_iter + 1):
        sq = np.sum(X * X, axis=1)
        np.matmul(X, X.T, out=work)
        work *= -2.0
        work += sq[:, None]
        work += sq[None, :]
        np.maximum(work, 0.0, out=work)
        np.sqrt(work, out=work)                  # work = d (embedding distances)
        diff = (work - D).ravel()
        raw = 0.5 * float(diff @ diff)
        if prev is not None and prev - raw <= eps * max(prev, 1e-300):
            break
        prev = raw
        # ratio D/d, 0 where two points coincide (and on the diagonal)
        work[work <= tiny] = np.inf
        np.divide(D, work, out=work)
        X = (work.sum(axis=1)[:, None] * X - work @ X) / n
    return _fix_signs(X - X.mean(axis=0)), it


def mds(D: np.ndarray, m: int = 2, max_iter: int = 300, eps: float = 1e-5) -> tuple[np.ndarray, float]:
    """Metric MDS: classical init + SMACOF. ``D`` (n, n) -> ``(X (n, m), kruskal_stress_1)``."""
    D = np.asarray(D, dtype=np.float64)
    if m < 1 or m >= D.shape[0]:
        raise AnalysisError(f"the MDS dimension m={m} must be between 1 and n-1={D.shape[0] - 1}")
    from .clustering import one_thread

    # memory-bound (n, n) passes and (n, 2) products: BLAS threads only add contention
    with one_thread():
        X0 = classical_mds(D, m)
        X, _ = smacof(D, X0, max_iter=max_iter, eps=eps)
    return X, kruskal_stress(X, D)


def place_point(X: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, float]:
    """Out-of-sample MDS: the position of a new point given its distances to fixed points.

    ``X``: (k, m) coordinates of the landmarks (cohort members) in the MDS space;
    ``d``: (k,) distances from the new point to each of them (same unit).
    Minimises the raw stress ``sum_i (||x - X_i|| - d_i)^2`` with the landmarks
    fixed (Trosset–Priebe style), started from Gower's add-a-point formula
    (least-squares form, valid for any landmark subset) and from the nearest
    landmark; keeps the best. Returns ``(x (m,), stress_1 of the new point)``
    with stress_1 = sqrt(sum residual² / sum d²).
    """
    X = np.asarray(X, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    if X.ndim != 2 or d.shape != (X.shape[0],):
        raise AnalysisError("place_point needs one distance per landmark")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise AnalysisError("the new patient's distances must be finite and non-negative")

    def f(x):
        diff = x[None, :] - X
        r = np.linalg.norm(diff, axis=1)
        res = r - d
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(r[:, None] > 0, diff / r[:, None], 0.0)
        return float(np.sum(res ** 2)), 2.0 * (res[:, None] * g).sum(axis=0)

    starts = [X[int(np.argmin(d))] + 1e-9]
    if X.shape[0] > X.shape[1]:
        # Gower: ||x||² - 2 x·X_i = d_i² - ||X_i||²  -> linear in (x, ||x||²) after differencing.
        c = X.mean(axis=0)
        Y = X - c
        rhs = np.sum(Y ** 2, axis=1) - d ** 2
        A = 2.0 * (Y[1:] - Y[0])
        b = rhs[1:] - rhs[0]
        sol, *_ = np.linalg.lstsq(A, b, rcond=None)
        starts.append(sol + c)
    best = None
    for x0 in starts:
        r = minimize(f, x0, jac=True, method="L-BFGS-B", options={"maxiter": 500, "gtol": 1e-10})
        if best is None or r.fun < best.fun:
            best = r
    den = float(np.sum(d ** 2))
    stress = float(np.sqrt(best.fun / den)) if den > 0 else 0.0
    return np.asarray(best.x, dtype=np.float64), stress
