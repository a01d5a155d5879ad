"""Generalisation: the method on shapes from a generator it was never tuned on.

laa_core.synthetic made the families the network was trained on and the four-family elbow test's
cohort; tests/core/analysis/independent_shapes.py is written differently (swept tubes of four
kinds: cone, hook, bulb, ribbon; random size, noise and rigid motion). Its 12 shapes' elastic
distances (``test`` preset, both directions) are stored in tests/data/independent_cohort.json by
benchmarks/make_independent_cohort.py (132 matches, ~2 min CPU); here the stored shapes are
regenerated and checked against their checksums, one pair is recomputed with today's engine (the
stored matrix must be what the engine gives), and the analysis must recover the four kinds.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from laa_core.analysis import analyse
from tests.core.analysis.independent_shapes import KINDS, cohort, pouch

DATA = Path(__file__).resolve().parents[2] / "data" / "independent_cohort.json"


@pytest.fixture(scope="module")
def stored():
    rec = json.loads(DATA.read_text())
    shapes, kinds = cohort(rec["per_kind"], rec["seed"])
    rec["shapes"], rec["D"] = shapes, np.array(rec["D_directed"])
    assert kinds == rec["kinds"]
    return rec


def test_the_stored_matrix_belongs_to_these_shapes_and_todays_engine(stored):
    """The generator still makes the stored shapes, and one pair recomputed now gives the stored
    distance (1 %: the engine is deterministic on one machine; float sums may differ across CPUs).
    If this fails after an engine change, rerun benchmarks/make_independent_cohort.py."""
    from laa_core.elastic import match
    from laa_core.elastic.presets import preset_key

    shapes = stored["shapes"]
    assert [round(float(np.abs(m.verts).sum()), 6) for m in shapes] == stored["checksums"]
    assert stored["key"] == preset_key("test"), "the test preset changed: rerun make_independent_cohort.py"
    i, j = 0, 4                                              # a cone to a hook
    d = match(shapes[i], shapes[j], preset="test").distance
    assert d == pytest.approx(stored["D"][i, j], rel=0.01)


def test_each_shapes_nearest_neighbour_is_of_its_own_kind(stored):
    """The elastic distance ranks a shape of the same kind (other size, noise, pose) nearest,
    for all 12 shapes, in the symmetrised matrix the cohort analysis uses."""
    D = stored["D"]
    S = 0.5 * (D + D.T)
    kinds = stored["kinds"]
    nn = [int(np.argmin(np.where(np.arange(len(S)) == i, np.inf, S[i]))) for i in range(len(S))]
    assert [kinds[j] for j in nn] == kinds, np.round(S, 1)


def test_the_analysis_finds_the_four_kinds(stored):
    """analyse() with its default rule on the symmetrised matrix: K = 4, the clusters are the kinds
    (adjusted Rand index 1); the K-means and agglomerative partitions agree."""
    D = stored["D"]
    S = 0.5 * (D + D.T)
    ids = [f"I{k:02d}" for k in range(len(S))]
    r = analyse(S, ids, n_runs=30)
    kinds = stored["kinds"]
    assert r["k"] == 4, r["k_rules"]
    assert adjusted_rand_score(kinds, [r["labels"][i] for i in ids]) == 1.0
    assert adjusted_rand_score(kinds, [r["agglomerative"]["labels"][i] for i in ids]) == 1.0


def test_the_generator_makes_what_it_says():
    """The kinds differ where their descriptions say (so the test above is about kinds, not noise)."""
    rng = np.random.default_rng(0)
    m = {k: pouch(k, rng, moved=False) for k in KINDS}
    ost = {k: m[k].verts[:10] for k in KINDS}                # the open ring at the ostium
    tip = {k: m[k].verts[-1] for k in KINDS}
    assert max(v[:, 2].std() for v in ost.values()) < 1.5      # the ostium ring near the z = 0 plane
    assert tip["cone"][2] > 25 and abs(tip["cone"][0]) < 1.5                  # straight
    assert tip["hook"][2] < 0.6 * tip["cone"][2] and tip["hook"][0] > 10      # turned back sideways
    widest = lambda k: np.ptp(m[k].verts[:, :2], axis=0).max()                # noqa: E731
    assert widest("bulb") > 1.6 * np.ptp(ost["bulb"][:, :2], axis=0).max()    # a neck, then a lobe
    flat = np.sort(np.ptp(m["ribbon"].verts[:, :2], axis=0))
    assert flat[1] > 2.5 * flat[0]                                            # a flat cross-section
    with pytest.raises(ValueError, match="kind must be one of"):
        pouch("windsock", rng)
