"""Covariate statistics by hand: CPU time, calibration under no association, power at cohort sizes.

    PYTHONPATH=. python benchmarks/bench_covariate_stats.py [--sims 200]

Prints (no files written):
- CPU time (time.process_time) of :func:`cluster_covariates` on a 20-patient and a 1,000-patient
  cohort with every built-in field;
- calibration: the fraction of p < 0.05 over null cohorts (prior stroke/TIA and age drawn
  independently of the cluster), which should be about 0.05 or below;
- power: the fraction of cohorts in which prior stroke/TIA differs across 4 clusters with
  p < 0.05 when the truth is Di Biase et al. 2012 (cluster shares 48/30/19/3 %, stroke/TIA 4 % in
  the first vs 12 % in the others), and how often the adjusted logistic model can be fitted.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from laa_core.analysis.covariate_stats import cluster_covariates, logistic_model
from laa_core.cohort.covariates import BUILTIN_FIELDS

SHARES = (0.48, 0.30, 0.19, 0.03)


def cohort(n, rng, stroke=(0.04, 0.12, 0.12, 0.12), shares=SHARES):
    labels = rng.choice(len(shares), size=n, p=shares) + 1
    values = {}
    for i, c in enumerate(labels):
        values[f"P{i}"] = {"prior_stroke_tia": bool(rng.random() < stroke[c - 1]),
                           "age": float(rng.normal(70, 9)), "sex": ("female", "male")[int(rng.random() < 0.6)],
                           "af_type": ("paroxysmal", "persistent", "permanent")[int(rng.integers(3))],
                           "cha2ds2_vasc": float(rng.integers(0, 10)), "laa_thrombus": bool(rng.random() < 0.05),
                           "anticoagulation": bool(rng.random() < 0.8)}
    return {f"P{i}": int(c) for i, c in enumerate(labels)}, values


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sims", type=int, default=200)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    cluster_covariates(*cohort(20, rng), BUILTIN_FIELDS)      # warm up (imports)
    for n in (20, 1000):
        labels, values = cohort(n, rng)
        t0 = time.process_time()
        cluster_covariates(labels, values, BUILTIN_FIELDS)
        print(f"cluster_covariates, {n} patients, 7 fields: {time.process_time() - t0:.2f} s CPU")
    for n in (60, 300):
        hits = {"prior_stroke_tia": 0, "age": 0, "af_type": 0}
        for _ in range(args.sims):
            labels, values = cohort(n, rng, stroke=(0.15,) * 4, shares=(0.25,) * 4)
            res = {f["name"]: f["test"] for f in cluster_covariates(labels, values, [
                f for f in BUILTIN_FIELDS if f.name in hits])["fields"]}
            for k in hits:
                hits[k] += res[k].get("p", 1.0) < 0.05
        print(f"null, n = {n}, 4 equal clusters, {args.sims} cohorts: fraction p < 0.05 "
              + ", ".join(f"{k} {v / args.sims:.3f}" for k, v in hits.items()))
    stroke_field = [f for f in BUILTIN_FIELDS if f.name == "prior_stroke_tia"]
    for n in (100, 300, 932, 2000):
        found = fitted = 0
        for _ in range(args.sims):
            labels, values = cohort(n, rng)
            t = cluster_covariates(labels, values, stroke_field)["fields"][0]["test"]
            found += t.get("p", 1.0) < 0.05
            fitted += logistic_model(labels, values)["fitted"]
        print(f"Di Biase-like truth, n = {n}: stroke/TIA association found (p < 0.05) in {found / args.sims:.2f} "
              f"of {args.sims} cohorts; logistic model fitted in {fitted / args.sims:.2f}")


if __name__ == "__main__":
    main()
