"""Bootstrap / leave-one-out stability and the reliability warnings, on cohorts with known structure."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from laa_core.analysis import AnalysisError, analyse
from laa_core.analysis.stability import _cluster_jaccard, _mates_jaccard, reliability, stability


def test_jaccard_helpers_on_a_hand_example():
    a = np.array([1, 1, 1, 2, 2])
    b = np.array([1, 1, 2, 2, 2])
    # point 0: mates {1,2} -> {1}: 1/2; point 2: {0,1} -> {3,4}: 0; point 3: {4} -> {2,4}: 1/2
    assert np.allclose(_mates_jaccard(a, b), [0.5, 0.5, 0.0, 0.5, 0.5])
    assert _cluster_jaccard(a, b) == {1: 2 / 3, 2: 2 / 3}
    assert np.all(_mates_jaccard(a, a) == 1.0)


def _points(noise, rng, n_per=5):
    C = np.array([(0, 0), (6, 0), (0, 6), (6, 6)], dtype=float)
    X = np.concatenate([rng.normal(c, noise, (n_per, 2)) for c in C])
    return cdist(X, X), [f"P{i:02d}" for i in range(len(X))]


def test_clean_cohort_is_stable_noisy_cohort_is_not():
    rng = np.random.default_rng(0)
    D, ids = _points(0.4, rng)
    r = analyse(D, ids, k=4, n_runs=10)
    s = stability(D, r, n_boot=40)
    assert min(s["cluster"].values()) > 0.9 and min(s["patient"].values()) > 0.9
    assert all(v == 1.0 for v in s["loo"]["patients"].values())
    assert reliability(r, s)["unstable_patients"] == []
    Dn, ids_n = _points(2.6, np.random.default_rng(0))
    rn = analyse(Dn, ids_n, k=4, n_runs=10)
    sn = stability(Dn, rn, n_boot=40)
    assert np.mean(list(sn["patient"].values())) < np.mean(list(s["patient"].values())) - 0.15
    assert min(sn["cluster"].values()) < 0.85


def test_a_patient_between_two_clusters_is_the_unstable_one():
    rng = np.random.default_rng(1)
    X = np.concatenate([rng.normal((0, 0), 0.3, (6, 2)), rng.normal((6, 0), 0.3, (6, 2)),
                        rng.normal((3, 7), 0.3, (6, 2)), [[3.0, 0.0]]])
    D = cdist(X, X)
    ids = [f"P{i:02d}" for i in range(len(X))]
    r = analyse(D, ids, k=3, n_runs=10)
    s = stability(D, r, n_boot=60)
    worst = min(s["patient"], key=s["patient"].get)
    assert worst == "P18" and s["patient"]["P18"] < 0.75
    assert np.median(list(s["patient"].values())) > 0.85


def test_agglomerative_stability_and_determinism():
    D, ids = _points(0.4, np.random.default_rng(2))
    r = analyse(D, ids, k=4, n_runs=5)
    a = stability(D, r, n_boot=10, method="agglomerative", seed=3)
    b = stability(D, r, n_boot=10, method="agglomerative", seed=3)
    assert a == b and a["method"] == "agglomerative" and min(a["cluster"].values()) > 0.9
    with pytest.raises(AnalysisError, match="method"):
        stability(D, r, n_boot=2, method="ward")


def test_small_cohort_and_low_silhouette_get_warnings_not_confidence():
    D = np.array([[0, 1, 4], [1, 0, 4.2], [4, 4.2, 0]])
    r = analyse(D, ["a", "b", "c"], n_runs=5)
    rel = reliability(r)
    assert not rel["confident"] and "Small cohort: 3 patients" in rel["warnings"][0]
    low = {"n": 30, "kmeans": {"silhouette": {"mean": 0.12}}}
    rel_low = reliability(low)
    assert not rel_low["confident"] and any("Low silhouette (0.12" in w for w in rel_low["warnings"])
    agg_low = {"n": 30, "method": "agglomerative", "agglomerative": {"silhouette": 0.2},
               "kmeans": {"silhouette": {"mean": 0.8}}}
    assert not reliability(agg_low)["confident"]          # the silhouette of the method shown
    good, ids = _points(0.4, np.random.default_rng(0))
    assert reliability(analyse(good, ids, k=4, n_runs=5))["confident"]
