"""Does relaxed matching converge? Known-correspondence pairs, cohort asymmetry, CPU time.

For each preset (default: ``laa`` (the default since session 6), ``laa_sym`` (session 7, the source end
free too), ``laa_sym2`` (session 8, the start free on the 500-face stages only) and ``laa_sym3`` (session 11,
``laa_sym2`` with pruned alignment starts; ``laa_sym4``, session 12: ``laa_sym3`` with a sparse factor of the
preconditioner above 2,000 vertices, not in the default list); ``laa_v1`` was the preset when issue 13 was filed), one table:

- known pairs (laa_core.elastic.known_pairs: capsule bends 30/90/120°, twist 60°, stretch,
  growing lobe; synthetic LAAs under smooth known maps; the source re-meshed): endpoint to
  target surface distance (mean, p95, mm), relative varifold residual, and the energy ratio
  to the parametrised geodesic (both ends fixed on the known correspondence, same T,
  optimised by L-BFGS in float64 — not the straight line);
- a small synthetic cohort (laa_core.synthetic.make_cohort, both directions, alignment on):
  mean directed asymmetry |d(A,B) − d(B,A)| / mean, median residual; per pair the alignment starts'
  first-stage objectives after one chunk and at the end, and their evaluations (for Preset.prune_starts);
- CPU seconds per pair (time.process_time, one torch thread) at 1k and 3k vertices.

The machine is shared (2 cores, several engineers): CPU time, not wall time, is reported.

    .venv/bin/python benchmarks/bench_elastic_converge.py --presets laa laa_sym laa_sym2 --cohort 1 \
        --cohort-seed 5 23 71 --cohort-n-verts 1000 1200 1100

``--merge`` keeps the rows of an earlier run (same ``--out``) that this run does not measure
again and reuses its reference energies (the parametrised geodesics do not depend on the
preset's schedule, only on its coefficients and T), so one preset, or only the timings
(``--pairs --cohort 0``), can be measured again.
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

torch.set_num_threads(1)

from laa_core.elastic import PRESETS, get_preset, match  # noqa: E402
from laa_core.elastic.fit import surface_distance  # noqa: E402
from laa_core.elastic.known_pairs import known_pairs  # noqa: E402
from laa_core.elastic.matching import parametrised_geodesic  # noqa: E402

_REF: dict = {}


def reference_energy(pair, preset) -> float:
    """Energy of the parametrised geodesic (float64 L-BFGS, 600 iterations at most), cached."""
    p = get_preset(preset)
    T = p.stages[-1].time_steps
    key = (pair.name, T, p.coeffs)
    if key not in _REF:
        _REF[key] = parametrised_geodesic(pair.source[0], pair.source_image, pair.source[1], preset=p,
                                          time_steps=T, max_iter=600)[0]
    return _REF[key]


def known_rows(preset, n_verts, names=None):
    rows = []
    for pair in known_pairs(n_verts, names):
        c0 = time.process_time()
        r = match(pair.source, pair.target, preset=preset, align=False)
        cpu = time.process_time() - c0
        fit = surface_distance(r.path[-1], r.faces, *pair.target)
        e_ref = reference_energy(pair, preset)
        # with a free start (Preset.source_free) also how far the path's start is from the source (mm)
        src_fit = surface_distance(r.path[0], r.faces, *pair.source) if get_preset(preset).source_free else {}
        rows.append({"pair": pair.name, "n_verts": int(pair.source[0].shape[0]), "mean_mm": fit["mean_mm"],
                     "p95_mm": fit["p95_mm"], "residual": r.varifold, "energy": r.energy, "energy_ref": e_ref,
                     "ratio": r.energy / e_ref, "converged": r.converged, "iterations": r.iterations, "cpu_s": cpu,
                     **{f"source_{k}": v for k, v in src_fit.items()}})
        src = f" start to source {src_fit['mean_mm']:.3f} mm" if src_fit else ""
        print(f"  {pair.name:18s} mean {fit['mean_mm']:.3f} mm p95 {fit['p95_mm']:.3f} residual {r.varifold:.4f} "
              f"E {r.energy:9.1f} / ref {e_ref:9.1f} = {r.energy / e_ref:.3f}  it {r.iterations:4d} "
              f"conv {r.converged}  cpu {cpu:.1f} s{src}", flush=True)
    return rows


def cohort_rows(preset, n_per_family, n_verts, seed=5):
    from laa_core.synthetic import make_cohort

    cohort = make_cohort(n_per_family, seed=seed, n_verts=n_verts)
    n = len(cohort)
    D, res, cpu, pairs = np.zeros((n, n)), [], [], []
    for i, j in itertools.permutations(range(n), 2):
        c0 = time.process_time()
        r = match(cohort[i][2], cohort[j][2], preset=preset)
        cpu.append(time.process_time() - c0)
        D[i, j] = r.distance
        res.append(r.varifold)
        ai = r.params["align_info"]  # the alignment starts' first-stage objectives (Preset.prune_starts)
        pairs.append({"i": i, "j": j, "distance": r.distance, "cpu_s": cpu[-1], "load": os.getloadavg()[0],
                      **{k: ai.get(k) for k in ("start_first_losses", "start_losses", "start_evaluations",
                                                "start_chosen", "start_pruned") if k in ai},
                      "stage_evaluations": [s["evaluations"] for s in r.params["stages"]]})
    asym = [abs(D[i, j] - D[j, i]) / (0.5 * (D[i, j] + D[j, i])) for i, j in itertools.combinations(range(n), 2)]
    print(f"  cohort {n} shapes: asymmetry mean {np.mean(asym):.3f} max {np.max(asym):.3f}, residual median "
          f"{np.median(res):.4f} max {np.max(res):.4f}, cpu {np.mean(cpu):.1f} s/pair", flush=True)
    return {"n": n, "asymmetry_mean": float(np.mean(asym)), "asymmetry_max": float(np.max(asym)),
            "residual_median": float(np.median(res)), "residual_max": float(np.max(res)),
            "cpu_s_mean": float(np.mean(cpu)), "D": D.tolist(), "pairs": pairs}


def timing_rows(preset, sizes=(1000, 3000)):
    from laa_core.synthetic import make_laa

    out = {}
    for n in sizes:
        a, b = make_laa("windsock", 1, n_verts=n), make_laa("chicken_wing", 2, n_verts=n)
        c0 = time.process_time()
        r = match(a, b, preset=preset)
        out[n] = {"cpu_s": time.process_time() - c0, "distance": r.distance, "residual": r.varifold,
                  "iterations": r.iterations, "converged": r.converged}
        print(f"  timing {n} verts: cpu {out[n]['cpu_s']:.1f} s, d {r.distance:.2f}, residual {r.varifold:.4f}, "
              f"it {r.iterations}, conv {r.converged}", flush=True)
    return out


def table(results) -> str:
    """One markdown row per preset: known-pair fit, start to source (free start), residual, energy ratio,
    the mean directed asymmetry of every cohort measured (in the order run), CPU s at 1k / 3k; then one
    line per cohort."""
    lines = ["| preset | known pairs: mean fit mm (median / worst) | p95 mm (worst) | start to source mm (worst) "
             "| residual (median / worst) | energy ratio (median / worst) | asymmetry mean per cohort "
             "| cohort residual (median) | CPU s 1k | CPU s 3k |", "|" + "---|" * 10]
    extra = []
    for name, r in results.items():
        k = r.get("known", [])
        c = r.get("cohort") or {}
        t = r.get("timing") or {}
        f = lambda xs, fn: fn([x for x in xs]) if xs else float("nan")  # noqa: E731
        m, p, s, q = ([x[key] for x in k] for key in ("mean_mm", "p95_mm", "residual", "ratio"))
        src = [x["source_mean_mm"] for x in k if "source_mean_mm" in x]
        cohorts = r.get("cohorts") or ({"": c} if c else {})
        asym = "; ".join(f"{co['asymmetry_mean']:.3f}" for co in cohorts.values()) or "nan"
        lines.append(f"| `{name}` | {f(m, np.median):.2f} / {f(m, max):.2f} | {f(p, max):.2f} | "
                     f"{f(src, max) if src else 0:.3f} | "
                     f"{f(s, np.median):.4f} / {f(s, max):.4f} | {f(q, np.median):.2f} / {f(q, max):.2f} | "
                     f"{asym} | {c.get('residual_median', float('nan')):.3f} | "
                     f"{t.get(1000, t.get('1000', {})).get('cpu_s', float('nan')):.1f} | "
                     f"{t.get(3000, t.get('3000', {})).get('cpu_s', float('nan')):.1f} |")
        for key, co in (r.get("cohorts") or {}).items():
            extra.append(f"| `{name}` | cohort seed/vertices {key} | asymmetry mean {co['asymmetry_mean']:.3f} "
                         f"max {co['asymmetry_max']:.3f} | residual median {co['residual_median']:.4f} "
                         f"max {co['residual_max']:.4f} | CPU s per pair {co['cpu_s_mean']:.1f} |")
    return "\n".join(lines + extra)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["laa", "laa_sym", "laa_sym2", "laa_sym3"])
    ap.add_argument("--merge", action="store_true", help="keep the other presets' rows of --out, reuse its references")
    ap.add_argument("--n-verts", type=int, default=1000, help="vertices of the known pairs and the cohort")
    ap.add_argument("--pairs", nargs="*", default=None, help="only these known pairs (names)")
    ap.add_argument("--cohort", type=int, default=2, help="shapes per family of the cohort (0: skip)")
    ap.add_argument("--cohort-seed", type=int, nargs="+", default=[5],
                    help="seeds of the cohorts (5: the benchmark's; others: more cohorts, against tuning to one)")
    ap.add_argument("--cohort-n-verts", type=int, nargs="+", default=None,
                    help="vertices of each cohort's shapes, one per seed (default: --n-verts for all)")
    ap.add_argument("--timing", nargs="*", type=int, default=[1000, 3000], help="timing sizes (none: skip)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "elastic_converge.json"))
    args = ap.parse_args()
    results = {}
    if args.merge and Path(args.out).exists():
        old = json.loads(Path(args.out).read_text())["results"]
        for name, r in old.items():
            if name in PRESETS:
                p = get_preset(name)
                for row in r.get("known", []):
                    _REF[(row["pair"], p.stages[-1].time_steps, p.coeffs)] = row["energy_ref"]
            results[name] = r  # a preset measured again below replaces the parts it measures
    print("load average at start", os.getloadavg(), flush=True)
    from laa_core.elastic.shapes import tube

    tv, tf = tube(8, 6)  # warm-up: imports and first calls are not charged to the first pair
    match((tv, tf), (tv * 1.1, tf), preset="test")
    for name in args.presets:
        print(f"preset {name}", flush=True)
        r = results.setdefault(name, {})
        if args.pairs is None or args.pairs:  # `--pairs` with no names: skip the known pairs
            r["known"] = known_rows(name, args.n_verts, args.pairs)
        if args.cohort:
            sizes = args.cohort_n_verts or [args.n_verts] * len(args.cohort_seed)
            if len(sizes) != len(args.cohort_seed):
                ap.error("--cohort-n-verts needs one value per --cohort-seed")
            cohorts = r.setdefault("cohorts", {})
            for seed, nv in zip(args.cohort_seed, sizes):
                print(f"  cohort seed {seed}, {nv} vertices", flush=True)
                cohorts[f"{seed}/{nv}"] = cohort_rows(name, args.cohort, nv, seed=seed)
            r["cohort"] = cohorts[f"{args.cohort_seed[0]}/{sizes[0]}"]
        if args.timing:
            r["timing"] = timing_rows(name, args.timing)
    print(table(results))
    print("load average at end", os.getloadavg())
    if args.out:
        Path(args.out).write_text(json.dumps({"load_avg": os.getloadavg(), "results": results}, indent=1, default=str))


if __name__ == "__main__":
    main()
