"""Session 12 (issue 13): the metric preconditioner factored through a sparse LDLᵀ (``Preset.sparse_basis_above``).

``StepBasis(..., factor="sparse")`` uses Cᵀ = R P with K[order][:, order] = Rᵀ R (R = D^½ Lᵀ from SuperLU in
symmetric mode): C Cᵀ = K as for the dense Cholesky factor, so C differs from it by an orthogonal matrix and the
optimisation in its variables is the same problem up to round-off (and the 1-norm scaling of L-BFGS's first step).
A preset uses it only for stage meshes above a vertex count: smaller meshes match bitwise as before.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from laa_core.elastic import matching
from laa_core.elastic.precondition import StepBasis, _sparse_factor, metric_operator
from laa_core.elastic.presets import get_preset, preset_key
from laa_core.elastic.shapes import tube


@pytest.fixture(scope="module")
def mesh():
    v, f = tube(14, 12, bend=np.pi / 3)
    return v, f


def test_sparse_factor_reproduces_the_metric_operator(mesh):
    v, f = mesh
    K = metric_operator(v, f, get_preset("laa").coeffs)
    R, order = _sparse_factor(K)
    Kd = K.toarray()
    assert np.allclose(np.triu(R), R)  # upper triangular in the permuted order
    assert np.array_equal(np.sort(order), np.arange(K.shape[0]))
    assert np.abs(Kd[order][:, order] - R.T @ R).max() <= 1e-12 * np.abs(Kd).max()


def test_sparse_basis_is_the_same_change_of_variables(mesh):
    """u = C⁻ᵀ z gives uᵀ K u = |z|² with either factor; from_disp inverts to_disp; the two factors differ by
    an orthogonal matrix Q (C_sparse = C_dense Q), so their variables have the same norms and inner products."""
    v, f = mesh
    coeffs = get_preset("laa").coeffs
    Kd = torch.as_tensor(metric_operator(v, f, coeffs).toarray())
    dense = StepBasis(v, f, coeffs, dtype=torch.float64)
    sparse = StepBasis(v, f, coeffs, dtype=torch.float64, factor="sparse")
    assert sparse.order is not None and dense.order is None
    g = torch.Generator().manual_seed(0)
    Z = torch.randn(3, v.shape[0], 3, dtype=torch.float64, generator=g)
    for b in (dense, sparse):
        U = b.solve(Z)
        quad = sum(float(torch.trace(U[i].T @ Kd @ U[i])) for i in range(U.shape[0]))
        assert quad == pytest.approx(float((Z * Z).sum()), rel=1e-10)
        assert torch.allclose(b.from_disp(b.to_disp(Z)), Z, atol=1e-9)
    # the same displacements in both bases: variables related by an orthogonal map (same norms)
    D = dense.to_disp(Z)
    Zs = sparse.from_disp(D)
    assert torch.allclose(sparse.to_disp(Zs), D, atol=1e-9)
    assert float((Zs * Zs).sum()) == pytest.approx(float((Z * Z).sum()), rel=1e-10)


def test_sparse_basis_gradient_matches_autograd_of_the_dense_formula(mesh):
    """The permutation is a gather inside autograd: the gradient of a function of to_disp(Z) agrees with the
    one through an explicit dense inverse of Cᵀ (gradcheck on a small mesh)."""
    v, f = tube(6, 6)
    sparse = StepBasis(v, f, get_preset("laa").coeffs, dtype=torch.float64, factor="sparse")
    Z = torch.randn(2, v.shape[0], 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda z: (sparse.to_disp(z) ** 2).sum(), (Z,))


def test_an_indefinite_operator_falls_back_to_the_dense_factor():
    K = sp.csc_matrix(np.diag([1.0, -1.0, 2.0]))
    assert _sparse_factor(K) is None


def test_unknown_factor_is_refused(mesh):
    with pytest.raises(ValueError):
        StepBasis(*mesh, get_preset("laa").coeffs, factor="qr")


def test_keys():
    """The new field at its default leaves every key alone; laa_sym4 is laa_sym3 + the sparse factor above 2,000
    vertices, under its own key."""
    assert preset_key("laa") == "aec9a1b2576e"
    assert preset_key("laa_sym3") == "26772201984c"
    assert preset_key("laa_sym4") == "65dc843aec5d"
    p4, p3 = get_preset("laa_sym4"), get_preset("laa_sym3")
    assert p4.sparse_basis_above == 2000 and p3.sparse_basis_above is None
    assert p4.stages == p3.stages and p4.prune_keep == p3.prune_keep


def _pair():
    v, f = tube(10, 10)
    w, g = tube(10, 10, bend=np.pi / 3)
    return (v, f), (w, g)


def test_below_the_threshold_the_match_is_bitwise_the_dense_one():
    src, tgt = _pair()
    base = matching.match(src, tgt, preset="test")
    same = matching.match(src, tgt, preset={"base": "test", "sparse_basis_above": 10_000})
    assert same.distance == base.distance and np.array_equal(same.path, base.path)


def test_above_the_threshold_the_match_agrees_with_the_dense_one():
    """Every stage on the sparse factor: the same problem, so the same optimum within the optimiser's tolerance."""
    src, tgt = _pair()
    base = matching.match(src, tgt, preset="test")
    sp_ = matching.match(src, tgt, preset={"base": "test", "sparse_basis_above": 0})
    assert sp_.converged and sp_.params["preset_key"] != base.params["preset_key"]
    assert sp_.distance == pytest.approx(base.distance, rel=0.03)
    assert sp_.varifold < 0.02
