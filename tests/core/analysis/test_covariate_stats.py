"""Covariates per cluster: known associations must be found, absent ones must not; known values."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from laa_core.analysis import covariate_stats as cs
from laa_core.cohort.covariates import BUILTIN_FIELDS, make_field

FIELDS = {f.name: f for f in BUILTIN_FIELDS}


def _cohort(n_per=(20, 20, 20), seed=0, stroke=(0.1, 0.1, 0.1), age_shift=(0, 0, 0), chads=None):
    """Synthetic labels and covariates: stroke prevalence and age shift per cluster are the truth."""
    rng = np.random.default_rng(seed)
    labels, values = {}, {}
    for c, n in enumerate(n_per):
        k = int(round(stroke[c] * n))                       # exactly this many strokes per cluster
        s = rng.permutation([True] * k + [False] * (n - k))
        for i in range(n):
            pid = f"C{c}-{i:03d}"
            labels[pid] = c
            values[pid] = {"prior_stroke_tia": bool(s[i]), "age": float(70 + age_shift[c] + rng.normal(0, 5)),
                           "sex": ("female", "male")[int(rng.integers(2))],
                           "cha2ds2_vasc": float(rng.integers(0, 10) if chads is None else chads(c, rng))}
    return labels, values


def _field(result, name):
    return next(f for f in result["fields"] if f["name"] == name)


def test_tea_tasting_and_the_exact_rxc_p_value():
    t = cs.contingency_test([[3, 1], [1, 3]])             # Fisher's lady tasting tea: p = 17/35
    assert t["test"] == "Fisher's exact test" and t["p"] == pytest.approx(17 / 35)
    assert t["odds_ratio"] == pytest.approx(9.0) and t["effect"] == pytest.approx(0.5)   # |phi| = 0.5
    table = np.array([[1, 5], [3, 3], [5, 1]])             # small expected counts: Monte Carlo Fisher
    mc = cs.contingency_test(table)
    assert mc["test"] == "Fisher's exact test" and "random tables" in mc["note"]
    dist = stats.random_table(table.sum(1), table.sum(0))  # the exact p by enumerating every table
    p_obs = dist.pmf(table)
    exact = sum(dist.pmf(np.array([[a, 6 - a], [b, 6 - b], [9 - a - b, a + b - 3]]))
                for a, b in itertools.product(range(7), range(7))
                if 0 <= 9 - a - b <= 6 and dist.pmf(np.array([[a, 6 - a], [b, 6 - b], [9 - a - b, a + b - 3]])) <= p_obs * (1 + 1e-7))
    assert mc["p"] == pytest.approx(exact, abs=0.01)
    assert cs.contingency_test(table)["p"] == mc["p"]      # seeded: reproducible
    big = cs.contingency_test([[10, 20], [20, 10], [15, 15]])
    assert big["test"] == "chi-square test" and "expected count" in big["note"]
    assert big["p"] == pytest.approx(stats.chi2_contingency([[10, 20], [20, 10], [15, 15]])[1])
    tiny = cs.contingency_test([[1, 1, 0], [0, 0, 1]])        # scipy gives this p-value as an array
    assert isinstance(tiny["p"], float) and tiny["p"] == pytest.approx(1.0)
    assert cs.contingency_test([[4, 0], [6, 0]])["test"] is None                  # one value only
    assert "same value" in cs.contingency_test([[4, 0], [6, 0]])["reason"]
    assert "two clusters" in cs.contingency_test([[4, 3], [0, 0]])["reason"]


def test_a_strong_association_is_found():
    labels, values = _cohort(stroke=(0.05, 0.5, 0.9), age_shift=(0, 0, 12))
    r = cs.cluster_covariates(labels, values, BUILTIN_FIELDS)
    st = _field(r, "prior_stroke_tia")
    assert st["per_cluster"]["0"]["counts"]["yes"] == 1 and st["per_cluster"]["2"]["counts"]["yes"] == 18
    assert st["per_cluster"]["1"]["percent"]["yes"] == pytest.approx(50.0)
    assert st["test"]["p"] < 1e-6 and st["test"]["effect"] > 0.6 and st["n_with_data"] == 60
    age = _field(r, "age")
    assert age["test"]["test"] == "Kruskal–Wallis test" and age["test"]["p"] < 1e-4 and age["test"]["effect"] > 0.3
    ages2 = [values[p]["age"] for p in labels if labels[p] == 2]
    q1, med, q3 = np.percentile(ages2, [25, 50, 75])
    assert age["per_cluster"]["2"] == {"n": 20, "median": pytest.approx(med), "q1": pytest.approx(q1),
                                      "q3": pytest.approx(q3)}
    assert _field(r, "sex")["test"]["p"] > 0.01            # sex was drawn independently of the cluster


def test_no_association_is_not_found():
    labels, values = _cohort(stroke=(0.3, 0.3, 0.3))       # the same prevalence everywhere
    r = cs.cluster_covariates(labels, values, BUILTIN_FIELDS)
    assert _field(r, "prior_stroke_tia")["test"]["p"] > 0.99
    assert _field(r, "prior_stroke_tia")["test"]["effect"] == pytest.approx(0.0, abs=1e-9)
    assert _field(r, "age")["test"]["p"] > 0.05
    # calibration: over 200 null cohorts the 2×2 Fisher and Kruskal–Wallis tests reject at most ~5 %
    rng = np.random.default_rng(1)
    rejected_f = rejected_k = 0
    for _ in range(200):
        y = rng.random(40) < 0.3
        lab = rng.integers(0, 2, 40)
        table = [[int(np.sum(y & (lab == c))), int(np.sum(~y & (lab == c)))] for c in (0, 1)]
        rejected_f += cs.contingency_test(table)["p"] < 0.05
        x = rng.normal(size=40)
        rejected_k += cs.kruskal_test([x[lab == 0], x[lab == 1]])["p"] < 0.05
    assert rejected_f <= 16 and rejected_k <= 20


def test_missing_values_and_user_fields_are_counted():
    labels, values = _cohort(n_per=(6, 6))
    lvef = make_field("lvef", "number", lo=0, hi=100)
    rhythm = make_field("rhythm", "category", categories=["sinus", "AF"])
    for i, pid in enumerate(labels):
        if i % 3 == 0:
            values[pid]["lvef"] = 40.0 + i
        if i < 4:
            values[pid].pop("age")
    values["stranger"] = {"age": 20.0}                     # not clustered: ignored
    r = cs.cluster_covariates(labels, values, [FIELDS["age"], lvef, rhythm])
    assert _field(r, "age")["n_with_data"] == 8 and _field(r, "lvef")["n_with_data"] == 4
    assert _field(r, "rhythm")["n_with_data"] == 0 and _field(r, "rhythm")["test"]["test"] is None
    assert "no clustered patient" in _field(r, "rhythm")["test"]["reason"]
    assert r["n_patients"] == 12 and r["sizes"] == {"0": 6, "1": 6}
    assert r["logistic"]["fitted"] is False and "no prior_stroke_tia" in r["logistic"]["reason"]


def test_logistic_model_finds_the_cluster_effect_when_large_enough():
    labels, values = _cohort(n_per=(60, 60, 60), stroke=(0.1, 0.5, 0.6), seed=3)
    m = cs.logistic_model(labels, values)
    assert m["fitted"] and m["n"] == 180 and m["reference"] == 0
    terms = {t["term"]: t for t in m["terms"]}
    assert terms["cluster 1"]["odds_ratio"] > 3 and terms["cluster 1"]["ci_low"] > 1
    assert terms["cluster 2"]["ci_low"] > 1 and m["cluster_p"] < 1e-4
    assert terms["cha2ds2_vasc"]["ci_low"] < 1 < terms["cha2ds2_vasc"]["ci_high"]   # unrelated by construction


def test_logistic_model_adjusts_for_cha2ds2_vasc():
    # stroke depends on CHA2DS2-VASc only; cluster 1 has the high scores: a crude test sees the
    # cluster, the adjusted model must not
    rng = np.random.default_rng(7)
    labels, values = {}, {}
    for c in (0, 1):
        for i in range(120):
            score = int(rng.integers(0, 4) if c == 0 else rng.integers(4, 10))
            pid = f"{c}-{i}"
            labels[pid] = c
            values[pid] = {"cha2ds2_vasc": float(score),
                           "prior_stroke_tia": bool(rng.random() < 1 / (1 + np.exp(-(score - 4.5))))}
    crude = cs.cluster_covariates(labels, values, [FIELDS["prior_stroke_tia"], FIELDS["cha2ds2_vasc"]])
    assert _field(crude, "prior_stroke_tia")["test"]["p"] < 1e-6
    m = crude["logistic"]
    assert m["fitted"] and m["cluster_p"] > 0.05
    assert {t["term"]: t for t in m["terms"]}["cha2ds2_vasc"]["odds_ratio"] > 1.5


def test_logistic_model_is_refused_with_a_reason():
    labels, values = _cohort(n_per=(10, 10, 10), stroke=(0.1, 0.3, 0.5))
    m = cs.logistic_model(labels, values)
    assert not m["fitted"] and "at least 30 are needed" in m["reason"] and "9 of the 30 patients with both fields had a prior stroke/TIA" in m["reason"]
    labels, values = _cohort(n_per=(80, 80), stroke=(0.0, 0.5))        # no event in cluster 0
    m = cs.logistic_model(labels, values)
    assert not m["fitted"] and "cluster 0" in m["reason"] and "separation" in m["reason"]
    m = cs.logistic_model({"a": 0, "b": 0}, {"a": {"prior_stroke_tia": True}, "b": {}})
    assert not m["fitted"] and "no patient has both" in m["reason"]
