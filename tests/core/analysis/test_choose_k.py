"""Choosing K: the paper's elbow, the knee, silhouette and the gap statistic.

Cohorts here are built without laa_core.synthetic: point configurations with known clusters
and a distance matrix of held-out curve shapes (tubes' centrelines of four kinds).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from sklearn.metrics import adjusted_rand_score

from laa_core.analysis import analyse
from laa_core.analysis import choose_k as ck
from laa_core.analysis import clustering as cl

# a hand-made curve: big drops up to K = 4, flat after; the paper's |second difference| is
# largest at K = 2 (Δ²(2) = 100 - 100 + 25 = 25 > Δ²(4) = 25 - 6 + 2.5 = 21.5)
CURVE = [100.0, 50.0, 25.0, 3.0, 2.5, 2.0, 1.6, 1.3]


def test_knee_and_elbow_on_a_known_curve():
    assert cl.elbow(CURVE) == 2
    assert ck.knee(CURVE) == 4
    # the knee is the point farthest below the chord of (K, log I) rescaled to the unit square
    y = np.log(CURVE)
    y = (y - y[-1]) / (y[0] - y[-1])
    below = (1 - np.arange(8) / 7) - y
    assert ck.knee(CURVE) == int(np.argmax(below[1:-1])) + 2
    assert ck.knee([5.0, 5.0, 5.0]) == 2          # no drop at all
    with pytest.raises(ValueError):
        ck.knee([3.0, 1.0])


def test_gap_first_se_max_rule():
    # first local max at K = 4 (0.9 >= 0.85); smallest K within one s of it: K = 3 (0.8 >= 0.9 - 0.15)
    assert ck.gap_k([0.1, 0.3, 0.8, 0.9, 0.85], [0.05] * 3 + [0.15, 0.05]) == 3
    assert ck.gap_k([0.5, 0.2, 0.1], [0.01] * 3) == 1
    assert ck.gap_k([0.1, 0.2, 0.3], [0.01] * 3) == 3         # keeps rising: Kmax


def _blobs(centres, n, sd, rng):
    X = np.concatenate([rng.normal(c, sd, (n, len(c))) for c in centres])
    return X, np.repeat(np.arange(len(centres)), n)


def test_square_in_the_plane_the_default_finds_four_the_paper_finds_two():
    """Four equal clusters at a square's corners in m = 2: the case the paper's rule cannot
    get (docs/ANALYSIS.md). analyse() on the Euclidean distance matrix: default K = 4."""
    rng = np.random.default_rng(3)
    X, fam = _blobs([(0, 0), (5, 0), (0, 5), (5, 5)], 5, 0.4, rng)
    D = cdist(X, X)
    ids = [f"S{i}" for i in range(len(X))]
    r = analyse(D, ids, n_runs=20)
    assert r["m"] == 2 and r["k"] == 4 and r["k_method"] == "knee"
    assert r["k_rules"]["choices"]["elbow"] == 2 == cl.elbow(r["inertia"])
    assert r["k_rules"]["choices"]["silhouette"] == 4
    assert adjusted_rand_score(fam, [r["labels"][i] for i in ids]) == 1.0
    assert not r["k_rules"]["agree"] and "paper's elbow chooses K = 2" in r["k_rules"]["disagreement"]
    # the paper's rule stays reproducible on request
    e = analyse(D, ids, k="elbow", n_runs=20)
    assert e["k"] == 2 and e["k_method"] == "elbow"


@pytest.mark.parametrize("K", [3, 4, 5])
def test_knee_finds_k_in_random_planar_configurations(K):
    """Random well-separated planar centres (min distance 4 SD... 8 SD), equal clusters of 5:
    the knee finds K in at least 5 of 6 configurations."""
    rng = np.random.default_rng(10 + K)
    hits = 0
    for _ in range(6):
        while True:
            C = rng.uniform(0, 3, (K, 2))
            if (cdist(C, C) + 9 * np.eye(K)).min() > 1.2:
                break
        X, _ = _blobs(C, 5, 0.15, rng)
        hits += ck.knee(cl.inertia_curve(X, 8, n_runs=5)) == K
    assert hits >= 5


def _centreline(kind: str, rng) -> np.ndarray:
    """60 points (mm) along a held-out curve family, ostium at the origin, roughly along +z."""
    t = np.linspace(0, 1, 60)
    L = rng.uniform(28, 34)
    if kind == "straight":
        P = np.column_stack([0 * t, 0 * t, L * t])
    elif kind == "hook":                                   # bent back by ~150 degrees
        a = np.pi * rng.uniform(0.78, 0.88) * t
        R = L / np.pi
        P = np.column_stack([R * (1 - np.cos(a)), 0 * t, R * np.sin(a) * 1.6])
    elif kind == "fork":                                   # trunk then two arms (points alternate)
        s = np.minimum(t * 2, 1)
        arm = np.where(np.arange(60) % 2 == 0, 1, -1) * np.maximum(t - 0.5, 0) * L * 0.9
        P = np.column_stack([arm, 0 * t, L * 0.5 * s + np.maximum(t - 0.5, 0) * L * 0.4])
    else:                                                  # "coil": short helix
        a = 4 * np.pi * t
        P = np.column_stack([6 * np.cos(a) - 6, 6 * np.sin(a), L * 0.35 * t])
    return P + rng.normal(0, 0.4, P.shape)


def test_held_out_curve_cohort_at_m2_default_finds_the_four_kinds():
    """Twelve held-out shapes (3 of each of four curve kinds, not our LAA generator), the
    symmetric mean-closest-point (chamfer) distance as the cohort matrix: at m = 2 the default
    rule chooses K = 4 and recovers the kinds."""
    rng = np.random.default_rng(7)
    kinds = ["straight", "hook", "fork", "coil"]
    curves, fam = [], []
    for k in kinds:
        for _ in range(3):
            curves.append(_centreline(k, rng))
            fam.append(k)
    n = len(curves)
    D = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            C = cdist(curves[i], curves[j])
            D[i, j] = D[j, i] = 0.5 * (C.min(axis=1).mean() + C.min(axis=0).mean())
    ids = [f"H{i:02d}" for i in range(n)]
    r = analyse(D, ids, n_runs=30)
    assert r["k"] == 4
    assert adjusted_rand_score(fam, [r["labels"][i] for i in ids]) == 1.0
