"""Run the benchmarks by hand, one after the other, and print how each went (``make bench``).

    .venv/bin/python benchmarks/run_all.py [NAME ...] [--list] [--timeout SECONDS]

NAME: benchmark names without ``bench_`` and ``.py`` (``analysis``, ``elastic``, ...); default
all ``benchmarks/bench_*.py``. Each runs in its own process with its own defaults (its output
passes through; its results go where its docstring says, mostly ``benchmarks/results/``); a
benchmark that fails or runs past ``--timeout`` is reported and the next one starts. Several
take many minutes on a laptop: name the ones you want. The summary gives each benchmark's exit
code and wall time (the benchmarks themselves report CPU time).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def available() -> dict[str, Path]:
    """``{name: script}`` of every ``benchmarks/bench_*.py``, by name."""
    return {p.stem[len("bench_"):]: p for p in sorted(HERE.glob("bench_*.py"))}


def first_line(script: Path) -> str:
    """The first line of a benchmark's docstring (what it measures)."""
    for line in script.read_text(encoding="utf-8").splitlines():
        line = line.strip().strip('"').strip()
        if line:
            return line
    return ""


def run(script: Path, timeout: float) -> tuple[int | None, float]:
    """``(exit code, or None on time-out; wall seconds)`` of one benchmark run from the repo root."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    try:
        code = subprocess.run([sys.executable, str(script)], cwd=ROOT, env=env, timeout=timeout).returncode
    except subprocess.TimeoutExpired:
        code = None
    return code, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="benchmarks/run_all.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and what they measure")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per benchmark (default 3600)")
    args = ap.parse_args(argv)
    scripts = available()
    if args.list:
        for name, script in scripts.items():
            print(f"{name:<18} {first_line(script)}")
        return 0
    unknown = [n for n in args.names if n not in scripts]
    if unknown:
        print(f"run_all: unknown benchmark {', '.join(unknown)}; choose from {', '.join(scripts)}",
              file=sys.stderr)
        return 2
    rows = []
    for name in args.names or list(scripts):
        print(f"== {name}: {first_line(scripts[name])}", flush=True)
        code, seconds = run(scripts[name], args.timeout)
        rows.append((name, "timed out" if code is None else f"exit {code}", seconds))
    print("\n| benchmark | result | wall s |\n|---|---|---|")
    for name, result, seconds in rows:
        print(f"| {name} | {result} | {seconds:.0f} |")
    return 0 if all(r[1] == "exit 0" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
