"""The neck rules on hand-made section profiles, and the refusals of automatic cuts whose
ostium is not an appendage's (too wide, or a notched outline). No meshes: milliseconds."""
import numpy as np
import pytest

from laa_core.surface import ostium as O
from laa_core.surface.measure import measure_laa
from laa_core.surface.plane import Plane


def _profile(diameters, solidity):
    """A branch profile from per-mm section diameters (mm) and solidities (NaN: no section)."""
    d = np.asarray(diameters, float)
    return {"s": np.arange(1.0, len(d) + 1.0), "area": np.pi * (d / 2.0) ** 2,
            "solidity": np.asarray(solidity, float)}


def test_a_notch_along_a_tube_of_constant_calibre_is_not_the_junction():
    # Convex sections of 20 mm to 30 mm from the tip; a shallow notch from 31 mm (a fold running
    # along the appendage's side) while the calibre stays 20 -> 19 mm; the body opens at 38 mm.
    d = [12.0] * 10 + list(np.linspace(12, 20, 10)) + [20.0] * 10 + [20.0, 19.8, 19.5, 19.2, 19.0, 19.3, 19.6]
    d += [np.nan] * 20
    sol = [1.0] * 30 + [0.985] * 7 + [np.nan] * 20
    neck = O.find_neck(_profile(d, sol))
    assert neck["rule"] == "notch"
    # the neck is the narrowest section before the sections widen (35 mm), not the last convex one (30 mm)
    assert neck["index"] + 1.0 == 35.0


def test_a_notch_where_the_sections_widen_at_once_stays_the_junction():
    d = [12.0] * 10 + list(np.linspace(12, 20, 10)) + [20.0] * 10 + list(np.linspace(21, 34, 8)) + [np.nan] * 20
    sol = [1.0] * 30 + [0.95] * 8 + [np.nan] * 20
    neck = O.find_neck(_profile(d, sol))
    assert neck["rule"] == "notch" and neck["index"] + 1.0 == 30.0


def test_a_fold_caught_briefly_inside_a_lobed_appendage_is_passed():
    # 27 mm: the neck between two lobes (15 mm); 28-30 mm: the plane catches the proximal lobe's
    # fold (a notched section twice as wide); 31-39 mm: back to an 18 mm tube; 40 mm on: the body.
    d = [14.0] * 20 + [16, 16, 15.5, 15, 14.8, 15, 15.5] + [31.5, 32.4, 28.1] + [18.5, 18.2] + [18.0] * 6
    d += [18.5, 36.0, 40.0, 42.0] + [np.nan] * 15
    sol = [1.0] * 27 + [0.79, 0.81, 0.86] + [1.0] * 9 + [0.85, 0.88, 0.9] + [np.nan] * 15
    prof = _profile(d, sol)
    neck = O.find_neck(prof)
    assert prof["s"][neck["index"]] >= 36.0, "the fold inside the appendage was taken for its junction"
    assert prof["s"][neck["index"]] <= 39.0


def _plane(source="auto"):
    p = Plane(np.zeros(3), np.array([0.0, 0.0, 1.0]), "auto")
    p.meta = {"confidence": 0.9, "reason": "test", "apex_source": source}
    return p


GOOD = {"volume_ml": 5.0, "ostium_dmax_mm": 25.0, "depth_mm": 25.0, "ostium_solidity": 1.0}


# 44 mm is also outside the typical 15-35 mm (x 0.7 again); a notch alone is x 0.7.
@pytest.mark.parametrize("change, words, kept", [({"ostium_dmax_mm": 44.0}, "44 mm across", 0.9 * 0.7 * 0.7),
                                                 ({"ostium_solidity": 0.93}, "notched", 0.9 * 0.7)])
def test_an_automatic_cut_with_an_ostium_no_appendage_has_is_refused(change, words, kept):
    assert not O.assess_cut(_plane(), GOOD)["refused"]
    v = O.assess_cut(_plane(), {**GOOD, **change})
    assert v["refused"] and words in v["reason"]
    # from a tip the user gave, the same cut is kept, less sure, with the reason said
    g = O.assess_cut(_plane("given"), {**GOOD, **change})
    assert not g["refused"] and g["confidence"] == pytest.approx(kept, abs=1e-3) and words in g["reason"]


def test_ostium_solidity_of_an_oval_and_of_a_notched_outline():
    from laa_core.io.mesh import TriMesh

    def fan(r):  # an open cup: a planar fan of outline radius r(phi) at z=0 and a point at z=10
        phi = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        rim = np.stack([r(phi) * np.cos(phi), r(phi) * np.sin(phi), np.zeros_like(phi)], axis=1)
        verts = np.vstack([rim, [[0.0, 0.0, 10.0]]])
        faces = np.stack([np.arange(64), np.roll(np.arange(64), -1), np.full(64, 64)], axis=1)
        return TriMesh(verts, faces)

    plane = Plane(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    oval = measure_laa(fan(lambda p: 10.0 / np.sqrt(np.cos(p) ** 2 + (np.sin(p) / 0.6) ** 2)), plane)
    assert oval["ostium_solidity"] > 0.99
    # a deep fold (the outline's radius halves over a quarter of the turn): clearly below the 0.97 limit
    notched = measure_laa(fan(lambda p: 10.0 - 5.0 * np.exp(-((p - np.pi) / 0.4) ** 2)), plane)
    assert notched["ostium_solidity"] < O.AUTO_MIN_OSTIUM_SOLIDITY


def _auto_plane(scale):
    from laa_core.surface.plane import Plane

    return Plane(np.zeros(3), np.array([0, 0, 1.0]),
                 meta={"confidence": 0.9, "reason": "r", "apex_source": "auto", "size_scale": scale})


def test_a_large_atrium_is_judged_by_its_own_size_but_not_past_the_hard_limits():
    """An appendage of a dilated atrium (x 1.2) with a 39.5 mm ostium, 58 mm deep and 24 mL is
    typical for its size (on a typical atrium each number is doubted and the cut refused);
    a 52 mm ostium is refused whatever the size."""
    from laa_core.surface.ostium import assess_cut

    m = {"volume_ml": 24.0, "ostium_dmax_mm": 39.5, "depth_mm": 58.0, "ostium_solidity": 1.0}
    big = assess_cut(_auto_plane(1.2), m)
    assert not big["refused"] and not big["unsure"] and big["confidence"] == pytest.approx(0.9)
    typical = assess_cut(_auto_plane(1.0), m)
    assert typical["refused"] and typical["confidence"] < 0.5
    assert all(w in typical["reason"] for w in ("volume", "max diameter", "depth"))
    huge = assess_cut(_auto_plane(1.35), {**m, "ostium_dmax_mm": 52.0})
    assert huge["refused"] and "impossible" in huge["reason"]


def test_atypical_numbers_lower_the_confidence_by_how_far_out_they_are():
    """Just past a typical bound: barely; a quarter beyond it or further: x 0.7; both sides."""
    from laa_core.surface.ostium import _atypical_factor

    assert _atypical_factor(15.0, 2.0, 15.0) == pytest.approx(1.0)
    assert _atypical_factor(15.0 * 1.125, 2.0, 15.0) == pytest.approx(0.85)
    assert _atypical_factor(30.0, 2.0, 15.0) == pytest.approx(0.7)
    assert _atypical_factor(2.0 / 1.25, 2.0, 15.0) == pytest.approx(0.7)
    assert 0.7 < _atypical_factor(1.9, 2.0, 15.0) < 1.0


def test_size_scale_of_balls():
    """(V / 90 mL)^(1/3), clipped to 1-1.35: a ball of 90 mL is 1, of 8 x 90 mL is at the cap,
    a small one stays at 1 (the clinical limits hold for small atria)."""
    from tests.core.surface.surface_shapes import capsule

    from laa_core.surface.ostium import SIZE_SCALE_MAX, size_scale

    r = (3 * 90e3 / (4 * np.pi)) ** (1 / 3)  # mm: a 90 mL ball
    ball = capsule(r, 0.0, n_len=2)
    for s, want in ((1.0, 1.0), (1.2, 1.2), (2.0, SIZE_SCALE_MAX), (0.7, 1.0)):
        b = type(ball)(ball.verts * s, ball.faces)
        assert size_scale(b) == pytest.approx(want, rel=0.01)


def _branch(diameters, rule, neck_mm):
    """A profile of per-mm section diameters (mm) and a neck ``neck_mm`` from the tip by ``rule``."""
    d = np.asarray(diameters, float)
    prof = {"s": np.arange(1.0, len(d) + 1.0), "area": np.pi * (d / 2.0) ** 2}
    return prof, {"index": int(neck_mm) - 1, "rule": rule, "found": True}


def _cands(bulb, *rival_scores):
    """Candidates as :func:`find_apex` returns them: the chosen one (tip 0, score 10) first."""
    return [(0, {"bulbousness": bulb}, 10.0, None, None)] + [
        (k + 1, {"bulbousness": 1.0}, float(s), None, None) for k, s in enumerate(rival_scores)]


def test_a_vein_like_tube_costs_more_when_another_protrusion_scores_too():
    # A 15 mm tube of constant calibre (a vein's look) joining the body abruptly at 30 mm.
    prof, neck = _branch([15.0] * 30 + [40.0] * 10, "sharp", 30)
    alone, why = O._confidence(prof, neck, _cands(1.0), 0)
    assert alone == pytest.approx(0.85 * O.LONE_TUBE_FACTOR) and "no other protrusion scores" in why
    assert O.REFUSE_BELOW <= alone < O.UNSURE_BELOW  # kept, flagged unsure
    # A rival at 60 % (what an atrium without an appendage offers: several closed veins alike).
    rival, why = O._confidence(prof, neck, _cands(1.0, 6.0), 0)
    assert rival == pytest.approx(0.85 * 0.8 * 0.55) and rival < O.REFUSE_BELOW


def test_a_funnel_with_a_rival_is_refused_but_a_lone_one_or_a_pouch_is_kept():
    # Sections widening from 5 mm at the tip to 25 mm at 30 mm, no fold: rule "opening-waist".
    prof, neck = _branch(list(np.linspace(5.0, 25.0, 30)) + [40.0] * 10, "opening-waist", 30)
    lone, _ = O._confidence(prof, neck, _cands(1.0), 0)
    assert lone == pytest.approx(0.7)
    rival, why = O._confidence(prof, neck, _cands(1.0, 3.0), 0)  # a rival at 30 %
    assert rival == pytest.approx(0.7 * O.FUNNEL_FACTOR) and rival < O.REFUSE_BELOW and "funnel" in why
    pouch, _ = O._confidence(prof, neck, _cands(1.2, 3.0), 0)  # a pouch beyond a waist: an appendage's
    assert pouch == pytest.approx(0.7)
    notch, _ = O._confidence(*_branch(list(np.linspace(5.0, 25.0, 30)) + [40.0] * 10, "notch", 30), _cands(1.0, 3.0), 0)
    assert notch == pytest.approx(0.9)  # a fold at the junction: not a funnel


def test_a_pouch_behind_a_fold_is_not_refused_for_a_funnel_scoring_almost_as_high():
    # The chosen branch has a pouch (bulbousness 1.2) and a fold at its junction (rule "notch").
    prof, neck = _branch([10.0] * 5 + [22.0] * 20 + [18.0] * 5 + [40.0] * 10, "notch", 30)
    rival = [(0, {"bulbousness": 1.2}, 10.0, None, None), (1, {"bulbousness": 1.0}, 8.0, None, None)]
    conf, why = O._confidence(prof, neck, rival, 0)
    assert conf == pytest.approx(0.9 * O.POUCH_VS_FUNNEL_FACTOR) and "is a funnel" in why
    # a rival that is a pouch too: as before, almost as likely the appendage (refused)
    rival[1] = (1, {"bulbousness": 1.3}, 8.0, None, None)
    conf, _ = O._confidence(prof, neck, rival, 0)
    assert conf == pytest.approx(0.9 * 0.55) and conf < O.REFUSE_BELOW


def test_a_cut_shallower_than_two_thirds_of_its_ostium_is_a_stump():
    # A bump left where an appendage was (as the CT fixture's: 14 mm deep, 22 mm across), here
    # 16 mm deep (within the typical depths) and 25 mm across at the narrowest: 0.64.
    stump = {**GOOD, "depth_mm": 16.0, "ostium_dmin_mm": 25.0}
    v = O.assess_cut(_plane(), stump)
    assert v["refused"] and "stump" in v["reason"]
    g = O.assess_cut(_plane("given"), stump)  # from a given tip: kept, flagged
    assert not g["refused"] and g["unsure"] and g["confidence"] == pytest.approx(0.9 * O.STUMP_FACTOR, abs=1e-3)
    # 17 mm for 25 mm (0.68; kit_ssm_la_02, the shallowest shared appendage: 0.70-0.77) is a pouch
    kept = O.assess_cut(_plane(), {**GOOD, "depth_mm": 17.0, "ostium_dmin_mm": 25.0})
    assert not kept["refused"] and kept["confidence"] == pytest.approx(0.9)


def test_the_knee_ignores_a_missing_section_before_its_search():
    # A smooth widening from 17 mm (12 mm calibre, then +1.2 mm per mm) into the body (40 mm);
    # a section 12 mm from the tip is missing (infinite). Smoothed as it was, the missing
    # section spread NaN over the knee's first window (a RuntimeWarning) and moved the knee
    # 2 mm further; bridged from its neighbours, the knee is where it is without it.
    import warnings

    s = np.arange(1.0, 41.0)
    big = np.concatenate([np.full(17, 12.0), 12.0 + 1.2 * np.arange(1, 16), np.full(8, 40.0)])
    clean = O._knee(s, big, 15.0)
    big[11] = np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert O._knee(s, big, 15.0) == clean == 16

