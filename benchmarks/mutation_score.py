"""Mutation score of the modules that carry the project's promises (mutmut 3.8.1; not in CI: slow).

For each module it exports a clean copy of the repository at a git revision (``git archive``),
writes a ``[mutmut]`` section that mutates only that module and runs only the tests that
exercise it, runs ``mutmut run`` at the lowest CPU priority, and prints the score
``killed / (killed + survived)`` (timeouts and segfaults count as killed; mutants no selected test reaches
are reported separately as "no tests"). The surviving mutants are written to
``benchmarks/results/mutation_<module>.txt`` for a person to read.

    PYTHONPATH=. .venv/bin/python benchmarks/mutation_score.py io/deid.py [--rev HEAD] [--tests-rev REV]
        [--only add_patient set_mesh ...]

``--only`` mutates only the named functions or methods (the ones that carry the module's
promises), so that a module of a thousand lines is scored in minutes on a shared core; the
score then covers those functions alone and says so (``"only"`` in the output).
``--budget-s S`` stops mutmut after S seconds and scores the mutants checked by then (the rest
are counted as "not checked"). ``--workdir DIR`` runs in DIR and keeps it: run again with the same
DIR to go on where a stopped run left off (mutmut keeps each mutant's result there).
``--timeout-multiplier M`` (mutmut's default 15): a mutant that hangs is stopped after
(its tests' time + 1 s) x M wall seconds; a hanging mutant counts as killed either way, so a small
M only saves time (the jobs tests poll in loops: a mutated loop condition hangs). ``--names FILE`` runs only the mutants named in FILE (one mutmut name a line, e.g. the survivors
of an earlier run: new tests cannot let a killed mutant of unchanged code survive).

``combine BEFORE.status.json ... --after ... --final ... --redo FUNC ...`` prints the per-function
before/after table of the status files (see :func:`combine`).

``decide-timeouts MODULE BEFORE.status.json ... [--after ...] [--final ...] [--redo ...] --which after
--workdir DIR --out FILE`` reruns every mutant that mutmut left as "timeout" (the statuses merged as
``combine`` does) in a fresh ``python -m pytest -x`` process per mutant (``MUTANT_UNDER_TEST`` set, the
same selection, in DIR/mutants; DIR is made with mutmut's own generation when it has no mutants/):
mutmut's forked children of the jobs tests hang where a fresh process passes (see :func:`decide_timeouts`).
``--names FILE`` reruns the mutants named in FILE the same way (e.g. the survivors, after tests were added).

``--tests-rev`` takes the tests from another revision (e.g. the commit before the tests were
strengthened) with the code of ``--rev``: the "before" score of a test change. Install with
``pip install -r benchmarks/requirements-mutation.txt``.
"""
from __future__ import annotations

import argparse
import fnmatch
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: module (under laa_core/) -> the tests that exercise it (a fast selection, pytest arguments)
SELECTIONS = {
    "io/deid.py": ["tests/core/test_scan_io.py", "tests/core/test_deid.py"],  # the end-to-end test: 1 min each
    "cohort/store.py": ["tests/core/cohort/test_store.py", "tests/core/cohort/test_store_writes.py",
                        "tests/core/cohort/test_store_properties.py", "tests/core/cohort/test_store_mutants.py"],
    "analysis/clustering.py": ["tests/core/analysis/test_analysis.py", "tests/core/analysis/test_choose_k.py",
                               "tests/core/analysis/test_clustering_mutants.py"],
    # the in-process tests only (pairs run in threads, Dask in-process): a mutant that reaches
    # run_distances runs every test that calls it, and the tests that start process pools or a
    # process-based Dask cluster (test_jobs.py, the pool test below) take 1-30 s each; they stay
    # in the suite
    "cohort/jobs.py": ["tests/core/cohort/test_jobs_mutants.py", "tests/core/cohort/test_jobs_inprocess.py",
                       "tests/core/cohort/test_jobs.py::test_empty_and_single_patient_projects_and_bad_arguments"],
    "surface/clip.py": ["tests/core/surface/test_clip_measure.py", "tests/core/surface/test_clip_mutants.py"],
    "io/scan.py": ["tests/core/test_scan_io.py", "tests/core/test_scan_mutants.py",
                   "tests/core/test_bad_inputs.py::test_truncated_nii_gz_is_refused",
                   "tests/core/test_bad_inputs.py::test_dicom_series_with_an_unreadable_edge_slice_is_refused"],
}

#: tests of a selection left out of the mutation runs, with the reason (node ids): a surviving mutant
#: runs every test that reaches it, so one slow test multiplies the run's time
DESELECT = {
    "cohort/jobs.py": [
        # 2.4 s: a real spawn-context pool of two workers (test_jobs_inprocess.py checks the same
        # limits on a thread pool in milliseconds)
        "tests/core/cohort/test_jobs_mutants.py::test_the_pool_runs_at_most_workers_pairs_at_once_with_the_threads_it_was_given",
    ],
}


def export(rev: str, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)


def mutant_patterns(module: str, only: list[str] | None) -> list[str]:
    """mutmut name patterns of the mutants of functions/methods ``only`` of ``module`` ([]: all).

    mutmut names a function's mutants ``<module>.x_<name>__mutmut_<k>`` and a method's
    ``<module>.xǁ<Class>ǁ<name>__mutmut_<k>``.
    """
    dotted = "laa_core." + module.removesuffix(".py").replace("/", ".")
    pats = []
    for name in only or []:
        pats += [f"{dotted}.x_{name}__mutmut_*", f"{dotted}.xǁ*ǁ{name}__mutmut_*"]
    return pats


def run(module: str, rev: str, tests_rev: str | None, max_children: int,
        only: list[str] | None = None, tag: str | None = None, names: list[str] | None = None,
        budget_s: float | None = None, workdir: Path | None = None,
        timeout_multiplier: float | None = None) -> dict:
    resume = workdir is not None and (Path(workdir) / "mutants").is_dir()
    work = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="laa-mutation-"))
    try:
        if not resume:
            export(rev, work)
        if tests_rev and not resume:
            shutil.rmtree(work / "tests")
            tmp = Path(tempfile.mkdtemp(prefix="laa-mutation-tests-"))
            export(tests_rev, tmp)
            shutil.move(str(tmp / "tests"), str(work / "tests"))
            shutil.rmtree(tmp)
        tests = [t for t in SELECTIONS.get(module, []) if (work / t.split("::")[0]).exists()]
        if not tests:
            raise SystemExit(f"no test selection for {module} in this revision")
        tests += [a for t in DESELECT.get(module, []) for a in ("--deselect", t)]
        target = f"laa_core/{module}"
        def lst(items):  # a list value of setup.cfg: one item per continuation line
            return "".join(f"\n  {x}" for x in items)

        (work / "setup.cfg").write_text(
            "[mutmut]\nsource_paths=laa_core\n"
            f"only_mutate={target}\n"
            f"pytest_add_cli_args_test_selection={lst(tests)}\n"
            # no Xvfb: these are core tests, and a killed mutant run must not leave X servers behind
            f"pytest_add_cli_args={lst(['-q', '-p', 'no:cacheprovider', '-p', 'no:xvfb'])}\n"
            + (f"timeout_multiplier={timeout_multiplier}\n" if timeout_multiplier else ""))
        env = {**os.environ, "PYTHONPATH": str(work), "OMP_NUM_THREADS": "1"}
        env.pop("LAA_STUDIO_HOME", None)
        mutmut = [str(Path(sys.executable).with_name("mutmut"))]
        patterns = mutant_patterns(module, only) + list(names or [])
        proc = subprocess.Popen(["nice", "-n", "19", *mutmut, "run", "--max-children", str(max_children),
                                 *patterns], cwd=work, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, start_new_session=True)
        try:
            log, _ = proc.communicate(timeout=budget_s)
        except subprocess.TimeoutExpired:  # the budget: stop mutmut and its forked mutants
            os.killpg(proc.pid, signal.SIGTERM)
            log, _ = proc.communicate()
            log += f"\n[stopped after the budget of {budget_s:.0f} s]"
        res = subprocess.run([*mutmut, "results", "--all", "true"], cwd=work, env=env,
                             capture_output=True, text=True)
        counts: dict[str, int] = {}
        statuses: dict[str, str] = {}  # every mutant's status (per-function comparisons of two runs)
        survivors = []
        for line in res.stdout.splitlines():
            m = re.match(r"\s*(\S+): (.+)$", line)
            if not m:
                continue
            status = m.group(2).strip()
            if patterns and not any(fnmatch.fnmatch(m.group(1), p) for p in patterns):
                continue
            counts[status] = counts.get(status, 0) + 1
            statuses[m.group(1)] = status
            if status == "survived":
                survivors.append(m.group(1))
        killed = counts.get("killed", 0) + counts.get("timeout", 0) + counts.get("segfault", 0)
        survived = counts.get("survived", 0)
        out = {"module": module, "rev": rev, "tests_rev": tests_rev or rev, "tests": tests,
               "only": only or ("named" if names else "all"),
               "counts": counts, "score": round(killed / (killed + survived), 3) if killed + survived else None}
        results = ROOT / "benchmarks" / "results"
        results.mkdir(exist_ok=True)
        name = module.replace("/", "_").removesuffix(".py") + ("" if not (only or names or tag) else "_" + (tag or "only"))
        diffs = []
        for s in survivors[:200]:
            d = subprocess.run([*mutmut, "show", s], cwd=work, env=env, capture_output=True, text=True).stdout
            diffs.append(d)
        (results / f"mutation_{name}.txt").write_text(json.dumps(out, indent=1) + "\n\n" + "\n".join(diffs))
        (results / f"mutation_{name}.survivors").write_text("".join(f"{x}\n" for x in survivors))  # for --names
        (results / f"mutation_{name}.status.json").write_text(json.dumps(statuses, indent=0))
        if proc.returncode not in (0, 1) and not counts:
            out["error"] = log[-2000:]
        return out
    finally:
        if workdir is None:
            shutil.rmtree(work, ignore_errors=True)


def _function(mutant: str) -> str:
    """The function (or ``Class.method``) a mutmut mutant name belongs to: mutmut names them
    ``<module>.x_<function>__mutmut_<k>`` and ``<module>.xǁ<Class>ǁ<method>__mutmut_<k>``."""
    rest = mutant.rsplit(".x", 1)[-1].rsplit("__mutmut_", 1)[0]
    return rest[1:].replace("ǁ", ".") if rest.startswith("ǁ") else rest[1:]


def merged_statuses(before: list[Path], after: list[Path], final: list[Path],
                    redo: list[str]) -> tuple[dict[str, str], dict[str, str]]:
    """The before and after statuses of :func:`combine` (see there), each mutant name -> status."""
    load = lambda files: [json.loads(Path(f).read_text()) for f in files]  # noqa: E731
    b: dict[str, str] = {}
    for st in load(before):
        b.update(st)
    a = {k: v for k, v in b.items() if _function(k) not in redo}
    for st in load(after):
        a.update({k: v for k, v in st.items() if k in a})
    for st in load(final):
        a.update({k: v for k, v in st.items() if _function(k) in redo})
    return b, a


def decide_timeouts(module: str, mutants: list[str], workdir: Path, out: Path, rev: str = "HEAD",
                    parallel: int = 2, factor: float = 3.0, min_timeout_s: float = 30.0) -> dict[str, str]:
    """Rerun ``mutants`` one fresh pytest process each; append ``name: status (seconds)`` to ``out``.

    mutmut 3.8.1 runs each mutant in a child forked from a parent that has run the tests itself
    (stats and clean runs); for cohort/jobs.py the parent ran the in-process Dask cluster, and its
    forked children hang where a fresh process passes, so mutmut's "timeout" is not a kill there.
    Here each mutant runs in ``python -m pytest -p no:xvfb -p no:cacheprovider -x -q <selection>``
    in ``workdir/mutants`` with ``MUTANT_UNDER_TEST`` set (the trampolines read it): exit 0 is
    "survived", another exit "killed", no exit within ``factor`` x the clean run's wall time (at
    least ``min_timeout_s``) "timeout" (the process group is killed). ``parallel`` mutants at once,
    niced. Mutants already in ``out`` are skipped (a stopped run goes on where it was). The clean
    run (``MUTANT_UNDER_TEST`` empty) must pass, else nothing is decided. Returns name -> status.
    """
    import concurrent.futures
    import time
    work = Path(workdir)
    if not (work / "mutants").is_dir():  # mutmut's own generation (and one mutant run) at rev
        run(module, rev, None, 1, names=mutants[:1], tag="decide_gen", workdir=work)
    tests = [t for t in SELECTIONS[module] if (work / "mutants" / t.split("::")[0]).exists()]
    tests += [a for t in DESELECT.get(module, []) for a in ("--deselect", t)]
    env = {**os.environ, "PYTHONPATH": ".", "OMP_NUM_THREADS": "1"}
    env.pop("LAA_STUDIO_HOME", None)
    cmd = ["nice", "-n", "19", sys.executable, "-m", "pytest", "-p", "no:xvfb", "-p", "no:cacheprovider",
           "-x", "-q", *tests]

    def one(name: str, timeout: float | None) -> tuple[str, float]:
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=work / "mutants", env={**env, "MUTANT_UNDER_TEST": name},
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            rc = proc.wait(timeout=timeout)
            status = "survived" if rc == 0 else "killed"
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            status = "timeout"
        return status, time.monotonic() - t0

    status, clean_s = one("", None)
    if status != "survived":
        raise SystemExit(f"the clean run fails in {work / 'mutants'}: nothing decided")
    timeout = max(factor * clean_s, min_timeout_s)
    done: dict[str, str] = {}
    if out.exists():
        for line in out.read_text().splitlines():
            m = re.match(r"(\S+): (killed|survived|timeout) ", line)
            if m:
                done[m.group(1)] = m.group(2)
    todo = [m for m in mutants if m not in done]
    with out.open("a") as f:
        f.write(f"# clean run {clean_s:.1f} s wall, timeout {timeout:.0f} s, {parallel} at once, {len(todo)} to do\n")
        f.flush()
        with concurrent.futures.ThreadPoolExecutor(parallel) as ex:
            futs = {ex.submit(one, m, timeout): m for m in todo}
            for fut in concurrent.futures.as_completed(futs):
                st, sec = fut.result()
                done[futs[fut]] = st
                f.write(f"{futs[fut]}: {st} ({sec:.0f} s)\n")
                f.flush()
    return done


def combine(before: list[Path], after: list[Path], final: list[Path], redo: list[str],
            timeouts_apart: bool = False) -> str:
    """Per-function table of killed/survived/no-tests and score, before and after, from status files.

    before: the statuses of the "before" runs (later files override earlier ones). after: reruns of
    before-mutants at a later revision (e.g. ``--names`` of the survivors), applied where the mutant
    was scored before; a function named in ``redo`` changed (or is new), so its mutmut names mean other
    mutants: its after-statuses come from ``final`` only (full runs of it at the final revision).
    ``timeouts_apart``: timeouts are a column of their own ("hang") and left out of the score (a run
    with a small --timeout-multiplier on a loaded machine stops slow mutants too, not only hangs).
    """
    kill = {"killed", "segfault"} if timeouts_apart else {"killed", "timeout", "segfault"}
    b, a = merged_statuses(before, after, final, redo)

    def tally(st):
        out: dict[str, dict[str, int]] = {}
        for k, v in st.items():
            c = out.setdefault(_function(k), {"killed": 0, "survived": 0, "no tests": 0, "timeout": 0, "other": 0})
            c["killed" if v in kill else v if v in c and (v != "timeout" or timeouts_apart) else "other"] += 1
        return out

    def cell(c):
        n = c["killed"] + c["survived"]
        score = f"{c['killed'] / n:.3f}" if n else "-"
        hang = f" {c['timeout']:4d}" if timeouts_apart else ""
        return f"{c['killed']:5d} {c['survived']:5d} {c['no tests']:4d}{hang} {score:>6s}"

    tb, ta = tally(b), tally(a)
    zero = {"killed": 0, "survived": 0, "no tests": 0, "timeout": 0, "other": 0}
    hang = f" {'hang':>4s}" if timeouts_apart else ""
    lines = [f"{'function':26s} {'killed':>6s} {'surv':>5s} {'none':>4s}{hang} {'score':>6s} | "
             f"{'killed':>6s} {'surv':>5s} {'none':>4s}{hang} {'score':>6s}   (before | after)"]
    tot_b, tot_a = dict(zero), dict(zero)
    for f in sorted(set(tb) | set(ta)):
        cb, ca = tb.get(f, zero), ta.get(f, zero)
        for t, c in ((tot_b, cb), (tot_a, ca)):
            for k in t:
                t[k] += c[k]
        lines.append(f"{f:26s} {cell(cb)} | {cell(ca)}")
    lines.append(f"{'TOTAL':26s} {cell(tot_b)} | {cell(tot_a)}")
    if tot_b["other"] or tot_a["other"]:
        lines.append(f"not scored (not checked etc.): before {tot_b['other']}, after {tot_a['other']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["combine"]:   # combine BEFORE.status.json ... [--after ...] [--final ...] [--redo FUNC ...]
        cp = argparse.ArgumentParser(prog="mutation_score.py combine", description=combine.__doc__.splitlines()[0])
        cp.add_argument("before", nargs="+", type=Path)
        cp.add_argument("--after", nargs="*", type=Path, default=[])
        cp.add_argument("--final", nargs="*", type=Path, default=[])
        cp.add_argument("--redo", nargs="*", default=[])
        cp.add_argument("--timeouts-apart", action="store_true", help="timeouts in a column of their own, not scored")
        c = cp.parse_args(argv[1:])
        print(combine(c.before, c.after, c.final, c.redo, c.timeouts_apart))
        return 0
    if argv[:1] == ["decide-timeouts"]:
        dp = argparse.ArgumentParser(prog="mutation_score.py decide-timeouts",
                                     description=decide_timeouts.__doc__.splitlines()[0])
        dp.add_argument("module")
        dp.add_argument("before", nargs="+", type=Path)
        dp.add_argument("--after", nargs="*", type=Path, default=[])
        dp.add_argument("--final", nargs="*", type=Path, default=[])
        dp.add_argument("--redo", nargs="*", default=[])
        dp.add_argument("--which", choices=["before", "after"], default="after")
        dp.add_argument("--workdir", type=Path, required=True, help="mutmut's folder (mutants/ inside)")
        dp.add_argument("--out", type=Path, required=True, help="results file, appended to as it goes")
        dp.add_argument("--rev", default="HEAD", help="revision to generate the mutants at (no mutants/ yet)")
        dp.add_argument("--parallel", type=int, default=2)
        dp.add_argument("--factor", type=float, default=3.0, help="timeout = factor x the clean run")
        dp.add_argument("--names", type=Path, default=None,
                        help="rerun the mutants named in this file (one a line) instead of the timeouts, e.g. the "
                             "survivors after tests were added (a killed mutant of unchanged code stays killed)")
        d = dp.parse_args(argv[1:])
        b, a = merged_statuses(d.before, d.after, d.final, d.redo)
        if d.names is not None:
            names = sorted(set(d.names.read_text().split()))
        else:
            names = sorted(k for k, v in (a if d.which == "after" else b).items() if v == "timeout")
        res = decide_timeouts(d.module, names, d.workdir, d.out, d.rev, d.parallel, d.factor)
        counts: dict[str, int] = {}
        for v in res.values():
            counts[v] = counts.get(v, 0) + 1
        print(json.dumps({"which": d.which, "timeouts": len(names), "decided": counts}))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="+", help=f"modules under laa_core/ ({', '.join(SELECTIONS)})")
    ap.add_argument("--rev", default="HEAD", help="code revision (default HEAD)")
    ap.add_argument("--tests-rev", default=None, help="take tests/ from this revision instead")
    ap.add_argument("--only", nargs="+", default=None, metavar="FUNC",
                    help="mutate only these functions/methods of the module (default: all)")
    ap.add_argument("--names", default=None, metavar="FILE",
                    help="run only the mutants named in FILE (one a line; added to --only)")
    ap.add_argument("--tag", default=None, help="suffix of the results file")
    ap.add_argument("--budget-s", type=float, default=None, help="stop mutmut after this many seconds")
    ap.add_argument("--max-children", type=int, default=1, help="parallel mutants (default 1: CPU is shared)")
    ap.add_argument("--workdir", type=Path, default=None, help="run in this folder and keep it (resume)")
    ap.add_argument("--timeout-multiplier", type=float, default=None,
                    help="mutmut's timeout_multiplier (default 15)")
    args = ap.parse_args(argv)
    for m in args.modules:
        names = Path(args.names).read_text().split() if args.names else None
        print(json.dumps(run(m, args.rev, args.tests_rev, args.max_children, args.only, args.tag, names,
                             args.budget_s, args.workdir, args.timeout_multiplier)),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
