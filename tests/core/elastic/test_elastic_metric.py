"""The H2 metric, the path energy and the varifold against closed-form values and autograd."""
import math

import numpy as np
import pytest
import torch

from laa_core.elastic.metric import H2Coefficients, h2_metric, h2_terms, path_energy
from laa_core.elastic.shapes import grid_plane, icosphere, tube
from laa_core.elastic.varifold import face_features, kernel_sum, varifold_distance

D = torch.float64


def _t(a):
    return torch.as_tensor(a, dtype=D)


def test_sphere_scaling_closed_form():
    """h = c x on a sphere of radius R: a0 = c²R²·4πR², stretch = 2c²·4πR², Laplacian = 16πc², rest 0."""
    R, c = 2.0, 0.3
    v, f = icosphere(4, R)
    q, F = _t(v), torch.as_tensor(f)
    t = h2_terms(q, c * q, F)
    assert float(t["a0"]) == pytest.approx(c * c * R**2 * 4 * math.pi * R**2, rel=3e-3)
    assert float(t["b1"]) == pytest.approx(2 * c * c * 4 * math.pi * R**2, rel=3e-3)
    assert float(t["a2"]) == pytest.approx(16 * math.pi * c * c, rel=3e-3)
    for k in ("a1", "c1", "d1"):
        assert abs(float(t[k])) < 1e-9
    # the metric is the weighted sum of the terms
    coeffs = H2Coefficients(0.5, 2.0, 3.0, 4.0, 5.0, 0.25)
    want = sum(getattr(coeffs, k) * float(v) for k, v in t.items())
    assert float(h2_metric(q, c * q, F, coeffs)) == pytest.approx(want, rel=1e-12)


def test_sphere_terms_do_not_depend_on_the_unit():
    """mm vs m (h scaled too): a0 scales as length^4, first-order terms as length^2, a2 as length^0."""
    v, f = icosphere(2, 10.0)
    F = torch.as_tensor(f)
    h = _t(np.random.default_rng(0).normal(size=v.shape))
    t_mm = h2_terms(_t(v), h, F)
    t_m = h2_terms(_t(v) / 1000, h / 1000, F)
    for k in ("a1", "b1", "c1", "d1"):
        assert float(t_m[k]) * 1e6 == pytest.approx(float(t_mm[k]), rel=1e-6)
    assert float(t_m["a0"]) * 1e12 == pytest.approx(float(t_mm["a0"]), rel=1e-6)
    assert float(t_m["a2"]) == pytest.approx(float(t_mm["a2"]), rel=1e-5)


def test_plane_translation_only_a0():
    v, f = grid_plane(9, 9, size=2.0, jitter=0.3)
    q, F = _t(v), torch.as_tensor(f)
    h = torch.zeros_like(q) + _t([0.1, -0.2, 0.3])
    t = h2_terms(q, h, F)
    assert float(t["a0"]) == pytest.approx(0.14 * 4.0, rel=1e-5)
    for k in ("a1", "b1", "c1", "d1", "a2"):
        assert abs(float(t[k])) < 1e-12


def test_plane_split_is_orthogonal_and_exact():
    """Pure in-plane rotation, pure shear, pure bending each land in their own term."""
    v, f = grid_plane(9, 9, size=1.0, jitter=0.3)
    q, F = _t(v), torch.as_tensor(f)
    x, y = q[:, 0], q[:, 1]
    zero = torch.zeros_like(x)
    rot = h2_terms(q, torch.stack([-y, x, zero], 1), F)
    assert float(rot["d1"]) == pytest.approx(2.0, rel=1e-4)  # |J|^2 = 2 per unit area
    assert max(abs(float(rot[k])) for k in ("a1", "b1", "c1")) < 1e-10
    shear = h2_terms(q, torch.stack([x, -y, zero], 1), F)  # traceless symmetric: diag(1, -1)
    assert float(shear["a1"]) == pytest.approx(2.0, rel=1e-4)
    assert max(abs(float(shear[k])) for k in ("b1", "c1", "d1")) < 1e-10
    bend = h2_terms(q, torch.stack([zero, zero, x], 1), F)  # normal part, |grad x|^2 = 1
    assert float(bend["c1"]) == pytest.approx(1.0, rel=1e-4)
    assert max(abs(float(bend[k])) for k in ("a1", "b1", "d1")) < 1e-10
    assert abs(float(bend["a2"])) < 1e-6  # linear fields have no Laplacian (interior vertices)


def test_degenerate_face_stays_finite():
    v, f = grid_plane(5, 5)
    v[6] = v[7]  # collapse an edge: two faces of zero area
    q, F = _t(v), torch.as_tensor(f)
    h = _t(np.random.default_rng(1).normal(size=v.shape))
    g = h2_metric(q, h, F, H2Coefficients())
    assert torch.isfinite(g)


def test_gradcheck_metric_energy_varifold():
    rng = np.random.default_rng(2)
    v, f = tube(6, 4)
    q = _t(v + 0.05 * rng.normal(size=v.shape))
    F = torch.as_tensor(f)
    coeffs = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    qq = q.clone().requires_grad_()
    hh = _t(0.2 * rng.normal(size=v.shape)).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: h2_metric(a, b, F, coeffs), (qq, hh))
    path = torch.stack([q, q + _t(0.3 * rng.normal(size=v.shape)), q + 0.5]).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: path_energy(p, F, coeffs), (path,))
    q2 = q + _t(0.4 * rng.normal(size=v.shape))
    for kind in ("unoriented", "oriented"):
        a, b = q.clone().requires_grad_(), q2.clone().requires_grad_()
        assert torch.autograd.gradcheck(lambda a, b: varifold_distance(a, F, b, F, 3.0, kind), (a, b))


def test_path_energy_of_a_linear_path():
    """A straight path at constant velocity h on a plane translated: E = a0 |h|^2 area."""
    v, f = grid_plane(6, 6)
    q, F = _t(v), torch.as_tensor(f)
    h = _t([0.0, 0.0, 2.0])
    T = 4
    path = torch.stack([q + h * (i / T) for i in range(T + 1)])
    e = path_energy(path, F, H2Coefficients(1, 1, 1, 1, 1, 1))
    assert float(e) == pytest.approx(4.0, rel=1e-4)


@pytest.mark.parametrize("sigma", [1.0, 6.0, 60.0])
def test_blocked_truncated_varifold_equals_dense(sigma, monkeypatch):
    """The blocked sum drops only entries whose position kernel is below exp(-CUTOFF^2): its
    error is at most that times the sum of |<fx_i, fy_j>| over all pairs; its gradients (both
    meshes, and the symmetric self term) equal the dense sum's to the same order."""
    import laa_core.elastic.varifold as V

    monkeypatch.setattr(V, "MAX_BLOCK_ENTRIES", 20000)  # many small blocks
    monkeypatch.setattr(V, "BLOCK", 64)
    monkeypatch.setattr(V, "SMALL", 0)
    monkeypatch.setattr(V, "DENSE_ABOVE", 1.0)  # always gather the near columns
    v, f = tube(20, 30)
    v2, _ = tube(20, 30, bend=1.0)
    F = torch.as_tensor(f)
    x, y = _t(v).requires_grad_(), _t(v2).requires_grad_()
    cx, fx = face_features(x, F)
    cy, fy = face_features(y, F)
    dense = (torch.exp(-torch.cdist(cx, cy) ** 2 / sigma**2) * (fx @ fy.T)).sum()
    bound = math.exp(-V.CUTOFF ** 2) * float((fx @ fy.T).detach().abs().sum())
    blocked = kernel_sum(cx, fx, cy, fy, sigma)
    assert abs(float(blocked.detach()) - float(dense.detach())) <= bound
    gd = torch.autograd.grad(dense, (x, y), retain_graph=True)
    gb = torch.autograd.grad(blocked, (x, y), retain_graph=True)
    for a, b in zip(gb, gd):
        assert float((a - b).norm()) <= 1e-6 * float(b.norm())
    # the self term (symmetric=True computes one side and doubles it)
    self_dense = (torch.exp(-torch.cdist(cx, cx) ** 2 / sigma**2) * (fx @ fx.T)).sum()
    self_blocked = kernel_sum(cx, fx, cx, fx, sigma, symmetric=True)
    assert abs(float(self_blocked.detach()) - float(self_dense.detach())) <= math.exp(-V.CUTOFF ** 2) * float((fx @ fx.T).detach().abs().sum())
    g1, = torch.autograd.grad(self_dense, x, retain_graph=True)
    g2, = torch.autograd.grad(self_blocked, x)
    assert float((g1 - g2).norm()) <= 1e-6 * float(g1.norm())


def test_varifold_zero_on_itself_and_positive_otherwise():
    v, f = tube(12, 10)
    v2, _ = tube(12, 10, bend=0.8)
    F = torch.as_tensor(f)
    assert abs(float(varifold_distance(_t(v), F, _t(v), F, 5.0))) < 1e-8
    assert float(varifold_distance(_t(v), F, _t(v2), F, 5.0)) > 1.0
    # reparametrisation: the same surface meshed differently is close
    v3, f3 = tube(24, 20)
    rel = varifold_distance(_t(v), F, _t(v3), torch.as_tensor(f3), 8.0) / varifold_distance(_t(v), F, _t(v2), F, 8.0)
    assert float(rel) < 0.05


def test_self_term_is_rigid_invariant_and_blocks_can_be_reused(monkeypatch):
    """<S, S> is unchanged by a rigid motion (the alignment computes it once), and a kernel sum
    on row blocks computed for another pose of the mesh (``blocks=``, kept for a whole stage by
    the matcher) equals the sum with its own blocks to the truncation bound."""
    import laa_core.elastic.varifold as V

    monkeypatch.setattr(V, "SMALL", 0)
    monkeypatch.setattr(V, "BLOCK", 64)
    v, f = tube(20, 30)
    F = torch.as_tensor(f)
    c, s = math.cos(0.7), math.sin(0.7)
    R = _t([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    q = _t(v)
    moved = q @ R.T + _t([5.0, -3.0, 2.0])
    cx, fx = face_features(q, F)
    cm, fm = face_features(moved, F)
    sigma = 4.0
    bound = math.exp(-V.CUTOFF ** 2) * float((fx @ fx.T).detach().abs().sum())
    a = kernel_sum(cx, fx, cx, fx, sigma, symmetric=True)
    assert abs(float(kernel_sum(cm, fm, cm, fm, sigma, symmetric=True)) - float(a)) <= 2 * bound
    bent, _ = tube(20, 30, bend=0.5)
    cb, fb = face_features(_t(bent), F)
    own = kernel_sum(cb, fb, cx, fx, sigma)
    reused = kernel_sum(cb, fb, cx, fx, sigma, blocks=V.row_blocks(cx))  # blocks of the unbent pose
    assert abs(float(reused) - float(own)) <= math.exp(-V.CUTOFF ** 2) * float((fb @ fx.T).abs().sum())
    assert float(own) > 0.5 * float(a)  # the bend is a real change of pose, not a no-op
