"""Varifold fidelity between triangulated surfaces (docs/METHOD.md §5), computed in blocks.

A mesh is represented by its face centres c_i (mm), areas a_i (mm^2) and unit
normals n_i. With a Gaussian position kernel of width sigma (mm),

    <S, T> = sum_ij a_i b_j exp(-|c_i - d_j|^2 / sigma^2) k_n(n_i, u_j)
    Gamma(S, T) = <S,S> - 2 <S,T> + <T,T>                      (mm^4)

with k_n = (n.u)^2 ("unoriented", linear in the 6-component tensor a n n^T) or
exp(2 (n.u - 1) / sigma_n^2) ("oriented").

The double sum is computed by a custom autograd function that evaluates the value
*and* its gradient in the same blocked pass (one pass per objective evaluation).
The rows (faces of the first mesh) are cut into spatially compact blocks (a kd-tree:
median splits along the longest side); each block is computed against the columns
(faces of the second mesh) within ``cutoff * sigma`` of its bounding box only (the
others' kernel values are below exp(-cutoff^2)), so at small sigma the cost is close to
linear in the number of faces. No matrix larger than ``block x M`` (or
``MAX_BLOCK_ENTRIES``) is ever built.
"""
from __future__ import annotations

import math

import torch

#: Kernel values below exp(-CUTOFF^2) (~1e-7 for 4) are skipped (a block of rows against the columns farther away).
CUTOFF = 4.0
#: Consecutive row blocks that take all columns are merged up to this many kernel entries.
MAX_BLOCK_ENTRIES = 500_000


def _add_rows(acc, cols, val):
    """``acc += val``, or ``acc[cols] += val`` when ``cols`` (row indices of a block) is given."""
    if cols is None:
        acc += val
    else:
        acc.index_add_(0, cols, val)

def face_features(q: torch.Tensor, faces: torch.Tensor, kind: str = "unoriented"):
    """Centres (f, 3) and per-face features for the varifold kernel.

    q: (n, 3) mm; faces (f, 3). ``unoriented``: features (f, 6) = the area-weighted normal
    tensor a n n^T as [xx, yy, zz, √2 xy, √2 xz, √2 yz] so that <F_i, G_j> = a_i b_j (n_i.u_j)^2.
    ``oriented``: features (f, 4) = [a, n_x, n_y, n_z].
    """
    x0, x1, x2 = q[faces[:, 0]], q[faces[:, 1]], q[faces[:, 2]]
    centres = (x0 + x1 + x2) / 3
    nrm = 0.5 * torch.linalg.cross(x1 - x0, x2 - x0, dim=-1)  # area-weighted normal, mm^2
    a2 = (nrm * nrm).sum(-1)
    tiny = 1e-12 * a2.mean().detach() + torch.finfo(q.dtype).tiny
    area = torch.sqrt(a2 + tiny)
    if kind == "unoriented":
        s = math.sqrt(2.0)
        nx, ny, nz = nrm.unbind(-1)
        feat = torch.stack([nx * nx, ny * ny, nz * nz, s * nx * ny, s * nx * nz, s * ny * nz], -1) / area.unsqueeze(-1)
    elif kind == "oriented":
        feat = torch.cat([area.unsqueeze(-1), nrm / area.unsqueeze(-1)], -1)
    else:
        raise ValueError(f"unknown varifold kernel {kind!r} (use 'unoriented' or 'oriented')")
    return centres, feat


def _kd_order(c: torch.Tensor, size: int):
    """Spatially compact blocks of the points c (m, 3): (perm (m,), list of slices of perm).

    Recursive median split along the longest side of the bounding box until a part has at
    most ``size`` points; every part but the last of a split holds a multiple of ``size``
    points, so the blocks are full but for one. Compact blocks make the cutoff test skip
    most far pairs (a Z-order block of a surface spans much more space).
    """
    m = c.shape[0]
    leaves, stack = [], [torch.arange(m, device=c.device)]
    while stack:
        i = stack.pop()
        if i.numel() <= size:
            leaves.append(i)
            continue
        p = c[i]
        ax = int((p.max(0).values - p.min(0).values).argmax())
        o = torch.argsort(p[:, ax])
        h = ((i.numel() + size - 1) // size // 2) * size
        stack += [i[o[h:]], i[o[:h]]]
    perm = torch.cat(leaves)
    slices, s = [], 0
    for leaf in leaves:
        slices.append(slice(s, s + leaf.numel()))
        s += leaf.numel()
    return perm, slices


def _augment_cols(ys: torch.Tensor, y2: torch.Tensor | None = None):
    """The column side (M, 5) of :func:`_augment`: [y, 1, |y|^2] (``y2``: |y|^2 (M, 1) if known)."""
    if y2 is None:
        y2 = (ys * ys).sum(1, keepdim=True)
    return torch.cat([ys, torch.ones_like(y2), y2], 1)


def _augment(xs: torch.Tensor, ys: torch.Tensor | None = None, ya: torch.Tensor | None = None):
    """Rows (N, 5) and (M, 5) whose products are -|x_i - y_j|^2: [2x, -|x|^2, -1] . [y, 1, |y|^2].

    One matrix product then gives the kernel's exponent with no (N, M) temporaries (an
    ``addmm`` on a broadcast sum of the squared norms built and copied two more N x M matrices:
    ~40 % of the kernel's time). ``ya``: the column side already made (:func:`_augment_cols`);
    ``ys is xs`` (the same tensor): |x|^2 is computed once for both sides.
    """
    x2 = (xs * xs).sum(1, keepdim=True)
    xa = torch.cat([2 * xs, -x2, -torch.ones_like(x2)], 1)
    if ya is None:
        ya = _augment_cols(ys, x2 if ys is xs else None)
    return xa, ya


def _column_features(fys: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
    """[f | f (x) y] (M, 4 k) per column: the unoriented block's value and gradient are one product with it."""
    kf = fys.shape[1]
    return torch.cat([fys, (fys.unsqueeze(2) * ys.unsqueeze(1)).reshape(ys.shape[0], 3 * kf)], 1)


class Columns:
    """The column side of :func:`kernel_sum` for a fixed mesh (e.g. the target of a stage), made once.

    cy (M, 3), fy (M, k) from :func:`face_features`; sigma (mm); kind as in :func:`kernel_sum`. Holds the
    scaled centres, their augmented rows and (unoriented) the product features, computed by the same
    operations as :func:`kernel_sum` would on each call: passing ``columns=`` gives bitwise the same sums.
    """

    def __init__(self, cy: torch.Tensor, fy: torch.Tensor, sigma: float, kind: str = "unoriented"):
        with torch.no_grad():
            self.cy, self.fy, self.sigma, self.kind = cy, fy, float(sigma), kind
            self.ys = cy / self.sigma
            self.ya = _augment_cols(self.ys)
            self.yfeat = _column_features(fy, self.ys) if kind == "unoriented" else None


def _position_kernel(xab, yac):
    """exp(-|x - y|^2) (B, M) from augmented rows (:func:`_augment`) of coordinates / sigma."""
    K = xab @ yac.T
    return K.clamp_(min=-60.0, max=0.0).exp_()  # no denormals (slow on CPUs)


def _block_kernel(kind, xab, fxb, yac, fyc, sigma_n):
    """One block: (W, K, KE) with K = exp(-|x - y|^2) for coordinates already divided by sigma.

    W (B, M) is the full summand; K the position kernel; KE = K * orientation kernel (oriented
    only, else None). xab (B, 5), yac (M, 5): augmented rows (:func:`_augment`).
    """
    K = _position_kernel(xab, yac)
    if kind == "unoriented":
        return (fxb @ fyc.T).mul_(K), K, None
    E = (fxb[:, 1:] @ fyc[:, 1:].T).sub_(1.0).mul_(2 / (sigma_n * sigma_n)).exp_()
    KE = E.mul_(K)
    return KE * fxb[:, :1] * fyc[:, 0], K, KE


#: Rows per block of the blocked kernel sum (128: a 2,000-face mesh at sigma = 5 % of its
#: diameter keeps 30-50 % of the entries; 64-row blocks keep fewer but cost more in Python).
BLOCK = 128
#: A row block that keeps more than this fraction of the columns takes them all (no gather).
DENSE_ABOVE = 0.8
#: Below this many kernel entries (N x M) the sum is one dense block.
SMALL = 250_000


def _near_blocks(xs: torch.Tensor, slices, ys: torch.Tensor, cutoff: float) -> torch.Tensor:
    """(b, M) bool: the columns ys (M, 3) within ``cutoff`` of the bounding box of each block of
    rows (``slices`` of xs (N, 3)); coordinates already divided by sigma."""
    nb, size = len(slices), slices[0].stop - slices[0].start
    pad = nb * size - xs.shape[0]
    xp = torch.cat([xs, xs[-1:].expand(pad, 3)]) if pad else xs
    blk = xp.reshape(nb, size, 3)
    lo, hi = blk.min(1).values, blk.max(1).values
    gap = torch.maximum(lo[:, None] - ys[None], ys[None] - hi[:, None]).clamp_min(0)  # (nb, M, 3)
    return (gap * gap).sum(-1) <= cutoff * cutoff


def _row_chunks(xs: torch.Tensor, slices, ys: torch.Tensor, cutoff: float, M: int):
    """The work list of a blocked kernel sum: [(row slice, column indices or None (all))].

    xs (N, 3): the rows, sorted into compact blocks (``slices``), ys (M, 3): the columns, both
    already divided by sigma. A block keeps the columns within ``cutoff`` of its bounding box
    (the others' kernel values are below exp(-cutoff^2)); a block that keeps more than
    ``DENSE_ABOVE`` of them takes all, and consecutive such blocks are merged up to
    ``MAX_BLOCK_ENTRIES`` entries. A block that keeps none is left out.
    """
    near = _near_blocks(xs, slices, ys, cutoff)
    counts = near.sum(1).tolist()
    chunks = []
    for b, (s, cnt) in enumerate(zip(slices, counts)):
        if cnt == 0:
            continue
        if cnt > DENSE_ABOVE * M:
            prev = chunks[-1] if chunks else None
            if prev is not None and prev[1] is None and prev[0].stop == s.start \
                    and (s.stop - prev[0].start) * M <= MAX_BLOCK_ENTRIES:
                chunks[-1] = (slice(prev[0].start, s.stop), None)
            else:
                chunks.append((s, None))
        else:
            chunks.append((s, torch.nonzero(near[b]).flatten()))
    return chunks


def kernel_sum(cx, fx, cy, fy, sigma: float, kind: str = "unoriented", sigma_n: float = 0.5,
               cutoff: float = CUTOFF, symmetric: bool = False, blocks=None, columns=None) -> torch.Tensor:
    """<X, Y> = sum_ij exp(-|cx_i - cy_j|^2/sigma^2) k(fx_i, fy_j), a scalar, computed in blocks.

    cx (N, 3), fx (N, k), cy (M, 3), fy (M, k) from :func:`face_features`; sigma in mm.
    ``symmetric=True`` declares X is Y (the same tensors) and halves the work of the gradient.
    ``blocks``: the rows' blocks from :func:`row_blocks`, reused (e.g. computed once for a
    mesh that moves little between calls; the sum is the same up to round-off, only its
    speed depends on how compact the blocks are). ``columns``: a :class:`Columns` of (cy, fy) at this
    sigma and kind, made once for a mesh that does not move (no gradient then flows to cy, fy).
    Differentiable (first order) in all four tensors.
    """
    if columns is not None:
        if columns.cy is not cy or columns.fy is not fy or columns.sigma != float(sigma) or columns.kind != kind:
            raise ValueError("kernel_sum: columns= was made for other column tensors, sigma or kind")
        if symmetric:
            raise ValueError("kernel_sum: columns= is for a fixed second mesh, not the symmetric self term")
    return _KernelSum.apply(cx, fx, cy, fy, float(sigma), kind, float(sigma_n), float(cutoff), bool(symmetric),
                            blocks, columns)


def row_blocks(cx: torch.Tensor, size: int | None = None):
    """Compact blocks of the points cx (N, 3) for :func:`kernel_sum` (``blocks=``): (perm, slices)."""
    return _kd_order(cx.detach(), size or BLOCK)


class _KernelSum(torch.autograd.Function):
    @staticmethod
    def forward(ctx, cx, fx, cy, fy, sigma, kind, sigma_n, cutoff, symmetric, blocks, columns=None):
        need_x = ctx.needs_input_grad[0] or ctx.needs_input_grad[1]
        need_y = (ctx.needs_input_grad[2] or ctx.needs_input_grad[3]) and not symmetric and columns is None
        N, M = cx.shape[0], cy.shape[0]
        with torch.no_grad():
            fys = fy
            ys = columns.ys if columns is not None else cy / sigma
            dense = N * M <= SMALL
            if dense:  # small problems: one dense block, no sorting (and no gathers: the rows in their order)
                px = None
                chunks = [(slice(0, N), None)]
                xs, fxs = (ys, fys) if symmetric else (cx / sigma, fx)
            else:
                px, sx = blocks if blocks is not None else _kd_order(cx, BLOCK)
                chunks = _row_chunks(cx[px] / sigma, sx, ys, cutoff, M)
                xs, fxs = cx[px] / sigma, fx[px]
            xa, ya = _augment(xs, ys, columns.ya if columns is not None else None)
            row_sums = []
            gcx = torch.zeros_like(xs) if need_x and not dense else None  # dense: the one block's gradient
            gfx = torch.zeros_like(fxs) if need_x and not dense else None
            gcy = torch.zeros_like(ys) if need_y else None
            gfy = torch.zeros_like(fys) if need_y else None
            if kind == "unoriented":  # [f | f (x) c] per point: the unoriented block is one product
                kf = fys.shape[1]
                yfeat = columns.yfeat if columns is not None else _column_features(fys, ys)
                xfeat = _column_features(fxs, xs) if need_y else None
            for s, cols in chunks:
                xb, xab, fxb = xs[s], xa[s], fxs[s]
                yac = ya if cols is None else ya[cols]
                if kind != "unoriented" or need_y:
                    yc, fyc = (ys, fys) if cols is None else (ys[cols], fys[cols])
                if kind == "unoriented":
                    # one matrix product gives value and gradient: the summand is
                    # K_ij <fx_i, fy_j>, so everything is a contraction of K @ [fy | fy (x) y]
                    K = _position_kernel(xab, yac)
                    k = kf
                    Z = K @ (yfeat if cols is None else yfeat[cols])
                    Kf, Kfy = Z[:, :k], Z[:, k:].reshape(-1, k, 3)
                    wr = (fxb * Kf).sum(1)
                    row_sums.append(wr.sum(dtype=torch.float64))
                    if need_x:
                        dx = -2.0 * (xb * wr.unsqueeze(1) - (fxb.unsqueeze(2) * Kfy).sum(1))
                        if dense:
                            gcx, gfx = dx, Kf
                        else:
                            gcx[s] += dx
                            gfx[s] += Kf
                    if need_y:
                        Zt = K.T @ xfeat[s]
                        Kt, Ktx = Zt[:, :k], Zt[:, k:].reshape(-1, k, 3)
                        wc = (fyc * Kt).sum(1)
                        dy = -2.0 * (yc * wc.unsqueeze(1) - (fyc.unsqueeze(2) * Ktx).sum(1))
                        _add_rows(gcy, cols, dy)
                        _add_rows(gfy, cols, Kt)
                    continue
                W, K, KE = _block_kernel(kind, xab, fxb, yac, fyc, sigma_n)
                wr = W.sum(1)
                row_sums.append(wr.sum(dtype=torch.float64))
                if need_x:
                    if dense:
                        gcx, gfx = torch.zeros_like(xs), torch.zeros_like(fxs)
                    gcx[s] += -2.0 * (xb * wr.unsqueeze(1) - W @ yc)
                    gfx[s, :1] += KE @ fyc[:, :1]
                    gfx[s, 1:] += (2 / sigma_n ** 2) * (W @ fyc[:, 1:])
                if need_y:
                    wc = W.sum(0).unsqueeze(1)
                    dy = -2.0 * (yc * wc - W.T @ xb)
                    dfy = torch.cat([KE.T @ fxb[:, :1], (2 / sigma_n ** 2) * (W.T @ fxb[:, 1:])], 1)
                    _add_rows(gcy, cols, dy)
                    _add_rows(gfy, cols, dfy)
            if len(row_sums) == 1:
                total = row_sums[0]
            else:
                total = torch.stack(row_sums).sum() if row_sums else torch.zeros((), dtype=torch.float64, device=cx.device)
            grads = [None, None, None, None]
            # coordinates were divided by sigma: d/dc = (1/sigma) d/d(c/sigma)
            if need_x:
                scale = 2.0 if symmetric else 1.0
                if px is not None:  # back to the rows' own order
                    ix = torch.empty_like(px)
                    ix[px] = torch.arange(N, device=cx.device)
                    gcx, gfx = gcx[ix], gfx[ix]
                grads[0], grads[1] = (scale / sigma) * gcx, scale * gfx
            if need_y:
                grads[2], grads[3] = gcy / sigma, gfy
        ctx.grads = grads
        return total.to(cx.dtype)

    @staticmethod
    def backward(ctx, go):
        out = [None if g is None else go * g for g in ctx.grads]
        return (*out, None, None, None, None, None, None, None)


def varifold_inner(qx, fx_faces, qy, fy_faces, sigma, kind="unoriented", sigma_n=0.5):
    """<S, T> for two meshes given by vertices (n, 3)/(m, 3) mm and faces; a scalar, mm^4."""
    cx, fx = face_features(qx, fx_faces, kind)
    cy, fy = face_features(qy, fy_faces, kind)
    return kernel_sum(cx, fx, cy, fy, sigma, kind, sigma_n)


def varifold_distance(qx, fx_faces, qy, fy_faces, sigma, kind="unoriented", sigma_n=0.5,
                      target_self: torch.Tensor | None = None) -> torch.Tensor:
    """Gamma(S, T) = <S,S> - 2<S,T> + <T,T> (docs/METHOD.md §5), a scalar in mm^4.

    qx (n, 3), fx_faces (f, 3): the source surface; qy, fy_faces: the target. sigma: kernel
    width, mm. ``target_self``: a precomputed <T,T> (constant during matching).
    """
    cx, fx = face_features(qx, fx_faces, kind)
    cy, fy = face_features(qy, fy_faces, kind)
    ss = kernel_sum(cx, fx, cx, fx, sigma, kind, sigma_n, symmetric=True)
    st = kernel_sum(cx, fx, cy, fy, sigma, kind, sigma_n)
    tt = target_self if target_self is not None else kernel_sum(cy, fy, cy, fy, sigma, kind, sigma_n, symmetric=True)
    return ss - 2 * st + tt
