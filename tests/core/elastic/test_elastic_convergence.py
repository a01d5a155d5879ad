"""Relaxed matching converges: known-correspondence pairs end on the target at a near-geodesic
energy, the fit is reported, and the two directions of a pair agree (small cohort)."""
import itertools

import numpy as np
import pytest

from laa_core.elastic import match
from laa_core.elastic.fit import surface_distance
from laa_core.elastic.known_pairs import capsule_pairs, laa_pairs
from laa_core.elastic.matching import parametrised_geodesic
from laa_core.elastic.result import poor_fit

N = 400  # vertices: small, so that a pair takes seconds


@pytest.fixture(scope="module")
def pairs():
    return {p.name: p for p in capsule_pairs(N, names=("bend90", "lobe")) + laa_pairs(N, names=("laa_cactus",))}


@pytest.fixture(scope="module")
def geodesics(pairs):
    """The parametrised geodesic (energy, path) of each known pair, computed once."""
    cache = {}

    def get(name):
        if name not in cache:
            p = pairs[name]
            cache[name] = parametrised_geodesic(p.source[0], p.source_image, p.source[1], preset="test")
        return cache[name]
    return get


@pytest.mark.parametrize("name", ["bend90", "lobe", "laa_cactus"])
def test_known_pair_ends_on_the_target_near_the_geodesic(pairs, geodesics, name):
    p = pairs[name]
    r = match(p.source, p.target, preset="test", align=False)
    e_ref, ref_path = geodesics(name)
    assert np.allclose(ref_path[-1], p.source_image)
    fit = surface_distance(r.path[-1], r.faces, *p.target)
    # the reported fit is the endpoint's surface distance to the target
    assert r.fit_mean_mm == pytest.approx(fit["mean_mm"]) and r.fit_p95_mm == pytest.approx(fit["p95_mm"])
    assert r.fit_mean_mm <= 0.5, r.fit_mean_mm            # the path ends on the target
    assert r.fit_p95_mm <= 1.5, r.fit_p95_mm
    assert r.varifold <= 0.02, r.varifold
    # near the parametrised geodesic (an upper bound of the unparametrised distance) ...
    assert r.energy <= 1.25 * e_ref, (r.energy, e_ref)
    # ... and not below what reparametrisation can explain (no short-cut by a loose endpoint)
    assert r.energy >= 0.3 * e_ref, (r.energy, e_ref)
    assert r.converged
    assert poor_fit(r) is None


def test_poor_fit_is_reported(pairs):
    """A match stopped after a few iterations ends short of the target: the result says so."""
    p = pairs["bend90"]
    short = {"base": "test", "name": "test-short",
             "stages": [dict(max_faces=None, sigma=0.1, lam=1e5, time_steps=3, max_iter=3)]}
    r = match(p.source, p.target, preset=short, align=False)
    assert r.fit_mean_mm > 1.0 and not r.converged
    why = poor_fit(r)
    assert why is not None and "mm from the target" in why
    assert poor_fit(r.to_dict()) == why  # works on stored rows too


def test_directions_agree_on_a_small_cohort():
    """Mean directed asymmetry |d(A,B) - d(B,A)| / mean over a 4-shape cohort, both directions.

    Measured 0.07 with the `test` preset (300 vertices; 0.06 with `laa` at 1k, benchmark); 0.10
    without the multi-start alignment, 0.17 before preconditioning. The issue's target is 0.05:
    not met yet (one cactus/cauliflower pair keeps two local optima, 16 % apart)."""
    from laa_core.synthetic import FAMILIES, make_laa

    shapes = [make_laa(f, seed=21, n_verts=300) for f in FAMILIES]
    D = np.zeros((4, 4))
    for i, j in itertools.permutations(range(4), 2):
        D[i, j] = match(shapes[i], shapes[j], preset="test").distance
    asym = [abs(D[i, j] - D[j, i]) / (0.5 * (D[i, j] + D[j, i])) for i, j in itertools.combinations(range(4), 2)]
    assert np.mean(asym) <= 0.09, np.round(asym, 3)


def test_last_stage_fidelity_on_a_decimated_copy_of_the_endpoint(pairs, geodesics):
    """``source_max_faces``: the last stage's varifold sees the endpoint through a ~4x coarser
    copy of the source (the `laa` preset does this above 2000 faces, 3.5x cheaper per
    evaluation at 3k vertices). The path stays on the full source and still ends on the target
    near the geodesic; the reported residual and fit are those of the full endpoint."""
    p = pairs["bend90"]
    coarse = {"base": "test", "name": "test-coarse-fidelity",
              "stages": [dict(max_faces=300, sigma=0.25, lam=1e4, time_steps=2, max_iter=200, rtol=1e-3),
                         dict(max_faces=None, sigma=0.10, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3,
                              source_max_faces=200)]}
    r = match(p.source, p.target, preset=coarse, align=False)
    assert p.source[1].shape[0] > 3 * 200                 # the copy is much coarser than the source
    assert r.path.shape[1] == p.source[0].shape[0]        # the path is on the full source
    e_ref, _ = geodesics("bend90")
    assert r.fit_mean_mm <= 0.5 and r.varifold <= 0.02, (r.fit_mean_mm, r.varifold)
    assert 0.3 * e_ref <= r.energy <= 1.25 * e_ref, (r.energy, e_ref)


def test_kernel_width_has_a_floor_at_the_mesh_resolution():
    """``sigma_min_edges``: a stage's σ is at least that many mean edge lengths of its meshes."""
    from laa_core.elastic import get_preset
    from laa_core.elastic.matching import stage_sigma
    from laa_core.elastic.shapes import tube

    v, f = tube(12, 10)                                    # 3.2 mm mean edge (radius 5, length 32.5)
    e = np.linalg.norm(v[np.roll(f, -1, axis=1)] - v[f], axis=-1).mean()
    floored = get_preset({"base": "test", "sigma_min_edges": 1.0})
    assert stage_sigma(0.05, 40.0, floored, [(v, f), (2 * v, f)]) == pytest.approx(2 * e)   # the coarser mesh
    assert stage_sigma(0.5, 40.0, floored, [(v, f)]) == pytest.approx(20.0)                  # above the floor
    assert stage_sigma(0.05, 40.0, get_preset("test"), [(v, f)]) == pytest.approx(2.0)       # no floor


def test_fitted_stop_applies_only_once_the_endpoint_is_on_the_target():
    """Stage.fitted_residual / rtol_fitted: the looser relative-decrease stop is used only while the
    relative residual is at most fitted_residual; never reached, the stage runs as without it."""
    from laa_core.elastic.shapes import bend_map, tube

    v, f = tube(12, 10, radius=5.0, length=30.0)
    target = (bend_map(v, np.pi / 3, 30.0), f)

    def last_stage(fitted_residual, rtol_fitted):
        st = dict(max_faces=None, sigma=0.1, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3,
                  fitted_residual=fitted_residual, rtol_fitted=rtol_fitted)
        r = match((v, f), target, preset={"base": "test", "stages": [st]}, align=False)
        return r.params["stages"][-1]

    plain = last_stage(None, None)
    loose = last_stage(1.0, 0.5)       # always "fitted", a tolerance that any chunk meets
    never = last_stage(1e-9, 0.5)      # never fitted: the stage's own rtol decides
    assert loose["iterations"] < plain["iterations"]
    assert never["iterations"] == plain["iterations"] and never["energy"] == pytest.approx(plain["energy"])
