"""Clustering in the MDS space: repeated K-means, average-linkage agglomerative, the elbow.

Conventions (all documented because the published numbers depend on them):

* Cluster labels are integers ``1..K``, numbered by decreasing cluster size,
  ties broken by the smallest member index (the order of ``ids``).
* K-means: scikit-learn ``KMeans(n_clusters=K, init="k-means++", n_init=1,
  max_iter=300, tol=1e-4, algorithm="lloyd", random_state=seed + r)`` for
  run r = 0..n_runs-1.
* Inertia for the elbow: for each K, the lowest inertia over ``n_runs``
  such K-means runs (one run per seed, the same seeds for every K).
* Elbow: with I(1..Kmax), the second difference at K is
  ``Δ²(K) = I(K-1) - 2 I(K) + I(K+1)`` for K = 2..Kmax-1; the elbow K is
  the K with the largest |Δ²(K)| (the smallest such K on ties).
* Agglomerative: SciPy ``linkage(pdist(X), method="average")`` on Euclidean
  distances in the MDS space, cut with ``fcluster(..., K, "maxclust")``.
"""
from __future__ import annotations

from collections import Counter

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import pdist
from sklearn.cluster import KMeans
from sklearn.metrics import (adjusted_rand_score, calinski_harabasz_score,
                             davies_bouldin_score, normalized_mutual_info_score,
                             silhouette_score)

from .errors import AnalysisError

_THREADPOOLS = None     # (len(sys.modules) when searched, ThreadpoolController)


def one_thread():
    """A context that limits the BLAS/OpenMP pools to one thread (tiny problems: threads only add
    overhead on a shared machine). The libraries are searched once and again only after new modules
    were imported: ``threadpool_limits`` searches them on every call (~10 ms, which was half of an
    ``analyse`` of 20 patients), and a search made before a library came (torch's OpenMP, imported
    after a first clustering) left that library's pool unlimited."""
    global _THREADPOOLS
    import sys

    if _THREADPOOLS is None or _THREADPOOLS[0] != len(sys.modules):
        from threadpoolctl import ThreadpoolController

        controller = ThreadpoolController()
        _THREADPOOLS = (len(sys.modules), controller)
    return _THREADPOOLS[1].limit(limits=1)


def canonical_labels(labels) -> np.ndarray:
    """Relabel a partition as 1..K by decreasing size, ties by first member index."""
    labels = np.asarray(labels)
    uniq = list(dict.fromkeys(labels.tolist()))  # order of first appearance
    sizes = {u: int(np.sum(labels == u)) for u in uniq}
    order = sorted(uniq, key=lambda u: (-sizes[u], uniq.index(u)))
    mapping = {u: i + 1 for i, u in enumerate(order)}
    return np.array([mapping[u] for u in labels.tolist()], dtype=np.int64)


def align_labels(labels, reference) -> np.ndarray:
    """Rename the clusters of ``labels`` to best match ``reference`` (Hungarian on overlaps)."""
    labels = np.asarray(labels)
    reference = np.asarray(reference)
    a = np.unique(labels)
    b = np.unique(reference)
    overlap = np.array([[np.sum((labels == i) & (reference == j)) for j in b] for i in a])
    rows, cols = linear_sum_assignment(-overlap)
    mapping = {a[r]: b[c] for r, c in zip(rows, cols)}
    spare = iter(sorted(set(range(1, len(a) + len(b) + 1)) - set(b.tolist())))
    for i in a:
        if i not in mapping:
            mapping[i] = next(spare)
    return np.array([mapping[v] for v in labels.tolist()], dtype=np.int64)


def scores(X: np.ndarray, labels) -> dict:
    """Silhouette, Calinski-Harabasz and Davies-Bouldin of a partition of ``X`` (n, m).

    Undefined when the partition has fewer than 2 or more than n-1 clusters:
    then the values are None.
    """
    labels = np.asarray(labels)
    k = len(np.unique(labels))
    if k < 2 or k > X.shape[0] - 1:
        return {"silhouette": None, "calinski_harabasz": None, "davies_bouldin": None}
    return {
        "silhouette": float(silhouette_score(X, labels, metric="euclidean")),
        "calinski_harabasz": float(calinski_harabasz_score(X, labels)),
        "davies_bouldin": float(davies_bouldin_score(X, labels)),
    }


def kmeans_once(X: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, float]:
    """One K-means run (pinned parameters, see module doc). Returns (labels 0..k-1, inertia)."""
    km = KMeans(n_clusters=k, init="k-means++", n_init=1, max_iter=300, tol=1e-4,
                algorithm="lloyd", random_state=seed)
    with one_thread():
        km.fit(X)
    return km.labels_.astype(np.int64), float(km.inertia_)


def kmeans_runs(X: np.ndarray, k: int, n_runs: int = 100, seed: int = 0) -> list[np.ndarray]:
    """Labels (canonical, 1..K) of ``n_runs`` K-means runs with seeds seed..seed+n_runs-1."""
    return [canonical_labels(kmeans_once(X, k, seed + r)[0]) for r in range(n_runs)]


def most_frequent(partitions: list[np.ndarray]) -> tuple[np.ndarray, int]:
    """The most frequent partition (compared up to label permutation) and its count.

    Partitions must already be canonical (see :func:`canonical_labels`); ties
    go to the partition seen first.
    """
    keys = [tuple(p.tolist()) for p in partitions]
    counts = Counter(keys)
    best = max(counts.values())
    for key in keys:
        if counts[key] == best:
            return np.array(key, dtype=np.int64), best
    raise AnalysisError("no K-means runs")  # pragma: no cover


def inertia_curve(X: np.ndarray, kmax: int, n_runs: int = 100, seed: int = 0) -> list[float]:
    """I(K) for K = 1..kmax: the lowest K-means inertia over ``n_runs`` seeds."""
    out = []
    for k in range(1, kmax + 1):
        if k == 1:
            out.append(float(np.sum((X - X.mean(axis=0)) ** 2)))
            continue
        out.append(min(kmeans_once(X, k, seed + r)[1] for r in range(n_runs)))
    return out


def elbow(inertia: list[float]) -> int:
    """K at the largest |I(K-1) - 2 I(K) + I(K+1)|, K = 2..len(inertia)-1 (1-based K).

    Needs at least 3 inertia values (K = 1..3).
    """
    inertia = np.asarray(inertia, dtype=np.float64)
    if inertia.size < 3:
        raise AnalysisError("the elbow needs the inertia for at least K = 1, 2, 3 (4 patients or more)")
    d2 = inertia[:-2] - 2.0 * inertia[1:-1] + inertia[2:]   # d2[j] is at K = j + 2
    return int(np.argmax(np.abs(d2))) + 2


def agglomerative(X: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Average-linkage clustering of ``X`` (n, m) into ``k`` clusters.

    Returns ``(labels (canonical 1..K), linkage matrix Z (n-1, 4), cut_height)``:
    the dendrogram cut height is the midpoint between the merge heights
    Z[n-k-1, 2] and Z[n-k, 2] (the (n-k)-th and (n-k+1)-th merges), i.e. a
    horizontal line at that height crosses exactly k branches; for k = 1 it
    lies 5% above the top merge.
    """
    n = X.shape[0]
    Z = linkage(pdist(X, metric="euclidean"), method="average")
    labels = canonical_labels(fcluster(Z, t=k, criterion="maxclust"))
    h = Z[:, 2]
    if k <= 1:
        cut = float(h[-1] * 1.05)
    elif k >= n:
        cut = float(h[0] / 2)
    else:
        cut = float((h[n - k - 1] + h[n - k]) / 2)
    return labels, Z, cut


def medoids(D: np.ndarray, labels) -> dict[int, int]:
    """Index of each cluster's medoid in the elastic matrix ``D``: the member with the
    smallest sum of distances to the other members (ties: smallest index)."""
    labels = np.asarray(labels)
    out = {}
    for c in sorted(np.unique(labels).tolist()):
        idx = np.flatnonzero(labels == c)
        s = D[np.ix_(idx, idx)].sum(axis=1)
        out[int(c)] = int(idx[int(np.argmin(s))])
    return out


def agreement(partitions: list[np.ndarray], reference) -> tuple[list[float], list[float]]:
    """ARI and NMI (arithmetic normalisation) of each partition against ``reference``."""
    ari = [float(adjusted_rand_score(reference, p)) for p in partitions]
    nmi = [float(normalized_mutual_info_score(reference, p, average_method="arithmetic"))
           for p in partitions]
    return ari, nmi


def summary(values) -> dict:
    """``{mean, median, lo, hi}``: mean, median and the 2.5 and 97.5 percentiles (NumPy linear)
    of ``values``. The mean may lie outside [lo, hi] when a few runs are outliers; the median
    never does."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "median": None, "lo": None, "hi": None}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "lo": float(np.percentile(v, 2.5)),
            "hi": float(np.percentile(v, 97.5))}
