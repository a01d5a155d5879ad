"""The conventions of analysis/clustering.py, one function at a time, on inputs whose answer is known
by hand (the published labels, K and medoids depend on each of them; see the module's docstring).

Written against the surviving mutants of benchmarks/mutation_score.py (analysis/clustering.py).
"""
from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import KMeans

from laa_core.analysis import clustering as cl
from laa_core.analysis.errors import AnalysisError


def _blobs(seed=0, n_per=(6, 5, 4), spread=0.6):
    """Three well-separated blobs in the plane (sizes 6, 5, 4), shuffled."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    X = np.concatenate([c + spread * rng.standard_normal((n, 2)) for c, n in zip(centres, n_per)])
    truth = np.repeat(np.arange(3), n_per)
    order = rng.permutation(len(X))
    return X[order], truth[order]


# ------------------------------------------------------------------------------ labels
def test_canonical_labels_number_by_size_then_first_member():
    got = cl.canonical_labels(np.array([7, 3, 3, 9, 9, 9, 7, 5]))
    # sizes: 9 -> 3, then 7 and 3 both 2 (7 is met first), then 5
    assert got.tolist() == [2, 3, 3, 1, 1, 1, 2, 4] and got.dtype == np.int64
    # ties of every size go to the first member's index, whatever the raw label values
    assert cl.canonical_labels(["b", "a", "c"]).tolist() == [1, 2, 3]
    assert cl.canonical_labels([5, 5, 2, 2, 8, 8]).tolist() == [1, 1, 2, 2, 3, 3]
    assert cl.canonical_labels([2, 2, 5, 5, 8]).tolist() == [1, 1, 2, 2, 3]


def test_align_labels_renames_to_the_best_overlap_and_new_clusters_get_unused_names():
    ref = np.array([1, 1, 1, 2, 2, 3, 3, 3])
    # the same partition under other names, one point moved: names follow the majorities
    got = cl.align_labels(np.array([4, 4, 4, 8, 8, 6, 6, 8]), ref)
    assert got.tolist() == [1, 1, 1, 2, 2, 3, 3, 2] and got.dtype == np.int64
    # more clusters than the reference: the extra one gets the smallest name the reference does not use
    got = cl.align_labels(np.array([1, 1, 2, 3, 3, 4, 4, 4]), ref)
    assert got.tolist() == [1, 1, 4, 2, 2, 3, 3, 3]
    # two extra clusters (6 and 8) get 3 and 4, in the order of their own names
    got = cl.align_labels(np.array([7, 7, 8, 9, 9, 6]), np.array([1, 1, 1, 2, 2, 2]))
    assert got.tolist() == [1, 1, 4, 2, 2, 3]
    # fewer clusters than the reference: each keeps its best match
    assert cl.align_labels(np.array([9, 9, 9, 9, 7, 7, 7, 7]), ref).tolist() == [1] * 4 + [3] * 4


# ------------------------------------------------------------------------------ scores
def test_scores_are_defined_from_two_to_n_minus_one_clusters():
    X, truth = _blobs()
    n = len(X)
    none = {"silhouette": None, "calinski_harabasz": None, "davies_bouldin": None}
    assert cl.scores(X, np.zeros(n)) == none                     # one cluster
    assert cl.scores(X, np.arange(n)) == none                    # n singletons
    top = cl.scores(X, np.r_[np.arange(n - 1), 0])               # n - 1 clusters: defined
    assert all(isinstance(v, float) for v in top.values())
    two = cl.scores(X, np.r_[np.zeros(n - 1), 1])                # 2 clusters: defined
    assert all(isinstance(v, float) for v in two.values())
    s = cl.scores(X, truth)                                      # the true blobs: well separated
    assert s["silhouette"] > 0.8 and s["davies_bouldin"] < 0.2 and s["calinski_harabasz"] > 100


# ------------------------------------------------------------------------------ K-means
def test_kmeans_once_is_sklearn_with_the_pinned_parameters():
    rng = np.random.default_rng(5)
    X = rng.standard_normal((40, 3))                             # no structure: the parameters matter
    for seed in range(6):
        labels, inertia = cl.kmeans_once(X, 4, seed)
        km = KMeans(n_clusters=4, init="k-means++", n_init=1, max_iter=300, tol=1e-4,
                    algorithm="lloyd", random_state=seed).fit(X)
        assert labels.tolist() == km.labels_.tolist() and labels.dtype == np.int64
        assert inertia == pytest.approx(km.inertia_, rel=1e-12)
        centres = np.array([X[labels == c].mean(axis=0) for c in range(4)])
        assert inertia == pytest.approx(np.sum((X - centres[labels]) ** 2), rel=1e-9)


def test_kmeans_runs_use_consecutive_seeds():
    X, _ = _blobs(spread=3.0)
    runs = cl.kmeans_runs(X, 3, n_runs=5, seed=11)
    assert len(runs) == 5
    for r, labels in enumerate(runs):
        assert labels.tolist() == cl.canonical_labels(cl.kmeans_once(X, 3, 11 + r)[0]).tolist()
    assert len(cl.kmeans_runs(X, 2)) == 100                      # the published default: 100 runs
    assert cl.kmeans_runs(X, 2)[0].tolist() == cl.canonical_labels(cl.kmeans_once(X, 2, 0)[0]).tolist()


def test_most_frequent_counts_and_breaks_ties_by_first_seen():
    a, b, c = (np.array(x) for x in ([1, 1, 2], [1, 2, 2], [1, 2, 3]))
    best, count = cl.most_frequent([a, b, b, c, a])
    assert best.tolist() == a.tolist() and count == 2 and best.dtype == np.int64
    best, count = cl.most_frequent([c, b, b, b, a])
    assert best.tolist() == b.tolist() and count == 3


def test_inertia_curve_is_the_total_sum_of_squares_then_the_lowest_over_seeds():
    X, _ = _blobs(spread=2.5)
    curve = cl.inertia_curve(X, 4, n_runs=4, seed=3)
    assert len(curve) == 4
    assert curve[0] == pytest.approx(float(np.sum((X - X.mean(axis=0)) ** 2)), rel=1e-12)
    for k in (2, 3, 4):
        assert curve[k - 1] == min(cl.kmeans_once(X, k, 3 + r)[1] for r in range(4))
    assert curve == sorted(curve, reverse=True)
    default = cl.inertia_curve(X, 3)                             # 100 runs from seed 0
    assert default[2] == min(cl.kmeans_once(X, 3, r)[1] for r in range(100))


def test_elbow_is_the_largest_absolute_second_difference():
    assert cl.elbow([100.0, 40.0, 30.0, 25.0]) == 2              # d2 = 50, 5
    assert cl.elbow([100.0, 90.0, 20.0, 15.0, 12.0]) == 3        # d2 = -60, 65, 2
    assert cl.elbow([10.0, 9.0, 8.0]) == 2                       # a straight line: the smallest K
    assert cl.elbow([0.0, 10.0, 0.0, 10.0, 0.0]) == 2            # ties: the smallest K
    assert cl.elbow([5.0, 1.0, 0.0, 0.0, -30.0]) == 4            # a negative second difference counts
    with pytest.raises(AnalysisError, match="at least K = 1, 2, 3"):
        cl.elbow([3.0, 1.0])


# ------------------------------------------------------------------------------ agglomerative
def test_agglomerative_average_linkage_and_its_cut_heights():
    X = np.array([[0.0], [1.0], [5.0], [6.0], [20.0]])
    labels, Z, cut = cl.agglomerative(X, 3)
    # merges: {0,1} at 1, {2,3} at 1, then average linkage {01}-{23}: mean(5,6,4,5) = 5, then 20 - ...
    np.testing.assert_allclose(Z[:, 2], [1.0, 1.0, 5.0, (20 + 19 + 15 + 14) / 4])
    assert labels.tolist() == [1, 1, 2, 2, 3]
    assert cut == pytest.approx((1.0 + 5.0) / 2)
    assert cl.agglomerative(X, 2)[2] == pytest.approx((5.0 + 17.0) / 2)
    assert cl.agglomerative(X, 2)[0].tolist() == [1, 1, 1, 1, 2]
    lab1, _, cut1 = cl.agglomerative(X, 1)
    assert lab1.tolist() == [1] * 5 and cut1 == pytest.approx(17.0 * 1.05)
    lab5, _, cut5 = cl.agglomerative(X, 5)
    assert sorted(lab5.tolist()) == [1, 2, 3, 4, 5] and cut5 == pytest.approx(0.5)
    assert cl.agglomerative(X, 4)[2] == pytest.approx((1.0 + 1.0) / 2)
    # a line at the cut height crosses exactly k branches (k = 4 is a tie: two merges at height 1)
    for k in (1, 2, 3):
        _, Zk, h = cl.agglomerative(X, k)
        assert int(np.sum(Zk[:, 2] > h)) == k - 1


# ------------------------------------------------------------------------------ medoids, agreement
def test_medoids_minimise_the_sum_within_their_cluster_ties_to_the_smallest_index():
    D = np.array([[0, 1, 4, 9, 9],
                  [1, 0, 1, 9, 9],
                  [4, 1, 0, 9, 9],
                  [9, 9, 9, 0, 2],
                  [9, 9, 9, 2, 0]], dtype=float)
    got = cl.medoids(D, np.array([2, 2, 2, 1, 1]))
    assert got == {1: 3, 2: 1} and all(type(k) is int and type(v) is int for k, v in got.items())
    assert list(got) == [1, 2]
    # the sums count only members of the same cluster: with 0..2 and 3..4 the outsider's distances do not matter
    D2 = D.copy()
    D2[0, 3:] = D2[3:, 0] = 0.0
    assert cl.medoids(D2, np.array([1, 1, 1, 2, 2]))[1] == 1


def test_agreement_is_ari_and_arithmetic_nmi():
    ref = [0, 0, 0, 0, 1, 1, 1, 1]
    same = [5, 5, 5, 5, 3, 3, 3, 3]
    split = [0, 0, 1, 1, 2, 2, 3, 3]                              # entropies 1 and 2 bits: the mean matters
    ari, nmi = cl.agreement([np.array(same), np.array(split)], np.array(ref))
    assert ari[0] == pytest.approx(1.0) and nmi[0] == pytest.approx(1.0)
    # mutual information 1 bit, H(ref) = 1, H(split) = 2: arithmetic 2*1/(1+2), not geometric 1/sqrt(2)
    assert nmi[1] == pytest.approx(2.0 / 3.0)
    # ARI of the split: pairs together in both 4, in ref 12, in split 4, of 28
    exp = (4 - 12 * 4 / 28) / (0.5 * (12 + 4) - 12 * 4 / 28)
    assert ari[1] == pytest.approx(exp)


def test_summary_drops_nones_and_gives_the_2_5_and_97_5_percentiles():
    v = list(range(1, 42))                                       # 1..41: percentiles at 2 and 40
    s = cl.summary(v + [None])
    assert s == {"mean": 21.0, "median": 21.0, "lo": pytest.approx(2.0), "hi": pytest.approx(40.0)}
    skew = cl.summary([0.0, 0.0, 0.0, 0.0, 100.0])
    assert skew["mean"] == 20.0 and skew["median"] == 0.0 and skew["lo"] == 0.0
    assert skew["hi"] == pytest.approx(90.0)                     # linear between 0 (75 %) and 100
    assert cl.summary([3.5]) == {"mean": 3.5, "median": 3.5, "lo": 3.5, "hi": 3.5}   # one run: all four are it
    assert cl.summary([None, None]) == {"mean": None, "median": None, "lo": None, "hi": None}
    assert cl.summary([]) == {"mean": None, "median": None, "lo": None, "hi": None}


def test_one_thread_limits_every_pool_to_one_thread():
    from threadpoolctl import threadpool_info

    with cl.one_thread():
        inside = threadpool_info()
    assert inside and all(p["num_threads"] == 1 for p in inside)


def test_one_thread_limits_a_pool_loaded_after_its_first_use():
    """The pools were searched once per process: torch's OpenMP, imported after a first clustering
    (tests/core/analysis run alone: test_analysis clusters, test_centre_paths imports torch), kept
    2 threads inside ``one_thread`` (the test above failed then, and passed in the full suite, where
    torch comes first). A fresh interpreter gives the order; 2 threads by default, so a pool left
    unlimited shows."""
    import json
    import os
    import subprocess
    import sys

    code = ("import json\n"
            "from laa_core.analysis import clustering as cl\n"
            "from threadpoolctl import threadpool_info\n"
            "with cl.one_thread():\n    pass\n"
            "import torch  # noqa: F401 - brings its own OpenMP pool\n"
            "with cl.one_thread():\n    inside = threadpool_info()\n"
            "print(json.dumps([[p['filepath'], p['num_threads']] for p in inside]))\n")
    env = {**os.environ, "OMP_NUM_THREADS": "2", "OPENBLAS_NUM_THREADS": "2", "MKL_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    pools = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(pools) >= 3 and all(n == 1 for _, n in pools), pools
