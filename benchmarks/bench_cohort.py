"""Cohort distance benchmark: wall time of all pairs of a 20-patient cohort, projected from a subset.

Run by hand (results go to benchmarks/results/cohort.md)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_cohort.py --patients 20 --n-verts 3000 \\
        --measure 3 --workers 2 --preset laa

It builds a project with ``--measure`` synthetic LAAs (different families, ``--n-verts`` vertices
each), runs :func:`laa_core.cohort.jobs.run_distances` on it with ``--workers`` processes, and
projects the wall time of the full cohort of ``--patients`` (N (N - 1) ordered pairs, i.e. both
directions of N (N - 1) / 2 pairs) as ``ordered pairs * mean seconds per pair / workers``, the
per-pair time having been measured with ``--workers`` pairs running at once.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from laa_core.cohort.jobs import format_progress, run_distances
from laa_core.elastic.presets import preset_key
from laa_core.cohort.store import Project


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--patients", type=int, default=20)
    ap.add_argument("--n-verts", type=int, default=3000)
    ap.add_argument("--measure", type=int, default=3, help="patients actually matched (all their pairs)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--preset", default="laa")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    from laa_core.synthetic import FAMILIES, make_laa

    base = Path(tempfile.mkdtemp(prefix="bench_cohort_"))
    root = base / "proj"
    with Project.create(root) as p:
        for i in range(args.measure):
            m = make_laa(FAMILIES[i % len(FAMILIES)], seed=100 + i, n_verts=args.n_verts)
            p.set_mesh(p.add_patient(meta={"family": FAMILIES[i % len(FAMILIES)]}), "laa", m)
        sizes = p.mesh_sizes()
    print(f"{args.measure} LAAs: vertices {sorted(v for v, _ in sizes.values())}")
    import resource

    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    s = run_distances(root, workers=args.workers, device=args.device, preset=args.preset,
                      progress=lambda *a: print(format_progress(*a), flush=True))
    wall = time.perf_counter() - t
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the workers, once they have exited
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    with Project.open(root) as p:
        rows = p.pair_results(preset_key(args.preset))
    secs = np.array([r["seconds"] for r in rows if r["status"] == "ok"])
    n_ordered = args.patients * (args.patients - 1)
    proj = n_ordered * secs.mean() / args.workers
    print(f"\nmachine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared), "
          f"{args.workers} workers, device {args.device}, preset {args.preset}")
    print(f"measured: {len(rows)} ordered pairs ({s['ok']} ok, {s['failed']} failed) in {wall:.0f} s wall "
          f"(including worker start-up); per pair {secs.mean():.0f} s mean, {secs.min():.0f}-{secs.max():.0f} s")
    cpu_pair = cpu / max(1, len(rows))
    print(f"worker CPU time: {cpu:.0f} s in all, {cpu_pair:.0f} s per pair (includes start-up; about the wall "
          f"time per pair on an idle core, threads per worker = {max(1, (os.cpu_count() or 1) // args.workers)})")
    print(f"projected on an idle machine: {n_ordered * cpu_pair / args.workers / 60:.0f} min wall on "
          f"{args.workers} workers")
    print(f"projected: {args.patients} patients = {n_ordered} ordered pairs ({n_ordered // 2} pairs, both "
          f"directions) -> {proj / 60:.0f} min wall on {args.workers} workers")
    shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
