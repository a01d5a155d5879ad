"""``analyse``: the published cohort pipeline over one elastic distance matrix (docs/METHOD.md §6)."""
from __future__ import annotations

import numpy as np

from . import choose_k as ck
from . import clustering as cl
from .errors import AnalysisError
from .mds import mds

#: K-means runs per K used for the elbow's inertia curve (the lowest inertia is kept).
INERTIA_RUNS = 10


def validate_matrix(D, ids) -> tuple[np.ndarray, list[str]]:
    """Check a cohort distance matrix. ``D``: (n, n) float, symmetric, >= 0, zero diagonal
    (the diagonal is set to 0 if it is numerically tiny). Returns ``(D float64, ids as str)``."""
    ids = [str(i) for i in ids]
    try:
        D = np.array(D, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise AnalysisError(f"the distance matrix is not numeric: {exc}") from None
    n = len(ids)
    if D.ndim != 2 or D.shape[0] != D.shape[1]:
        raise AnalysisError(f"the distance matrix must be square, got shape {D.shape}")
    if D.shape[0] != n:
        raise AnalysisError(f"the distance matrix is {D.shape[0]}×{D.shape[0]} but {n} patient IDs were given")
    if len(set(ids)) != n:
        raise AnalysisError("patient IDs must be unique")
    if n < 3:
        raise AnalysisError(f"clustering needs at least 3 patients with distances, the cohort has {n}; "
                            "add patients and run `laa-studio distances DIR`")
    bad = ~np.isfinite(D)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise AnalysisError(f"the distance matrix has {int(bad.sum())} missing or infinite entries "
                            f"(first: {ids[i]} vs {ids[j]}); run `laa-studio distances DIR` to compute the missing pairs")
    if (D < 0).any():
        i, j = np.argwhere(D < 0)[0]
        raise AnalysisError(f"the distance matrix has negative entries (first: {ids[i]} vs {ids[j]} = {D[i, j]:g})")
    scale = max(float(np.max(D)), 1e-300)
    asym = np.abs(D - D.T)
    if asym.max() > 1e-8 * scale:
        i, j = np.unravel_index(int(np.argmax(asym)), asym.shape)
        raise AnalysisError(f"the distance matrix is not symmetric ({ids[i]}→{ids[j]} = {D[i, j]:g}, "
                            f"{ids[j]}→{ids[i]} = {D[j, i]:g}); use the symmetrised matrix (mean of both directions)")
    if np.abs(np.diag(D)).max() > 1e-8 * scale:
        raise AnalysisError("the distance matrix has a non-zero diagonal (a patient's distance to itself must be 0)")
    D = (D + D.T) / 2
    np.fill_diagonal(D, 0.0)
    return D, ids


def n_distinct(D: np.ndarray) -> int:
    """Number of distinct shapes: patients at distance 0 from each other count once."""
    from scipy.sparse.csgraph import connected_components

    tol = 1e-12 * max(float(D.max()), 1e-300)
    return int(connected_components(D <= tol, directed=False)[0])


def _choose_k(k, n: int, kmax: int, rules: dict, distinct: int) -> tuple[int, str, list[str]]:
    """``(K, how it was chosen, warnings)``. ``k``: "auto" (the default rule), a rule name
    (:data:`choose_k.RULES`) or an integer. A K that no rule chose is :data:`choose_k.NO_RULE`
    (the result's ``k_note`` says why)."""
    if isinstance(k, str):
        rule = ck.DEFAULT_RULE if k == "auto" else k
        if rule not in ck.RULES:
            raise AnalysisError(f"k must be 'auto', a rule ({', '.join(ck.RULES)}) or an integer, got {k!r}")
        choice = rules["choices"].get(rule)
        if choice is not None and choice >= 2:
            return int(choice), rule, []
        if choice == 1:
            fallback = rules["choices"].get(ck.DEFAULT_RULE) or 2
            return int(fallback), ck.DEFAULT_RULE, [
                f"the {ck.RULE_LABELS[rule]} finds no clear cluster structure (K = 1); "
                f"K = {fallback} is the {ck.RULE_LABELS[ck.DEFAULT_RULE]}'s choice"]
        return 2, ck.NO_RULE, []
    try:
        k_int = int(k)
    except (TypeError, ValueError):
        raise AnalysisError(f"k must be 'auto', a rule ({', '.join(ck.RULES)}) or an integer, got {k!r}") from None
    if k_int != k or not 2 <= k_int <= n - 1:
        raise AnalysisError(f"k={k} is out of range: with {n} patients choose K between 2 and {n - 1}")
    if k_int > distinct:
        raise AnalysisError(f"k={k} is more than the {distinct} distinct shapes of the cohort (patients at "
                            f"distance 0 count once); choose K <= {distinct}")
    return k_int, "user", []


def analyse(D, ids, k="auto", kmax: int = 8, n_runs: int = 100, seed: int = 0, m: int = 2) -> dict:
    """Cluster a cohort from its elastic distance matrix (MDS → K-means ×n_runs + agglomerative).

    ``D``: (n, n) symmetric elastic distances (the mean of both directions),
    ``ids``: n patient IDs. ``k``: "auto" (the default rule, the knee), a rule name
    ("knee", "elbow" = the paper's rule, "silhouette", "gap") or an integer in 2..n-1.
    Every rule's choice is returned in ``k_rules`` (see :func:`choose_k.choose_all`),
    the rule used in ``k_method`` ("user" for an integer).
    Returns a JSON-safe dict (keys listed in docs/CONTRACTS.md, "Analysis"):
    ``labels`` are the most frequent K-means partition (1..K), ``kmeans``
    scores are the mean and 95% interval (percentiles 2.5–97.5) over the runs,
    ``agglomerative`` labels are renamed to match the K-means clusters best.
    Deterministic for a given seed.
    """
    D, ids = validate_matrix(D, ids)
    n = len(ids)
    if not isinstance(n_runs, (int, np.integer)) or n_runs < 1:
        raise AnalysisError(f"n_runs must be a positive integer, got {n_runs!r}")
    if not isinstance(kmax, (int, np.integer)) or kmax < 2:
        raise AnalysisError(f"kmax must be an integer >= 2, got {kmax!r}")
    distinct = n_distinct(D)
    if distinct < 2:
        raise AnalysisError(f"all {n} LAAs are at distance 0 from each other (identical shapes?): there is "
                            "nothing to cluster; check the meshes and the distances")
    X, stress = mds(D, m=min(m, n - 1))

    kmax_eff = min(kmax, n - 1, distinct)
    inertia = cl.inertia_curve(X, kmax_eff, n_runs=min(n_runs, INERTIA_RUNS), seed=seed)
    rules = ck.choose_all(X, inertia, n_runs=min(n_runs, INERTIA_RUNS), seed=seed)
    k, k_method, warnings = _choose_k(k, n, kmax, rules, distinct)

    runs = cl.kmeans_runs(X, k, n_runs=n_runs, seed=seed)
    labels, count = cl.most_frequent(runs)
    cache: dict = {}
    run_scores = []
    for p in runs:
        key = tuple(p.tolist())
        if key not in cache:
            cache[key] = cl.scores(X, p)
        run_scores.append(cache[key])
    kmeans = {name: cl.summary(s[name] for s in run_scores)
              for name in ("silhouette", "calinski_harabasz", "davies_bouldin")}
    kmeans["n_runs"] = int(n_runs)
    kmeans["modal_count"] = int(count)

    agg_labels, Z, cut = cl.agglomerative(X, k)
    agg_labels = cl.align_labels(agg_labels, labels)
    agg = cl.scores(X, agg_labels)
    agg["labels"] = {i: int(c) for i, c in zip(ids, agg_labels)}
    ari, nmi = cl.agreement(runs, agg_labels)

    med = cl.medoids(D, labels)
    return {
        "n": n,
        "ids": list(ids),
        "k": int(k),
        "k_method": k_method,
        "k_note": f"{n} patients, {distinct} distinct shapes" if k_method == ck.NO_RULE else "",
        "kmax": int(kmax_eff),
        "k_rules": rules,
        "warnings": warnings,
        "seed": int(seed),
        "m": int(X.shape[1]),
        "labels": {i: int(c) for i, c in zip(ids, labels)},
        "kmeans": kmeans,
        "agglomerative": agg,
        "ari": cl.summary(ari),
        "nmi": cl.summary(nmi),
        "inertia": [float(v) for v in inertia],
        "mds": {i: [float(v) for v in x] for i, x in zip(ids, X)},
        "stress": float(stress),
        "stress_kind": "kruskal_stress_1",
        "medoids": {str(c): ids[j] for c, j in med.items()},
        "dendrogram": {"linkage": Z.tolist(), "cut_height": float(cut)},
    }


def use_method(result: dict, D, method: str = "kmeans") -> dict:
    """The ``analyse`` result with the cluster labels of ``method`` as its ``labels``.

    ``method``: "kmeans" (the default labels, unchanged) or "agglomerative"
    (the average-linkage labels become ``labels`` and the medoids are those of
    the agglomerative clusters; the K-means labels are kept in ``kmeans_labels``; a result it
    was already applied to is returned as it is).
    ``D``: the elastic matrix (n, n) in the order of ``result["ids"]``.
    """
    out = dict(result)
    out["method"] = method
    if method == "kmeans":
        return out
    if method == "agglomerative" and "kmeans_labels" in result:
        return out                      # already applied: the labels are the agglomerative ones
    if method != "agglomerative":
        raise AnalysisError(f"unknown clustering method {method!r}; use 'kmeans' or 'agglomerative'")
    D, ids = validate_matrix(D, result["ids"])
    out["kmeans_labels"] = dict(result["labels"])
    out["labels"] = dict(result["agglomerative"]["labels"])
    lab = np.array([out["labels"][i] for i in ids])
    out["medoids"] = {str(c): ids[j] for c, j in cl.medoids(D, lab).items()}
    return out
