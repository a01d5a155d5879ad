"""How stable a clustering is: bootstrap and leave-one-out, per patient and per cluster.

Each resample (a bootstrap sample of the patients drawn with replacement, or
the cohort with one patient left out) is clustered again by the same steps as
:func:`laa_core.analysis.analyse`: metric MDS of the resampled elastic matrix
into R^m, then K-means with the same K (the lowest-inertia partition of
``n_init`` seeded runs) or average-linkage agglomerative clustering. The new
partition of the patients present is compared with the original one:

* **per-patient stability**: the Jaccard index of the patient's cluster-mates
  (the other patients present in its cluster) before and after,
  |A ∩ B| / |A ∪ B| (1 when both are empty), averaged over the resamples that
  contain the patient: "how often it stays with the same cluster-mates";
* **per-cluster stability** (Hennig 2007, ``fpc::clusterboot``): the Jaccard
  index of the original cluster (restricted to the patients present) with the
  most similar new cluster, averaged over the resamples. Hennig's reading:
  below 0.5 the cluster "dissolves", 0.6–0.75 a pattern, above 0.85 highly
  stable.

:func:`reliability` turns a result (and its stability) into explicit warnings
(small cohort, low silhouette, unstable patients or clusters, K rules that
disagree) and says whether confident numbers may be shown at all.
"""
from __future__ import annotations

import numpy as np

from . import clustering as cl
from .errors import AnalysisError
from .mds import mds

#: Below this many patients, confidences and stabilities are replaced by a warning.
MIN_PATIENTS = 10
#: Mean silhouette below this: "no substantial structure" (Kaufman & Rousseeuw 1990).
LOW_SILHOUETTE = 0.25
#: Per-patient stability below this: the patient is listed as unstable.
UNSTABLE_PATIENT = 0.6
#: Per-cluster Jaccard below this: the cluster is listed as unstable (Hennig: 0.5 dissolves).
UNSTABLE_CLUSTER = 0.6


def recluster(D: np.ndarray, k: int, m: int = 2, method: str = "kmeans", n_init: int = 10,
              seed: int = 0) -> np.ndarray:
    """Labels (canonical 1..k) of the cohort ``D`` (n, n) clustered afresh: MDS into R^m, then
    the best of ``n_init`` K-means runs or average-linkage agglomerative clustering."""
    n = D.shape[0]
    X, _ = mds(D, m=min(m, n - 1))
    if method == "agglomerative":
        return cl.agglomerative(X, k)[0]
    runs = [cl.kmeans_once(X, k, seed + r) for r in range(n_init)]
    return cl.canonical_labels(min(runs, key=lambda t: t[1])[0])


def _mates_jaccard(lab0: np.ndarray, lab1: np.ndarray) -> np.ndarray:
    """Per point: Jaccard of its cluster-mates under lab0 and lab1 (same points, same order)."""
    same0 = lab0[:, None] == lab0[None, :]
    same1 = lab1[:, None] == lab1[None, :]
    np.fill_diagonal(same0, False)
    np.fill_diagonal(same1, False)
    inter = np.sum(same0 & same1, axis=1)
    union = np.sum(same0 | same1, axis=1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def _cluster_jaccard(lab0: np.ndarray, lab1: np.ndarray) -> dict[int, float]:
    """Per original cluster: Jaccard with its most similar new cluster (same points)."""
    out = {}
    for c in np.unique(lab0):
        a = lab0 == c
        out[int(c)] = max(float(np.sum(a & (lab1 == d)) / np.sum(a | (lab1 == d))) for d in np.unique(lab1))
    return out


def _accumulate(ids, labels, subsets, D, k, m, method, seed):
    n = len(ids)
    p_sum, p_cnt = np.zeros(n), np.zeros(n)
    c_sum: dict[int, float] = {}
    c_cnt: dict[int, int] = {}
    for r, idx in enumerate(subsets):
        uniq = np.unique(idx)
        if len(uniq) <= k:                      # too few distinct patients left to cut into K
            continue
        new = recluster(D[np.ix_(idx, idx)], k, m=m, method=method, seed=seed + 7919 * r)
        first = {int(j): t for t, j in reversed(list(enumerate(idx)))}   # one row per patient
        rows = np.array([first[int(j)] for j in uniq])
        lab0, lab1 = labels[uniq], new[rows]
        p_sum[uniq] += _mates_jaccard(lab0, lab1)
        p_cnt[uniq] += 1
        for c, v in _cluster_jaccard(lab0, lab1).items():
            c_sum[c] = c_sum.get(c, 0.0) + v
            c_cnt[c] = c_cnt.get(c, 0) + 1
    patients = {ids[i]: (float(p_sum[i] / p_cnt[i]) if p_cnt[i] else None) for i in range(n)}
    clusters = {str(c): float(c_sum[c] / c_cnt[c]) for c in sorted(c_sum)}
    return {"patients": patients, "clusters": clusters, "n_resamples": int(len(subsets))}


def stability(D, result: dict, n_boot: int = 100, loo: bool = True, seed: int = 0,
              method: str | None = None) -> dict:
    """Bootstrap (``n_boot`` resamples, 0 to skip) and leave-one-out stability of ``result``'s
    partition (an :func:`analyse` dict, possibly from :func:`use_method`) on its elastic matrix
    ``D`` (n, n) in the order of ``result["ids"]``.

    Returns ``{"method", "k", "m", "bootstrap": {"patients": {id: s}, "clusters": {c: J},
    "n_resamples"}, "loo": {...} or None, "patient": {id: s}, "cluster": {c: J}}`` where
    ``patient``/``cluster`` are the bootstrap values (leave-one-out when ``n_boot`` is 0).
    Deterministic for a given seed.
    """
    from .pipeline import validate_matrix

    ids = list(result["ids"])
    D, ids = validate_matrix(D, ids)
    n = len(ids)
    k = int(result["k"])
    m = int(result.get("m", 2))
    method = method or result.get("method", "kmeans")
    if method not in ("kmeans", "agglomerative"):
        raise AnalysisError(f"unknown clustering method {method!r}; use 'kmeans' or 'agglomerative'")
    if not isinstance(n_boot, (int, np.integer)) or n_boot < 0:
        raise AnalysisError(f"the number of bootstrap resamples must be 0 or more, got {n_boot!r}")
    labels = np.array([int(result["labels"][i]) for i in ids])
    rng = np.random.default_rng(seed)
    boot = [rng.integers(0, n, n) for _ in range(int(n_boot))]
    out = {"method": method, "k": k, "m": m, "bootstrap": None, "loo": None}
    if boot:
        out["bootstrap"] = _accumulate(ids, labels, boot, D, k, m, method, seed)
    if loo:
        subsets = [np.delete(np.arange(n), i) for i in range(n)]
        out["loo"] = _accumulate(ids, labels, subsets, D, k, m, method, seed)
    main = out["bootstrap"] or out["loo"] or {"patients": {}, "clusters": {}}
    out["patient"], out["cluster"] = main["patients"], main["clusters"]
    return out


def silhouette_of(result: dict) -> float | None:
    """Mean silhouette of the partition the result shows (agglomerative or K-means)."""
    if result.get("method") == "agglomerative":
        return result.get("agglomerative", {}).get("silhouette")
    return (result.get("kmeans", {}).get("silhouette") or {}).get("mean")


def reliability(result: dict, stab: dict | None = None) -> dict:
    """Warnings a reader must see, and whether confident per-patient numbers may be shown.

    Returns ``{"confident": bool, "warnings": [sentence], "unstable_patients": [id],
    "unstable_clusters": [c]}``. Not confident when the cohort has fewer than
    :data:`MIN_PATIENTS` patients or the mean silhouette is below :data:`LOW_SILHOUETTE`.
    """
    n = int(result.get("n", len(result.get("labels", {}))))
    warnings, confident = [], True
    if n < MIN_PATIENTS:
        confident = False
        warnings.append(f"Small cohort: {n} patients. Clusters, confidences and stabilities of fewer than "
                        f"{MIN_PATIENTS} patients are not reliable; they are not shown as numbers.")
    sil = silhouette_of(result)
    if sil is not None and sil < LOW_SILHOUETTE:
        confident = False
        warnings.append(f"Low silhouette ({sil:.2f} < {LOW_SILHOUETTE}): the clusters are not well separated "
                        "(no substantial structure); read them as a rough grouping only.")
    disagreement = (result.get("k_rules") or {}).get("disagreement")
    if disagreement:
        warnings.append(disagreement)
    warnings += list(result.get("warnings") or [])
    bad_p, bad_c = [], []
    if stab:
        bad_p = sorted(i for i, v in stab.get("patient", {}).items() if v is not None and v < UNSTABLE_PATIENT)
        bad_c = sorted((c for c, v in stab.get("cluster", {}).items() if v < UNSTABLE_CLUSTER), key=int)
        if bad_c:
            warnings.append(f"Unstable clusters (bootstrap Jaccard below {UNSTABLE_CLUSTER}): "
                            + ", ".join(f"cluster {c} ({stab['cluster'][c]:.2f})" for c in bad_c) + ".")
        if bad_p:
            warnings.append(f"{len(bad_p)} of {n} patients change cluster-mates often (stability below "
                            f"{UNSTABLE_PATIENT}): {', '.join(bad_p[:12])}{' …' if len(bad_p) > 12 else ''}.")
    return {"confident": confident, "warnings": warnings, "unstable_patients": bad_p,
            "unstable_clusters": bad_c}
