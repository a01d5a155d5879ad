"""The source end of the path free too (``Preset.source_free``, session 7's ``laa_sym``), and a stage that keeps
the start where the previous one left it (``Stage.fixed_start``, session 8's ``laa_sym2``)."""
import numpy as np

from laa_core.elastic import matching
from laa_core.elastic.presets import get_preset, preset_key
from laa_core.elastic.shapes import tube


def test_a_free_start_slides_over_the_source_and_costs_no_more():
    """A tube onto a 60°-bent tube, the ``test`` schedule with one alignment start. With the start
    free the path's first mesh moves (its vertices slide) but stays on the source's surface (mean
    distance under 0.1 mm, 2 % of the 5 mm radius: it is the source re-parametrised, not another
    shape), the endpoint still fits the target within issue 13's 0.5 mm, and the energy is not
    above the fixed start's (more freedom, the same schedule; 2 % for the stops' tolerance)."""
    v, f = tube(12, 8)
    w, g = tube(12, 8, bend=np.pi / 3)
    fixed = matching.match((v, f), (w, g), preset={"base": "test", "align_starts": 1}, align=False)
    free = matching.match((v, f), (w, g), preset={"base": "test", "align_starts": 1, "source_free": True},
                          align=False)
    assert np.array_equal(fixed.path[0], v) and "source_mean_mm" not in fixed.params["fit"]
    assert np.abs(free.path[0] - v).max() > 0.05  # the start did move
    assert free.params["fit"]["source_mean_mm"] < 0.1
    assert free.fit_mean_mm < 0.5
    assert free.energy <= 1.02 * fixed.energy, (free.energy, fixed.energy)


def test_keys():
    """The new field at its default leaves every older key alone; ``laa_sym`` has its own."""
    assert preset_key("laa") == "aec9a1b2576e"
    assert preset_key("laa_s7") == "b6ec5549e67a"
    assert preset_key("laa_sym") == "cf7acb7340d1"
    assert preset_key("laa_sym2") == "2bd44aef4459"  # session 8: Stage.fixed_start, pinned
    assert get_preset("laa_sym").source_free and not get_preset("laa").source_free


def test_a_fixed_start_stays_where_the_previous_stage_left_it():
    """``Stage.fixed_start`` (session 8's ``laa_sym2``): with ``source_free`` a stage marked fixed keeps the
    path's start instead of optimising it. Every stage fixed gives exactly the fixed-start match (the start
    is the source itself); the first stage free and the last fixed moves the start (it was freed once), it
    stays near the source's surface, and the endpoint still fits the target."""
    v, f = tube(12, 8)
    w, g = tube(12, 8, bend=np.pi / 3)
    base = get_preset("test")
    s1, s2 = base.stages
    fixed = matching.match((v, f), (w, g), preset={"base": "test", "align_starts": 1}, align=False)
    all_fixed = matching.match((v, f), (w, g), align=False, preset={
        "base": "test", "align_starts": 1, "source_free": True,
        "stages": [dict(s1.__dict__, fixed_start=True), dict(s2.__dict__, fixed_start=True)]})
    assert np.array_equal(all_fixed.path, fixed.path) and all_fixed.energy == fixed.energy
    assert all_fixed.params["fit"]["source_mean_mm"] == 0.0
    last_fixed = matching.match((v, f), (w, g), align=False, preset={
        "base": "test", "align_starts": 1, "source_free": True, "stages": [dict(s1.__dict__),
                                                                         dict(s2.__dict__, fixed_start=True)]})
    assert np.abs(last_fixed.path[0] - v).max() > 0.05  # freed in the first stage
    # 0.20 mm measured (6 % of the 5 mm radius bound): the start keeps the coarse stage's error, where a
    # start free to the end stays within 0.1 mm (test above)
    assert last_fixed.params["fit"]["source_mean_mm"] < 0.3
    assert last_fixed.fit_mean_mm < 0.5


def test_a_start_free_on_the_coarse_stages_brings_the_directions_closer():
    """``laa_sym2``'s scheme on a 4-shape synthetic cohort (300 vertices, both directions): the start free on
    two 300-face stages (σ 0.25, then 0.10) and fixed on the full mesh. Measured: mean directed asymmetry
    0.059, worst pair 0.11; the same schedule with the start fixed 0.069 and 0.17 (the benchmark at 1k:
    0.044-0.048 on three cohorts, ``laa`` 0.053-0.069)."""
    import itertools

    from laa_core.synthetic import FAMILIES, make_laa

    stages = [dict(max_faces=300, sigma=0.25, lam=1e4, time_steps=2, max_iter=200, rtol=1e-3),
              dict(max_faces=300, sigma=0.10, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3),
              dict(max_faces=None, sigma=0.10, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3, fixed_start=True)]
    preset = {"base": "test", "source_free": True, "stages": stages}
    shapes = [make_laa(f, seed=21, n_verts=300) for f in FAMILIES]
    D = np.zeros((4, 4))
    for i, j in itertools.permutations(range(4), 2):
        D[i, j] = matching.match(shapes[i], shapes[j], preset=preset).distance
    asym = [abs(D[i, j] - D[j, i]) / (0.5 * (D[i, j] + D[j, i])) for i, j in itertools.combinations(range(4), 2)]
    assert np.mean(asym) <= 0.065 and max(asym) <= 0.13, np.round(asym, 3)
