"""Clinical covariates per shape cluster: summaries, tests of association, an adjusted logistic model.

All statistics come from scipy and statsmodels:

- yes/no and category fields: counts and percentages per cluster; a clusters × levels contingency
  table tested with Fisher's exact test (``scipy.stats.fisher_exact``: exact for 2×2 tables; for
  larger tables its p-value is a Monte Carlo estimate over random tables with the observed
  margins, seeded, so a result is reproducible). When every expected count of a larger table is at
  least :data:`CHI2_MIN_EXPECTED`, the chi-square test of independence is used instead
  (``scipy.stats.chi2_contingency``) and a note says so. Effect size: Cramér's V
  (``scipy.stats.contingency.association``; 0 = none, 1 = complete); the odds ratio too for 2×2.
- number fields (and the shape measurements): median and interquartile range (25th to 75th
  percentile, ``numpy.percentile``) per cluster; Kruskal–Wallis test across clusters
  (``scipy.stats.kruskal``) with the effect size epsilon² = H / (n - 1) (Tomczak & Tomczak 2014;
  0 = none, 1 = the clusters' ranks do not overlap). The shape measurements are summarised, not
  tested: the clusters were formed from the shapes.
- prior stroke/TIA on cluster adjusted for CHA2DS2-VASc: logistic regression
  (``statsmodels`` ``Logit``), odds ratios against the largest cluster with 95% confidence
  intervals, and a Wald test of all cluster terms together. Fitted only when the rarer outcome
  has at least :data:`EVENTS_PER_TERM` patients per model term (Peduzzi et al. 1996) and every
  cluster has patients with and without the outcome; otherwise refused with the reason.

p-values are not corrected for the number of fields tested.

Inputs are plain dicts (no store needed): ``labels`` ``{patient ID: cluster}``, ``values``
``{patient ID: {field name: value}}`` (:func:`laa_core.cohort.covariates.table`), ``fields`` the
:class:`laa_core.cohort.covariates.Field` list. :func:`project_covariates` gathers them from a
project. The result is a JSON-able dict (see :func:`cluster_covariates`).
"""
from __future__ import annotations

import warnings

import numpy as np

#: A table larger than 2×2 is tested with the chi-square test when every expected count is at least this.
CHI2_MIN_EXPECTED = 5.0
#: Random tables of the Monte Carlo p-value of Fisher's exact test for tables larger than 2×2.
FISHER_RESAMPLES = 20_000
#: The logistic model needs this many patients of the rarer outcome per model term (Peduzzi 1996).
EVENTS_PER_TERM = 10
OUTCOME = "prior_stroke_tia"
ADJUST_FOR = "cha2ds2_vasc"

P_VALUE_SENTENCE = (
    "A p-value is the probability of differences between the clusters at least as large as those "
    "seen if the field were in truth unrelated to the shape cluster; a small value (say below 0.05) "
    "suggests an association but does not prove one, a large value does not show there is none "
    "(small clusters have little power), and the p-values are not corrected for the number of "
    "fields tested.")


# ---------------------------------------------------------------- summaries
def _number_summary(vals: list[float]) -> dict:
    if not vals:
        return {"n": 0, "median": None, "q1": None, "q3": None}
    q1, med, q3 = np.percentile(np.asarray(vals, dtype=float), [25, 50, 75])
    return {"n": len(vals), "median": float(med), "q1": float(q1), "q3": float(q3)}


def _levels(field) -> list:
    return [True, False] if field.kind == "yesno" else list(field.categories)


def _level_name(level) -> str:
    return ("yes" if level else "no") if isinstance(level, bool) else str(level)


def _count_summary(vals: list, levels: list) -> dict:
    n = len(vals)
    counts = {_level_name(lv): sum(1 for v in vals if v == lv) for lv in levels}
    pct = {k: (100.0 * c / n if n else None) for k, c in counts.items()}
    return {"n": n, "counts": counts, "percent": pct}


# ---------------------------------------------------------------- tests
def contingency_test(table, seed: int = 0) -> dict:
    """Test of independence of a (clusters × levels) table of counts (rows/columns of zeros dropped).

    Returns ``{"test", "p", "effect_name", "effect", "odds_ratio" (2×2 only), "note", "n",
    "table"}``, or ``{"test": None, "reason": ...}`` when there is nothing to test.
    """
    from scipy import stats
    from scipy.stats.contingency import association, expected_freq

    t = np.asarray(table, dtype=np.int64)
    t = t[t.sum(axis=1) > 0][:, t.sum(axis=0) > 0] if t.size else t
    n = int(t.sum())
    if n == 0:
        return {"test": None, "n": 0, "reason": "no clustered patient has this field recorded"}
    if t.ndim != 2 or t.shape[0] < 2:
        return {"test": None, "n": n, "reason": "fewer than two clusters have data"}
    if t.shape[1] < 2:
        return {"test": None, "n": n, "reason": "every patient with data has the same value"}
    cramer = float(association(t, method="cramer"))
    out = {"n": n, "effect_name": "Cramér's V", "effect": cramer, "shape": list(t.shape)}
    if t.shape == (2, 2):
        res = stats.fisher_exact(t)
        return {**out, "test": "Fisher's exact test", "p": float(res.pvalue),
                "odds_ratio": float(res.statistic), "method": "exact", "note": "exact (2×2 table)"}
    expected = expected_freq(t)
    if expected.min() >= CHI2_MIN_EXPECTED:
        chi2, p, dof, _ = stats.chi2_contingency(t, correction=False)
        return {**out, "test": "chi-square test", "p": float(p), "statistic": float(chi2), "dof": int(dof),
                "method": "chi2",
                "note": f"chi-square instead of Fisher's exact test: every expected count is at least "
                        f"{CHI2_MIN_EXPECTED:g} (smallest {expected.min():.1f})"}
    res = stats.fisher_exact(t, method=stats.MonteCarloMethod(n_resamples=FISHER_RESAMPLES,
                                                              rng=np.random.default_rng(seed)))
    p = float(np.ravel(res.pvalue)[0])  # scipy returns some of these p-values as a (1,) array
    return {**out, "test": "Fisher's exact test", "p": p, "method": "monte_carlo",
            "resamples": FISHER_RESAMPLES, "seed": seed,
            "note": f"{t.shape[0]}×{t.shape[1]} table: p estimated from {FISHER_RESAMPLES:,} random tables "
                    f"with the observed margins (seed {seed})"}


def kruskal_test(groups: list[list[float]]) -> dict:
    """Kruskal–Wallis test across groups of numbers (empty groups dropped).

    Returns ``{"test", "p", "statistic" (H), "effect_name", "effect" (epsilon²), "n"}`` or
    ``{"test": None, "reason"}``.
    """
    from scipy import stats

    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    n = int(sum(len(g) for g in groups))
    if n == 0:
        return {"test": None, "n": 0, "reason": "no clustered patient has this field recorded"}
    if len(groups) < 2:
        return {"test": None, "n": n, "reason": "fewer than two clusters have data"}
    if len(np.unique(np.concatenate(groups))) < 2:
        return {"test": None, "n": n, "reason": "every patient with data has the same value"}
    h, p = stats.kruskal(*groups)
    return {"test": "Kruskal–Wallis test", "p": float(p), "statistic": float(h), "n": n,
            "effect_name": "epsilon²", "effect": float(min(max(h / (n - 1), 0.0), 1.0))}


# ---------------------------------------------------------------- logistic model
def logistic_model(labels: dict, values: dict, outcome: str = OUTCOME, adjust: str = ADJUST_FOR) -> dict:
    """Logistic regression of ``outcome`` (yes/no) on cluster, adjusted for ``adjust`` (a number).

    Uses the patients with both fields. Returns ``{"fitted": True, "n", "events", "reference",
    "terms": [{"term", "odds_ratio", "ci_low", "ci_high", "p"}], "cluster_p", "cluster_test"}`` or
    ``{"fitted": False, "reason": sentence, "n", "events"}``.
    """
    rows = [(int(labels[pid]), bool(v[outcome]), float(v[adjust])) for pid, v in values.items()
            if pid in labels and v.get(outcome) is not None and v.get(adjust) is not None]
    n = len(rows)
    events = sum(1 for _, y, _ in rows if y)
    base = {"fitted": False, "n": n, "events": events, "outcome": outcome, "adjusted_for": adjust}
    if n == 0:
        return {**base, "reason": f"no patient has both {outcome} and {adjust} recorded"}
    clusters = sorted({c for c, _, _ in rows})
    if len(clusters) < 2:
        return {**base, "reason": "the patients with both fields are all in one cluster"}
    n_terms = len(clusters)                      # (K - 1) cluster terms + the adjustment
    rarer = min(events, n - events)
    need = EVENTS_PER_TERM * n_terms
    if rarer < need:
        which = "had a prior stroke/TIA" if events <= n - events else "had none"
        return {**base, "reason": f"too few patients for a model with {n_terms} terms: {rarer} of the {n} "
                                  f"patients with both fields {which} (the rarer outcome); at least {need} are "
                                  f"needed ({EVENTS_PER_TERM} per term, Peduzzi et al. 1996)"}
    for c in clusters:
        ys = {y for cc, y, _ in rows if cc == c}
        if len(ys) < 2:
            return {**base, "reason": f"in cluster {c} every patient {'has' if True in ys else 'has no'} prior "
                                      "stroke/TIA, so its odds ratio cannot be estimated (separation)"}
    import statsmodels.api as sm  # only here: most cohorts are refused above, and it loads pandas
    from statsmodels.tools.sm_exceptions import ConvergenceWarning, PerfectSeparationError, PerfectSeparationWarning

    sizes = {c: sum(1 for cc, _, _ in rows if cc == c) for c in clusters}
    ref = max(clusters, key=lambda c: (sizes[c], -c))
    others = [c for c in clusters if c != ref]
    y = np.array([float(yy) for _, yy, _ in rows])
    X = np.column_stack([np.ones(n)] + [[float(cc == c) for cc, _, _ in rows] for c in others]
                        + [[x for _, _, x in rows]])
    names = ["const"] + [f"cluster {c}" for c in others] + [adjust]
    with warnings.catch_warnings():
        warnings.simplefilter("error", PerfectSeparationWarning)
        warnings.simplefilter("error", ConvergenceWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            res = sm.Logit(y, X).fit(disp=0, maxiter=200)
        except (PerfectSeparationError, PerfectSeparationWarning):
            return {**base, "reason": "the outcome is perfectly predicted by the model (separation); "
                                      "odds ratios cannot be estimated"}
        except (ConvergenceWarning, np.linalg.LinAlgError) as exc:
            return {**base, "reason": f"the logistic fit did not converge ({type(exc).__name__})"}
    if not res.mle_retvals.get("converged", False):
        return {**base, "reason": "the logistic fit did not converge"}
    ci = np.asarray(res.conf_int(0.05))
    terms = [{"term": names[i], "odds_ratio": float(np.exp(res.params[i])), "ci_low": float(np.exp(ci[i, 0])),
              "ci_high": float(np.exp(ci[i, 1])), "p": float(res.pvalues[i])} for i in range(1, len(names))]
    R = np.zeros((len(others), len(names)))
    R[np.arange(len(others)), 1 + np.arange(len(others))] = 1.0
    wald = res.wald_test(R, scalar=True)
    return {**base, "fitted": True, "reference": ref, "terms": terms, "cluster_p": float(wald.pvalue),
            "cluster_test": f"Wald test of the {len(others)} cluster term{'s' if len(others) > 1 else ''}",
            "sizes": {str(c): sizes[c] for c in clusters}}


# ---------------------------------------------------------------- everything
def cluster_covariates(labels: dict, values: dict, fields, measurements: dict | None = None,
                       measurement_fields=(), seed: int = 0) -> dict:
    """Per-cluster summaries and tests of every covariate field.

    ``labels``: ``{patient ID: cluster int}`` (the clustered patients; others are ignored).
    ``measurements``: ``{patient ID: {key: value}}`` and ``measurement_fields``
    ``[(label, key, unit)]``: shape measurements summarised alongside (not tested).

    Returns ``{"clusters": [int], "sizes": {cluster: members}, "n_patients",
    "fields": [{"name", "label", "kind", "unit", "n_with_data", "per_cluster": {cluster: summary},
    "levels", "test": {...}}], "measurements": [...], "logistic": {...}, "p_value_sentence"}``.
    Cluster keys are strings in the JSON sense (``"0"``, ``"1"``, ...).
    """
    labels = {str(k): int(v) for k, v in labels.items()}
    clusters = sorted(set(labels.values()))
    members = {c: [pid for pid, lab in labels.items() if lab == c] for c in clusters}
    out_fields = []
    for f in fields:
        per_cluster, groups = {}, []
        for c in clusters:
            vals = [values.get(pid, {}).get(f.name) for pid in members[c]]
            vals = [v for v in vals if v is not None]
            groups.append(vals)
            if f.kind == "number":
                per_cluster[str(c)] = _number_summary(vals)
            else:
                per_cluster[str(c)] = _count_summary(vals, _levels(f))
        n_data = sum(len(g) for g in groups)
        entry = {"name": f.name, "label": f.label, "kind": f.kind, "unit": f.unit, "n_with_data": n_data,
                 "per_cluster": per_cluster, "levels": [_level_name(lv) for lv in _levels(f)]}
        if f.kind == "number":
            entry["all"] = _number_summary([v for g in groups for v in g])
            entry["test"] = kruskal_test(groups)
        else:
            entry["all"] = _count_summary([v for g in groups for v in g], _levels(f))
            table = [[sum(1 for v in g if v == lv) for lv in _levels(f)] for g in groups]
            entry["test"] = contingency_test(table, seed=seed)
        out_fields.append(entry)
    meas = []
    for label, key, unit in measurement_fields:
        per_cluster = {}
        for c in clusters:
            vals = [(measurements or {}).get(pid, {}).get(key) for pid in members[c]]
            per_cluster[str(c)] = _number_summary([float(v) for v in vals if v is not None])
        all_vals = [float(v) for pid in labels if (v := (measurements or {}).get(pid, {}).get(key)) is not None]
        meas.append({"name": key, "label": label, "unit": unit, "per_cluster": per_cluster,
                     "all": _number_summary(all_vals),
                     "n_with_data": sum(s["n"] for s in per_cluster.values())})
    names = {f.name for f in fields}
    logistic = (logistic_model(labels, values) if {OUTCOME, ADJUST_FOR} <= names
                else {"fitted": False, "reason": f"the project has no {OUTCOME} or {ADJUST_FOR} field"})
    return {"clusters": clusters, "sizes": {str(c): len(members[c]) for c in clusters},
            "n_patients": len(labels), "fields": out_fields, "measurements": meas, "logistic": logistic,
            "p_value_sentence": P_VALUE_SENTENCE}


def project_covariates(project, run: dict | None = None, seed: int = 0) -> dict:
    """:func:`cluster_covariates` of a project's clustering run (default: the latest).

    Raises :class:`laa_core.analysis.errors.MissingStepError` when the project has no clustering.
    """
    from laa_core.cohort import covariates as cov
    from laa_core.measurements import MEASUREMENTS

    from .errors import MissingStepError

    if run is None:
        run = project.latest_clustering()
    if not run:
        raise MissingStepError(f"the project at {project.root} has no clustering yet; run "
                               f"`laa-studio cluster {project.root}` first")
    labels = {str(k): int(v) for k, v in run["labels"].items()}
    values = cov.table(project, list(labels))
    measurements = {pid: (project.get_measurements(pid) or {}) for pid in labels}
    result = cluster_covariates(labels, values, cov.fields(project), measurements,
                                [(label, key, unit) for label, key, unit, _ in MEASUREMENTS], seed=seed)
    result["run_id"] = run.get("run_id")
    return result
