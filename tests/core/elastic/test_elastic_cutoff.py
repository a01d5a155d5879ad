"""The matching stages' kernel cutoff (``Preset.kernel_cutoff``, session 7's ``laa_s7``)."""
import numpy as np
import torch

from laa_core.elastic import matching
from laa_core.elastic.presets import get_preset, preset_key
from laa_core.elastic.shapes import tube
from laa_core.elastic.varifold import face_features, kernel_sum


def _features(v, f):
    return face_features(torch.as_tensor(v), torch.as_tensor(f))


def test_cutoff_three_widths_leaves_the_residual_unchanged():
    """Skipping kernel values below exp(-9) (cutoff 3 kernel widths instead of 4) must not move the
    relative residual that a stage minimises by more than 1e-3 (a twentieth of issue 13's 0.02
    target), at a kernel width where the blocked sum does skip columns (the cutoff then decides
    which). A cutoff that cuts into the kernel's body (1 width) moves it by more: the test can fail."""
    sv, sf = tube(24, 16, bend=0.0)  # 744 faces each: the blocked sum, not one dense block
    tv, tf = tube(24, 16, bend=np.pi / 4)
    cs, fs = _features(sv, sf)
    ct, ft = _features(tv, tf)
    sigma = 3.0  # mm, the tubes are ~30 mm long: many block pairs are farther apart than 3-4 sigma

    def residual(cut):
        ss = kernel_sum(cs, fs, cs, fs, sigma, cutoff=cut, symmetric=True)
        st = kernel_sum(cs, fs, ct, ft, sigma, cutoff=cut)
        tt = kernel_sum(ct, ft, ct, ft, sigma, cutoff=cut, symmetric=True)
        return float((ss - 2 * st + tt) / tt)

    r4, r3, r1 = residual(4.0), residual(3.0), residual(1.0)
    assert r4 > 0.05  # the pair is far from matched, so the residual is not trivially small
    assert abs(r3 - r4) < 1e-3, (r3, r4)
    assert abs(r1 - r4) > 1e-3, (r1, r4)


def test_the_preset_cutoff_reaches_every_stage_and_not_the_reported_residual(monkeypatch):
    """Every kernel sum of the optimisation runs at the preset's cutoff; the residual reported in
    the result is measured at the default (4), so results of presets with different cutoffs stay
    comparable."""
    seen = []
    real = matching.kernel_sum

    def recording(*args, cutoff=4.0, **kw):
        seen.append(cutoff)
        return real(*args, cutoff=cutoff, **kw)

    monkeypatch.setattr(matching, "kernel_sum", recording)
    v, f = tube(12, 8)
    stages = [dict(s.__dict__, max_iter=5) for s in get_preset("test").stages]
    preset = {"base": "test", "kernel_cutoff": 3.0, "align_starts": 1, "stages": stages}
    r = matching.match((v, f), (v * 1.05, f), preset=preset, align=False)
    assert np.isfinite(r.distance)
    # the last three calls are the reported residual (<T,T>, <S,S>, <S,T>) at the default cutoff
    assert seen[-3:] == [4.0, 4.0, 4.0]
    assert seen[:-3] and set(seen[:-3]) == {3.0}


def test_keys():
    """``laa`` keeps its key (the new field at its default is left out of the hash); ``laa_s7`` has its own."""
    assert preset_key("laa") == "aec9a1b2576e"
    assert preset_key("laa_s7") == "b6ec5549e67a"  # pinned: a result stored under it must stay reproducible
    p = get_preset("laa_s7")
    assert p.kernel_cutoff == 3.0 and p.align_iter == 15
    assert preset_key({"base": "laa", "kernel_cutoff": 3.0}) != preset_key("laa")
