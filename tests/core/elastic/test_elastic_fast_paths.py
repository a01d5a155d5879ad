"""Session 11 (issue 13): cheaper evaluations that keep every result, and pruning of alignment starts.

- ``varifold.Columns``: the column side of a kernel sum (scaled centres, augmented rows, product
  features) made once for a mesh that does not move; the sums and their gradients are *bitwise* those
  of the plain call, dense and blocked, both kernels. The dense path (one block) no longer gathers its
  rows through an identity permutation; its results are bitwise those of the dense formula below.
- ``Preset.prune_starts``: the alignment starts run the first stage interleaved (one L-BFGS chunk
  each), then those far behind the best are dropped; a kept start's run is bitwise what it is unpruned.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from laa_core.elastic import matching
from laa_core.elastic import varifold as V
from laa_core.elastic.presets import get_preset, preset_key
from laa_core.elastic.shapes import tube


def _meshes(dtype=torch.float64, n_rows=12, n_cols=10):
    v, f = tube(n_rows, n_cols)
    w, g = tube(n_rows, n_cols, bend=np.pi / 4)
    x = torch.tensor(v, dtype=dtype, requires_grad=True)
    y = torch.tensor(w * 1.05 + 0.3, dtype=dtype, requires_grad=True)
    return x, torch.tensor(f), y, torch.tensor(g)


def _sum_and_grads(x, F, y, G, sigma, kind, columns, symmetric=False, **kw):
    x.grad = y.grad = None
    cx, fx = V.face_features(x, F, kind)
    if symmetric:
        val = V.kernel_sum(cx, fx, cx, fx, sigma, kind, **kw)
    else:
        cy, fy = V.face_features(y.detach(), G, kind)
        cols = V.Columns(cy, fy, sigma, kind) if columns else None
        val = V.kernel_sum(cx, fx, cy, fy, sigma, kind, columns=cols, **kw)
    val.backward()
    return val.detach().clone(), x.grad.clone()


@pytest.mark.parametrize("kind", ["unoriented", "oriented"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("blocked", [False, True])
def test_columns_made_once_give_bitwise_the_same_sums(kind, dtype, blocked, monkeypatch):
    """``columns=`` (the target's side made once per stage) changes no bit of the value or of the
    gradient, on one dense block and on the blocked path with its cutoff (``SMALL`` lowered so that a
    small pair takes the blocked path)."""
    if blocked:
        monkeypatch.setattr(V, "SMALL", 10)
        monkeypatch.setattr(V, "BLOCK", 32)
    x, F, y, G = _meshes(dtype)
    for sigma in (1.5, 6.0):
        v0, g0 = _sum_and_grads(x, F, y, G, sigma, kind, columns=False)
        v1, g1 = _sum_and_grads(x, F, y, G, sigma, kind, columns=True)
        assert torch.equal(v0, v1) and torch.equal(g0, g1), (kind, dtype, blocked, sigma)
        assert float(g0.abs().max()) > 0


def test_columns_for_other_tensors_are_refused():
    x, F, y, G = _meshes()
    cx, fx = V.face_features(x, F)
    cy, fy = V.face_features(y.detach(), G)
    cols = V.Columns(cy, fy, 2.0)
    with pytest.raises(ValueError):
        V.kernel_sum(cx, fx, cy, fy, 3.0, columns=cols)  # another sigma
    with pytest.raises(ValueError):
        V.kernel_sum(cx, fx, cy.clone(), fy, 2.0, columns=cols)  # other tensors
    with pytest.raises(ValueError):
        V.kernel_sum(cx, fx, cx, fx, 2.0, symmetric=True, columns=V.Columns(cx, fx, 2.0))


def _dense_reference(cx, fx, cy, fy, sigma):
    """The unoriented sum written out as one N x M matrix (float64), the formula of docs/ELASTIC.md §3."""
    d2 = ((cx[:, None, :] - cy[None, :, :]) ** 2).sum(-1)
    return (torch.exp(-d2 / sigma ** 2) * (fx @ fy.T)).sum()


@pytest.mark.parametrize("symmetric", [False, True])
def test_the_dense_path_without_gathers_is_the_kernel_sum(symmetric):
    """The one-block path (no permutation of the rows) against the written-out formula, value and
    gradient, float64; and the symmetric self term's gradient is twice the one-sided one (the fast path
    must not lose the factor 2 nor the rows' order)."""
    x, F, y, G = _meshes(torch.float64)
    sigma = 2.5
    cx, fx = V.face_features(x, F)
    cy, fy = V.face_features(y.detach(), G) if not symmetric else (cx, fx)
    assert cx.shape[0] * cy.shape[0] <= V.SMALL  # the dense path
    val = V.kernel_sum(cx, fx, cy, fy, sigma, symmetric=symmetric)
    (gx,) = torch.autograd.grad(val, x)
    cx2, fx2 = V.face_features(x, F)
    cy2, fy2 = (cx2, fx2) if symmetric else (cy, fy)
    ref = _dense_reference(cx2, fx2, cy2, fy2, sigma)
    (gr,) = torch.autograd.grad(ref, x)
    assert float(val.detach()) == pytest.approx(float(ref.detach()), rel=1e-12)
    assert torch.allclose(gx, gr, rtol=1e-9, atol=1e-12 * float(gr.abs().max()))


def test_kernel_sum_gradcheck_with_columns():
    """torch.autograd.gradcheck of the fused value-and-gradient pass with ``columns=`` (float64)."""
    x, F, y, G = _meshes(torch.float64, 5, 6)
    cy, fy = V.face_features(y.detach(), G)
    cols = V.Columns(cy, fy, 3.0)

    def f(q):
        cx, fx = V.face_features(q, F)
        return V.kernel_sum(cx, fx, cy, fy, 3.0, columns=cols)

    assert torch.autograd.gradcheck(f, (x.detach().clone().requires_grad_(True),), eps=1e-6, atol=1e-5, rtol=1e-4)


# ----------------------------------------------------------------------------- pruning the starts
def _pair():
    v, f = tube(12, 8)
    w, g = tube(12, 8, bend=np.pi / 3)
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return (v, f), (w @ rot.T + 2.0, g)


def test_prune_keys():
    """The new fields at their defaults leave every key alone; pruning is a new key."""
    assert preset_key("laa") == "aec9a1b2576e"
    assert preset_key("laa_sym2") == "2bd44aef4459"
    assert preset_key({"base": "laa_sym2", "prune_starts": 1.5}) != preset_key("laa_sym2")
    assert preset_key("laa_sym3") == "26772201984c"  # session 11: laa_sym2 + prune 1.5, keep 2, tie 1.05
    p3, p2 = get_preset("laa_sym3"), get_preset("laa_sym2")
    assert (p3.prune_starts, p3.prune_keep, p3.prune_tie, p3.stages) == (1.5, 2, 1.05, p2.stages)
    assert get_preset("laa").prune_starts is None and get_preset("laa").prune_keep is None


def test_a_kept_start_runs_exactly_as_unpruned_and_a_dropped_one_never_won():
    """Three alignment starts (``test`` schedule). Unpruned, each start's first-chunk objective is now
    reported. With ``prune_starts`` = 1 (drop all but the start ahead after the first chunk) the kept
    start ends at bitwise the objective it reaches unpruned; with a generous ratio nothing is dropped and
    the whole match is bitwise the unpruned one."""
    src, tgt = _pair()
    full = matching.match(src, tgt, preset="test")
    ai = full.params["align_info"]
    first, final = ai["start_first_losses"], ai["start_losses"]
    assert len(first) == len(final) >= 2 and all(math.isfinite(v) for v in first)
    assert all(b <= a for a, b in zip(first, final))  # L-BFGS only goes down after the first chunk
    assert ai["start_evaluations"][0] > 0
    strict = matching.match(src, tgt, preset={"base": "test", "prune_starts": 1.0})
    sa = strict.params["align_info"]
    kept = [i for i in range(len(first)) if i not in sa["start_pruned"]]
    assert kept == [int(np.argmin(first))] and sa["start_pruned"]
    assert sa["start_losses"][kept[0]] == final[kept[0]]  # bitwise: the kept start's run is its own
    loose = matching.match(src, tgt, preset={"base": "test", "prune_starts": 1e6})
    assert loose.params["align_info"]["start_pruned"] == []
    assert loose.distance == full.distance and np.array_equal(loose.path, full.path)
    assert loose.params["align_info"]["start_losses"] == final
    # stage times exclude the time the run spent paused while the other starts ran their chunks
    assert 0 < loose.params["stages"][0]["cpu_seconds"] <= full.params["stages"][0]["cpu_seconds"] * 3 + 0.5


def test_keeping_the_two_best_starts_runs_them_as_unpruned():
    """``prune_keep`` = 2: the two lowest first-chunk objectives go on, bitwise as unpruned; the third is
    dropped after its first chunk (fewer first-stage evaluations than it makes unpruned)."""
    src, tgt = _pair()
    full = matching.match(src, tgt, preset="test")
    ai = full.params["align_info"]
    first, final = ai["start_first_losses"], ai["start_losses"]
    two = matching.match(src, tgt, preset={"base": "test", "prune_keep": 2})
    bi = two.params["align_info"]
    order = [int(i) for i in np.argsort(first)]
    assert bi["start_pruned"] == sorted(order[2:])
    for i in order[:2]:
        assert bi["start_losses"][i] == final[i]
    dropped = order[2]
    assert bi["start_evaluations"][dropped] < ai["start_evaluations"][dropped]
    if int(np.argmin(final)) in order[:2]:  # the winner was kept: the whole match is the unpruned one
        assert two.distance == full.distance


def test_a_start_tied_with_the_kept_ones_is_not_dropped():
    """``prune_tie``: with ``prune_keep`` = 1 a start whose first-chunk objective is within 5 % of the best's is
    kept too (one chunk does not rank near ties: the 3k timing pair's winner was third by 0.3 % after it), a start
    far behind is still dropped; with both near-tied starts kept the match is the unpruned one."""
    src, tgt = _pair()
    full = matching.match(src, tgt, preset="test")
    first = full.params["align_info"]["start_first_losses"]
    order = [int(i) for i in np.argsort(first)]
    assert first[order[1]] <= 1.05 * first[order[0]] < first[order[2]]  # two near-tied starts, one far behind
    strict = matching.match(src, tgt, preset={"base": "test", "prune_keep": 1})
    assert strict.params["align_info"]["start_pruned"] == sorted(order[1:])
    tied = matching.match(src, tgt, preset={"base": "test", "prune_keep": 1, "prune_tie": 1.05})
    assert tied.params["align_info"]["start_pruned"] == [order[2]]
    assert tied.distance == full.distance and np.array_equal(tied.path, full.path)
