"""Bad inputs get a clear ValueError; numerical trouble is guarded."""
import numpy as np
import pytest
import torch

from laa_core.elastic import ElasticInputError, UnitsMismatchError, get_preset, match, preset_key
from laa_core.elastic.shapes import tube
from laa_core.io.mesh import TriMesh


@pytest.fixture(scope="module")
def tube_mesh():
    v, f = tube(12, 10)
    return TriMesh(v, f)


def test_nan_is_a_clear_error(tube_mesh):
    bad = tube_mesh.copy()
    bad.verts[3, 1] = np.nan
    with pytest.raises(ElasticInputError, match="NaN"):
        match(bad, tube_mesh, preset="test")


def test_one_triangle_is_a_clear_error(tube_mesh):
    tri = TriMesh(np.eye(3), [[0, 1, 2]])
    with pytest.raises(ElasticInputError, match="at least 4"):
        match(tri, tube_mesh, preset="test")
    assert issubclass(ElasticInputError, ValueError)


def test_units_mismatch_is_a_clear_error(tube_mesh):
    metres = TriMesh(tube_mesh.verts / 1000.0, tube_mesh.faces)
    with pytest.raises(UnitsMismatchError, match="different units"):
        match(tube_mesh, metres, preset="test")


def test_bad_indices_and_types(tube_mesh):
    with pytest.raises(ElasticInputError):
        match((tube_mesh.verts, tube_mesh.faces + 1000), tube_mesh, preset="test")
    with pytest.raises(ElasticInputError):
        match("not a mesh", tube_mesh, preset="test")


def test_degenerate_and_flipped_faces_are_guarded(tube_mesh):
    v, f = tube_mesh.verts.copy(), tube_mesh.faces.copy()
    v[20] = v[21]  # collapses an edge: two zero-area faces
    f[5] = f[5, ::-1]  # one flipped face
    r = match(TriMesh(v, f), tube_mesh, preset="test", align=False)
    assert np.isfinite(r.distance) and r.distance < 5.0
    assert any("degenerate" in w for w in r.params["warnings"])
    assert any("inconsistently oriented" in w for w in r.params["warnings"])


def test_nan_during_optimisation_is_guarded(tube_mesh, monkeypatch):
    """A NaN objective mid-run falls back to the last good point and reports not converged."""
    import laa_core.elastic.matching as M

    real = M._objective
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        loss, e, g = real(*a, **k)
        if calls["n"] > 3:
            return loss * torch.nan, e, g
        return loss, e, g

    monkeypatch.setattr(M, "_objective", flaky)
    vb, _ = tube(12, 10, bend=0.8)
    r = match(tube_mesh, TriMesh(vb, tube_mesh.faces), preset="test", align=False)
    assert r.converged is False
    assert np.isfinite(r.path).all()
    assert any("non-finite" in w for w in r.params["warnings"])


def test_presets_and_keys():
    assert set(get_preset("laa").to_dict()) >= {"coeffs", "stages"}
    assert preset_key("laa") == preset_key(get_preset("laa").to_dict())
    assert preset_key("laa") != preset_key("test")
    assert len(preset_key("laa")) == 12
    custom = get_preset({"base": "test", "kernel": "oriented"})
    assert preset_key(custom) != preset_key("test")
    with pytest.raises(ValueError, match="unknown elastic preset"):
        get_preset("nope")


def test_cuda_device_is_used_or_refused_clearly():
    """device='cuda': on a machine without a CUDA GPU, a clear error; with one, the match runs
    on the GPU and converges to the CPU's distance (float64 on both; 1e-4 relative allows for
    the GPU's summation order over the L-BFGS iterations, far below shape-to-shape differences)."""
    a, b = TriMesh(*tube(8, 6)), TriMesh(*tube(9, 6))
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA was asked for but no CUDA GPU"):
            match(a, b, preset="test", device="cuda")
        return
    preset = {"base": "test", "dtype": "float64"}
    gpu, cpu = match(a, b, preset=preset, device="cuda"), match(a, b, preset=preset, device="cpu")
    assert str(gpu.device).startswith("cuda") and gpu.distance == pytest.approx(cpu.distance, rel=1e-4)
