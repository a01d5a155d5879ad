"""The metric low-pass filter of the coarse-to-fine prolongation (laa_core/elastic/prolong.py)."""
import numpy as np
import pytest
import torch

from laa_core.elastic.metric import path_energy
from laa_core.elastic.multires import decimate
from laa_core.elastic.presets import PRESETS, get_preset, preset_key
from laa_core.elastic.prolong import MetricProlongation
from laa_core.elastic.shapes import bend_map
from laa_core.synthetic import make_laa


@pytest.fixture(scope="module")
def meshes():
    """An 800-vertex synthetic LAA (open at the ostium) and a decimation to a quarter of its faces."""
    m = make_laa("chicken_wing", 3, n_verts=800, rigid=False)
    cv, cf = decimate(m.verts, m.faces, m.faces.shape[0] // 4)
    return m.verts, m.faces, cv, cf


def _bend(x):
    """A smooth displacement field (mm): a 60° bend of the appendage's axis (z, ~25 mm long)."""
    return bend_map(x, np.pi / 3, 25.0) - x


def _energy(v, f, u):
    """H2 energy (``laa`` coefficients) of the one-step path v -> v + u."""
    return float(path_energy(torch.as_tensor(np.stack([v, v + u])), torch.as_tensor(f), get_preset("laa").coeffs))


def test_filter_removes_the_high_frequencies_and_keeps_a_smooth_field(meshes):
    v, f, cv, cf = meshes
    pl = MetricProlongation(v, f, cv, cf, 0.13)
    smooth = _bend(v)
    # a smooth field (|u| up to ~12 mm) comes back within the endpoint fit target of issue 13 (0.5 mm)
    assert np.abs(pl.smooth(smooth) - smooth).max() < 0.5
    # constants exactly (a translation is not filtered)
    assert np.abs(pl.smooth(np.ones_like(v)) - 1).max() < 1e-9
    # white noise: most of it is at the mesh's shortest waves, which the H2 energy charges most;
    # the filter must remove at least 90 % of that energy (a filter that does nothing keeps 100 %)
    noise = np.random.default_rng(0).normal(size=v.shape)
    assert _energy(v, f, pl.smooth(noise)) < 0.1 * _energy(v, f, noise)


def test_filtered_prolongation_starts_at_a_lower_energy(meshes):
    """A coarse field with the roughness of a coarse optimum (0.3 mm per coarse vertex on a smooth
    bend): the interpolant's kinks at the coarse edges cost energy on the fine mesh; the filtered
    prolongation costs at most 60 % of it and stays within 0.5 mm of it (it keeps the fit)."""
    v, f, cv, cf = meshes
    coarse = _bend(cv) + np.random.default_rng(1).normal(scale=0.3, size=cv.shape)
    plain = MetricProlongation(v, f, cv, cf, 0.0)(coarse)
    filt = MetricProlongation(v, f, cv, cf, 0.13)(coarse[None])[0]  # leading (time) axes are kept
    e_plain, e_filt = _energy(v, f, plain), _energy(v, f, filt)
    assert e_filt < 0.6 * e_plain, (e_filt, e_plain)
    assert np.abs(filt - plain).max() < 0.5
    # strength 0 is the plain barycentric interpolation (multires.upsample_displacements)
    from laa_core.elastic.multires import transfer_matrix, upsample_displacements
    idx, w = transfer_matrix(v, cv, cf)
    assert np.allclose(plain, upsample_displacements(coarse, idx, w))


def test_filter_strength_is_part_of_the_key():
    """The filter changes results: a preset with it has another key than the same one without, and
    each stored result keeps its key (the store never mixes keys): ``laa`` (with the filter, the
    default since session 6) is aec9a1b2576e, ``laa_v3`` (the default before, no filter) keeps
    efc2c5bcc1e3."""
    assert preset_key("laa") == "aec9a1b2576e"
    assert preset_key("laa_v3") == "efc2c5bcc1e3"
    assert any(s.prolong_strength for s in get_preset("laa").stages)
    assert not any(s.prolong_strength for s in get_preset("laa_v3").stages)
    stages = [dict(s.__dict__) for s in PRESETS["laa_v3"].stages]
    stages[-1]["prolong_strength"] = 0.13
    assert preset_key({"base": "laa_v3", "stages": stages}) != preset_key("laa_v3")
    with pytest.raises(ValueError):
        MetricProlongation(np.eye(3), np.array([[0, 1, 2]]), np.eye(3), np.array([[0, 1, 2]]), -1.0)
