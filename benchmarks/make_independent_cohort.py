"""Elastic distances of a cohort from an independent shape generator (a generalisation test input).

The shapes come from tests/core/analysis/independent_shapes.py (swept tubes of four kinds, not
laa_core.synthetic); every ordered pair is matched with the ``test`` preset, one torch thread.
Writes tests/data/independent_cohort.json: the generator's seed and shape count, the preset key,
a checksum of every shape's vertices (the test regenerates them and compares), the directed
distances (mm) and the CPU time. About 1 s of CPU a pair (132 pairs).

    PYTHONPATH=. .venv/bin/python benchmarks/make_independent_cohort.py [--per-kind 3] [--seed 2026]

Rerun it when the engine's ``test`` preset changes (tests/core/analysis/test_independent_cohort.py
recomputes one pair and says so when the stored matrix is stale).
"""
from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "data" / "independent_cohort.json"


def checksum(mesh) -> float:
    """A vertex checksum that survives the JSON round trip (mm, rounded to 1e-6)."""
    return round(float(np.abs(mesh.verts).sum()), 6)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-kind", type=int, default=3)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    import torch

    from laa_core.elastic import match
    from laa_core.elastic.presets import preset_key
    from tests.core.analysis.independent_shapes import cohort

    torch.set_num_threads(1)
    shapes, kinds = cohort(args.per_kind, args.seed)
    n = len(shapes)
    D = np.zeros((n, n))
    t0 = time.process_time()
    for i, j in itertools.permutations(range(n), 2):
        D[i, j] = match(shapes[i], shapes[j], preset="test").distance
    cpu = time.process_time() - t0
    out = {"generator": "tests/core/analysis/independent_shapes.py:cohort", "seed": args.seed,
           "per_kind": args.per_kind, "kinds": kinds, "preset": "test", "key": preset_key("test"),
           "checksums": [checksum(m) for m in shapes], "n_verts": [m.n_verts for m in shapes],
           "D_directed": np.round(D, 6).tolist(), "cpu_s": round(cpu, 1)}
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{n} shapes, {n * (n - 1)} pairs, {cpu:.0f} s CPU -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
