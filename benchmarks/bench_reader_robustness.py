"""Benchmark: the reader-robustness study with the real elastic engine at full resolution.

Run by hand:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_reader_robustness.py [--tilt 10] [--preset test]

The heavy version of ``tests/core/analysis/test_reader_robustness.py::test_real_elastic_engine``
(the suite's version runs 2.5 mm meshes and a cut-down preset in ~20 s CPU): the test's 3 synthetic
atria (ball with a finger, two families) clipped at the default ~0.5 mm re-meshing, every cohort
pair matched with ``laa_core.elastic.match`` at ``--preset`` (default ``test``), clustered at K = 2,
then :func:`laa_core.analysis.reader_robustness.run` for patient A1 with the plane shifted by
±2.5 mm (and tilted by ±``--tilt`` degrees, default 0: 4 more re-clips). 14 matches at tilt 0, each
~16 s CPU with ``test`` on one thread (session 3: 248 s in the suite). Prints the result's summary,
A1's rows and the CPU seconds; fails (exit 1) when A1 changes cluster or a re-clip fails.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="test")
    ap.add_argument("--tilt", type=float, default=0.0)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from laa_core.analysis import reader_robustness as rr
    from laa_core.elastic import match
    from laa_core.elastic.presets import preset_key
    from tests.core.analysis.test_reader_robustness import SHAPES, _build

    def m(a, b, **kw):
        return match(a, b, preset=args.preset)

    t0 = time.process_time()
    with tempfile.TemporaryDirectory() as d:
        p = _build(Path(d) / "e", [SHAPES[0], SHAPES[2], SHAPES[3]], m, key=preset_key(args.preset),
                   preset_name=args.preset, edge_mm=None)
        try:
            t1 = time.process_time()
            res = rr.run(p, tilt_deg=args.tilt, patients=["A1"], preset=args.preset, store=False)
        finally:
            p.close()
    t2 = time.process_time()
    pa = res["patients"]["A1"]
    print(f"preset {args.preset}: cohort {t1 - t0:.1f} s CPU, study {t2 - t1:.1f} s CPU")
    print("summary:", res["summary"])
    for r in pa["perturbed"]:
        print("  ", r)
    ok = pa["baseline_agrees"] and pa["n_failed"] == 0 and pa["n_changed"] == 0
    print("OK" if ok else "FAILED: A1 changed cluster or a re-clip failed")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
