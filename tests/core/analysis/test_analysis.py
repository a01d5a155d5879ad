"""Cohort analysis: MDS, clustering scores, the elbow, recovered structure, bad inputs."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.cluster.hierarchy import fcluster
from scipy.spatial.distance import cdist
from sklearn.metrics import (adjusted_rand_score, calinski_harabasz_score,
                             davies_bouldin_score, silhouette_score)

from laa_core.analysis import AnalysisError, analyse, classical_mds, kruskal_stress, mds
from laa_core.analysis import clustering as cl

TETRA = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)


def test_scores_equal_sklearn():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(30, 2))
    labels = np.repeat([1, 2, 3], 10)
    s = cl.scores(X, labels)
    assert s["silhouette"] == pytest.approx(silhouette_score(X, labels), abs=1e-12)
    assert s["calinski_harabasz"] == pytest.approx(calinski_harabasz_score(X, labels), rel=1e-12)
    assert s["davies_bouldin"] == pytest.approx(davies_bouldin_score(X, labels), rel=1e-12)


def test_analyse_scores_match_sklearn_on_its_own_output(block_matrix):
    D, fam, ids = block_matrix()
    r = analyse(D, ids, k=4, n_runs=20)
    X = np.array([r["mds"][i] for i in ids])
    agg = np.array([r["agglomerative"]["labels"][i] for i in ids])
    lab = np.array([r["labels"][i] for i in ids])
    assert r["agglomerative"]["silhouette"] == pytest.approx(silhouette_score(X, agg), abs=1e-12)
    assert r["agglomerative"]["davies_bouldin"] == pytest.approx(davies_bouldin_score(X, agg), rel=1e-12)
    # every run found the same clear partition -> the interval collapses onto sklearn's value
    assert r["kmeans"]["modal_count"] == 20
    ch = r["kmeans"]["calinski_harabasz"]
    assert ch["lo"] == pytest.approx(ch["hi"]) == pytest.approx(calinski_harabasz_score(X, lab))
    assert r["ari"]["mean"] == pytest.approx(adjusted_rand_score(lab, agg))


def test_mds_preserves_euclidean_matrix():
    rng = np.random.default_rng(1)
    P = rng.normal(scale=10.0, size=(25, 2))
    D = cdist(P, P)
    for X in (classical_mds(D, 2), mds(D, 2)[0]):
        assert np.allclose(cdist(X, X), D, atol=1e-6 * D.max())
    assert mds(D, 2)[1] < 1e-8
    # a 3-D configuration squeezed into 2-D has a clearly positive stress
    P3 = rng.normal(size=(25, 3))
    assert kruskal_stress(mds(cdist(P3, P3), 2)[0], cdist(P3, P3)) > 0.05


def test_smacof_does_not_increase_stress_over_classical():
    rng = np.random.default_rng(2)
    P = rng.normal(size=(30, 4))
    D = cdist(P, P)
    assert mds(D, 2)[1] <= kruskal_stress(classical_mds(D, 2), D) + 1e-12


def test_elbow_index_convention():
    # Δ²(2)=100-120+30=10, Δ²(3)=60-60+5=5, Δ²(4)=30-10+4=24, Δ²(5)=5-8+3=0
    assert cl.elbow([100, 60, 30, 5, 4, 3]) == 4
    assert cl.elbow([10, 1, 0.5]) == 2
    with pytest.raises(AnalysisError):
        cl.elbow([3, 1])


def test_elbow_finds_four_blobs():
    rng = np.random.default_rng(0)
    P = np.concatenate([rng.normal(c * 5, 0.5, size=(10, 3)) for c in TETRA])
    inertia = cl.inertia_curve(P, 8, n_runs=10, seed=0)
    assert np.all(np.diff(inertia) <= 1e-9)
    assert cl.elbow(inertia) == 4


def test_elbow_prefers_two_for_a_square_in_the_plane():
    """A documented property of the |Δ²| rule: 4 blobs at a square's corners give K=2
    (splitting in halves removes half the inertia, so Δ²(2) ≥ I(3) ≈ Δ²(4))."""
    rng = np.random.default_rng(0)
    P = np.concatenate([rng.normal(c, 0.3, (5, 2)) for c in [(0, 0), (5, 0), (0, 5), (5, 5)]])
    assert cl.elbow(cl.inertia_curve(P, 8, n_runs=10)) == 2


def test_block_cohort_recovers_families(block_matrix):
    D, fam, ids = block_matrix()
    r = analyse(D, ids, k="elbow", m=3, n_runs=30)      # the paper's rule, in 3-D
    assert r["k"] == 4 and r["k_method"] == "elbow"
    auto = analyse(D, ids, m=2, n_runs=30)              # the default rule, in the paper's plane
    assert auto["k"] == 4 and auto["k_method"] == "knee"
    lab = [r["labels"][i] for i in ids]
    assert adjusted_rand_score(fam, lab) >= 0.9
    assert r["ari"]["mean"] >= 0.9 and r["nmi"]["mean"] >= 0.9
    # in the paper's m = 2 with K given, the families are still recovered
    r2 = analyse(D, ids, k=4, m=2, n_runs=30)
    assert adjusted_rand_score(fam, [r2["labels"][i] for i in ids]) >= 0.9
    # the medoid of each cluster is one of its members
    for c, pid in r2["medoids"].items():
        assert r2["labels"][pid] == int(c)


def test_result_is_json_safe_and_deterministic(block_matrix):
    D, fam, ids = block_matrix(noise=2.0)
    a = analyse(D, ids, n_runs=10, seed=5)
    b = analyse(D, ids, n_runs=10, seed=5)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    for key in ("k", "k_method", "labels", "kmeans", "agglomerative", "ari", "nmi", "inertia",
                "mds", "stress", "medoids", "dendrogram"):
        assert key in a
    assert len(a["inertia"]) == 8
    assert set(a["labels"].values()) == set(range(1, a["k"] + 1))


def test_dendrogram_cut_height_gives_k_clusters(block_matrix):
    D, fam, ids = block_matrix(noise=1.0)
    for k in (2, 3, 4, 6):
        r = analyse(D, ids, k=k, n_runs=3)
        Z = np.array(r["dendrogram"]["linkage"])
        assert len(np.unique(fcluster(Z, r["dendrogram"]["cut_height"], "distance"))) == k


def test_medoid_is_min_sum_member():
    D = np.array([[0, 1, 2, 9], [1, 0, 1.5, 9], [2, 1.5, 0, 9], [9, 9, 9, 0]], dtype=float)
    assert cl.medoids(D, [1, 1, 1, 2]) == {1: 1, 2: 3}


@pytest.mark.parametrize("D, ids, kw, match", [
    (np.zeros((2, 2)), ["a", "b"], {}, "at least 3 patients"),
    (np.array([[0, 1, np.nan], [1, 0, 1], [np.nan, 1, 0]]), "abc", {}, "missing or infinite"),
    (np.array([[0, 1, np.inf], [1, 0, 1], [np.inf, 1, 0]]), "abc", {}, "missing or infinite"),
    (np.array([[0, 1, 2], [1, 0, 1], [2.5, 1, 0]]), "abc", {}, "not symmetric"),
    (np.array([[0, -1, 2], [-1, 0, 1], [2, 1, 0]]), "abc", {}, "negative"),
    (np.array([[0, 1, 2], [1, 0, 1]]), "abc", {}, "square"),
    (np.ones((4, 4)) - np.eye(4), "abcd", {"k": 4}, "out of range"),
    (np.ones((4, 4)) - np.eye(4), "abcd", {"k": 1}, "out of range"),
    (np.ones((4, 4)) - np.eye(4), "abcd", {"k": "many"}, "'auto', a rule"),
    (np.ones((4, 4)) - np.eye(4), "abc", {}, "3 patient IDs"),
    (np.ones((4, 4)) - np.eye(4), "abca", {}, "unique"),
    (np.zeros((5, 5)), "abcde", {}, "nothing to cluster"),
    (np.array([[0, 0, 3, 3], [0, 0, 3, 3], [3, 3, 0, 0], [3, 3, 0, 0.]]), "abcd", {"k": 3}, "2 distinct shapes"),
])
def test_bad_inputs_raise_clear_errors(D, ids, kw, match):
    with pytest.raises(AnalysisError, match=match):
        analyse(D, list(ids), n_runs=3, **kw)


def test_three_patients_work():
    D = np.array([[0, 1, 4], [1, 0, 4.2], [4, 4.2, 0]])
    r = analyse(D, ["a", "b", "c"], n_runs=5)
    assert r["k"] == 2 and r["labels"]["a"] == r["labels"]["b"] != r["labels"]["c"]
