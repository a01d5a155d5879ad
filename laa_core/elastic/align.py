"""Rigid pre-alignment of a source surface onto a target (centring + rotation; scale kept)."""
from __future__ import annotations

import itertools

import numpy as np
import torch

from .multires import decimate
from .varifold import Columns, face_features, kernel_sum


def area_moments(verts: np.ndarray, faces: np.ndarray):
    """Area-weighted centroid (3,) and covariance (3, 3) of the face centres, mm and mm^2."""
    tri = verts[faces]
    c = tri.mean(1)
    a = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    w = a / max(a.sum(), 1e-300)
    mu = (w[:, None] * c).sum(0)
    d = c - mu
    return mu, (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0)


def diameter(verts: np.ndarray) -> float:
    """Twice the largest distance of a vertex from the vertex centroid, mm (rotation invariant)."""
    return float(2 * np.linalg.norm(verts - verts.mean(0), axis=1).max())


def _rot(omega: torch.Tensor) -> torch.Tensor:
    """Rotation matrix exp([omega]_x) (3, 3) from an axis-angle vector (3,)."""
    z = omega.new_zeros(())
    k = torch.stack([torch.stack([z, -omega[2], omega[1]]), torch.stack([omega[2], z, -omega[0]]),
                     torch.stack([-omega[1], omega[0], z])])
    return torch.linalg.matrix_exp(k)


def rigid_align(src_v, src_f, tgt_v, tgt_f, sigma_rel=0.25, n_iter=30, dtype=torch.float64,
                device="cpu", max_faces=400, tol=1e-9, keep=1):
    """Rotation R (3, 3) and translation t (3,) (mm) with ``src_v @ R.T + t`` close to the target.

    PCA candidates (the principal axes of both surfaces matched with every sign pattern that
    keeps a proper rotation, plus the identity) are scored by the relative varifold residual at
    ``sigma_rel`` x target diameter on decimated copies; the best two are refined by L-BFGS over
    (rotation vector, translation) at that width and at half of it, and the better one is kept.
    ``tol``: L-BFGS's change and gradient tolerances (on the dimensionless residual).
    ``keep`` > 1: refine that many candidates (at least two) and return the runners-up too.
    Returns (R, t, info) with info = {"varifold": relative residual, "candidates": n} and, when
    ``keep`` > 1, info["others"] = [(R, t), ...] the next best refined motions, best first.
    """
    sv, sf = decimate(src_v, src_f, max_faces)
    tv, tf = decimate(tgt_v, tgt_f, max_faces)
    ms, cs = area_moments(sv, sf)
    mt, ct = area_moments(tv, tf)
    _, vs = np.linalg.eigh(cs)
    _, vt = np.linalg.eigh(ct)
    cands = [np.eye(3)]
    for signs in itertools.product((1, -1), repeat=3):
        r = vt @ np.diag(signs) @ vs.T
        if np.linalg.det(r) > 0:
            cands.append(r)
    diam = diameter(tgt_v)
    T = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)  # noqa: E731
    sF, tF = torch.as_tensor(sf, device=device), torch.as_tensor(tf, device=device)
    svt, tvt = T(sv - ms), T(tv)

    cy, fy = face_features(tvt, tF)
    cs, fs = face_features(svt, sF)
    tts, sss, cols = {}, {}, {}

    def residual(R, t, sigma):
        if sigma not in tts:
            with torch.no_grad():
                tts[sigma] = kernel_sum(cy, fy, cy, fy, sigma, symmetric=True)
                # <S, S> does not change under a rigid motion (distances and normal angles are kept)
                sss[sigma] = kernel_sum(cs, fs, cs, fs, sigma, symmetric=True)
                cols[sigma] = Columns(cy, fy, sigma)  # the target's column side, made once per width
        tt, ss = tts[sigma], sss[sigma]
        x = svt @ R.T + t
        cx, fx = face_features(x, sF)
        return (ss - 2 * kernel_sum(cx, fx, cy, fy, sigma, columns=cols[sigma]) + tt) / tt

    sig = sigma_rel * diam
    with torch.no_grad():
        scores = [float(residual(T(r), T(mt), sig)) for r in cands]
    order = np.argsort(scores)[:max(2, keep)]
    best, refined = None, []
    for i in order:
        R0 = T(cands[i])
        omega = torch.zeros(3, dtype=dtype, device=device, requires_grad=True)
        tr = T(mt).clone().requires_grad_(True)
        for s, it in ((sig, n_iter), (0.5 * sig, max(n_iter // 2, 1))):
            opt = torch.optim.LBFGS([omega, tr], lr=1, max_iter=it, line_search_fn="strong_wolfe",
                                    tolerance_change=tol, tolerance_grad=tol)

            def closure():
                opt.zero_grad()
                loss = residual(_rot(omega) @ R0, tr, s)
                loss.backward()
                return loss

            opt.step(closure)
        with torch.no_grad():
            R = _rot(omega) @ R0
            val = float(residual(R, tr, 0.5 * sig))
        if np.isfinite(val):
            refined.append((val, R.detach().cpu().numpy().astype(np.float64),
                            tr.detach().cpu().numpy().astype(np.float64)))
    refined.sort(key=lambda x: x[0])
    if refined:
        best = refined[0]
    if best is None:  # refinement failed numerically: keep the best unrefined candidate
        i = int(order[0])
        best = (scores[i], cands[i], mt)
    val, R, t = best
    # src_v @ R.T + t  must equal (src_v - ms) @ R.T + t_centred
    info = {"varifold": float(val), "candidates": len(cands)}
    if keep > 1:  # runners-up that differ from the best (two candidates can refine to the same motion)
        info["others"] = [(r_, t_ - ms @ r_.T) for _, r_, t_ in refined[1:keep]
                          if np.linalg.norm(r_ - R) > 1e-2]
    return R, t - ms @ R.T, info
