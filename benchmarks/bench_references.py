"""Benchmark: the reference morphologies placed with real elastic distances on a small demo cohort.

Run by hand:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_references.py [--per-family 2]

A private copy of resources/demo, the first ``--per-family`` patients of each family (8 by
default), their stored distances clustered at K = 4 (``laa_core.analysis.analyse``), then
:func:`laa_core.analysis.references.compute_references` with the elastic engine at the preset of
the demo's distance key (8 reference shapes x 8 patients x 2 directions = 128 matches; session 4:
442 s CPU on one thread, 3.4 s per match). Prints each patient's and cluster's nearest family with
its distance and CPU seconds, writes benchmarks/results/references_demo8.json and the 2-D map with
the references (benchmarks/results/references_demo8.png). Exit 1 when a patient or a cluster is
not nearest its own family (the reference shapes are drawn by the same generator as the demo).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
FAMILIES = ("chicken_wing", "windsock", "cactus", "cauliflower")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--per-family", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "references_demo8"))
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from app.views import cohort_plots as plots
    from laa_core.analysis import analyse
    from laa_core.analysis import references as rf
    from laa_core.cohort.store import Project

    with tempfile.TemporaryDirectory() as tmp:
        shutil.copytree(ROOT / "resources" / "demo", Path(tmp) / "demo")
        with Project.open(Path(tmp) / "demo") as p:
            key = p.current_key()
            ids_all, D_all, _ = p.distance_matrix(key)
            fam = {i: p.get_patient(i).meta.get("family") for i in ids_all}
            ids = [i for f in FAMILIES for i in [j for j in ids_all if fam[j] == f][:args.per_family]]
            sel = [ids_all.index(i) for i in ids]
            res = analyse(D_all[np.ix_(sel, sel)], ids, k=4)
            res["key"] = key
            t0 = time.process_time()
            rec = rf.compute_references(p, result=res)
            cpu = time.process_time() - t0
    near = rf.nearest(res, rec)
    ok = True
    for i in ids:
        n = near["patients"][i]
        ok &= n["family"] == fam[i]
        print(f"{i} ({fam[i]}): nearest {n['family']} at {n['distance']:.1f} ({n['ref']})")
    for c, v in near["clusters"].items():
        members = {fam[i] for i in ids if res["labels"][i] == int(c)}
        ok &= members == {v["family"]}
        print(f"cluster {c} {sorted(members)}: nearest {v['family']} at {v['mean_distance']:.1f} (mean)")
    n_match = 2 * len(rec["distances"]) * len(ids)
    print(f"{n_match} matches in {cpu:.0f} s CPU ({cpu / n_match:.1f} s per match), preset key {key}")
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps({"key": key, "cpu_s": cpu, "matches": n_match, "ids": ids,
                                                    "family": {i: fam[i] for i in ids}, "record": rec,
                                                    "nearest": near}, indent=1))
    fig = Figure(figsize=(7, 6), dpi=100, layout="constrained")
    plots.draw_scatter(fig, res, "kmeans", references=near)
    fig.savefig(out.with_suffix(".png"))
    print("OK" if ok else "FAILED: a patient or cluster is not nearest its own family")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
