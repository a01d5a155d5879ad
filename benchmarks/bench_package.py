"""Bundle build check (opt-in, slow: 5-20 min and 2.3 GB): `make package`, then the bundle must start.

    .venv/bin/python benchmarks/bench_package.py --build [--rev HEAD] [--venv .venv] [--keep]
    .venv/bin/python benchmarks/bench_package.py --check-only [--dist dist/laa-studio]

Without ``--build`` or ``--check-only`` it says what it would do and exits 0, so that ``make bench``
(every benchmark) never starts a 20-minute build by accident. Not in CI.

``--build`` exports revision ``--rev`` with ``git archive`` (a clean tree: no local ``build/``,
``dist/`` or half-built resources) into a temporary folder, runs ``make package VENV=<venv>`` there
(PyInstaller, then ``packaging/build.sh``'s own checks) and measures the build's wall time and the
CPU time of all its processes. It then checks the bundle itself, from a throw-away user home:

- ``laa-studio --version`` prints the version of ``laa_core`` at that revision;
- ``laa-studio info --json`` runs from the bundle (its install folder lies inside it), not from a
  source checkout;
- ``laa-studio --self-check --json`` exits 0 with every step ok (meshes, re-meshing, NIfTI, one
  elastic distance, an off-screen render, a PDF), and the PDF it wrote opens as a PDF;
- the bundle's size (bytes of regular files) and its largest parts; the checks ``build.sh`` recorded
  in ``BUILD_INFO.json``.

The venv is used as it is: ``make`` is told not to re-run ``make setup`` in it (``-o`` its stamp), and
the run refuses (exit 2, one line) when the venv has no PyInstaller (``build.sh`` would pip-install
it) or was never set up, unless ``--allow-install``: a venv shared by several people is not changed
behind their backs. Results: ``benchmarks/results/package.json`` (and printed); exit 0 when the
build and every check passed, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "package.json"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def refusal(venv: Path, allow_install: bool) -> str | None:
    """Why a build with ``venv`` would change that venv (None: it would not, or it is allowed)."""
    if allow_install:
        return None
    py = venv / "bin" / "python"
    if not py.is_file():
        return f"no Python in {venv}; run 'make setup' (or pass --venv)"
    if not (venv / ".setup-done").is_file():
        return f"{venv} was never set up ('make setup'); make package would install into it (--allow-install)"
    probe = subprocess.run([str(py), "-c", "import PyInstaller"], capture_output=True)
    if probe.returncode != 0:
        return (f"PyInstaller is not installed in {venv}: packaging/build.sh would pip-install it there; "
                "install it yourself ('pip install \"pyinstaller>=6.10,<7\"') or pass --allow-install")
    return None


def tree_size(folder: Path) -> tuple[int, int, dict[str, int]]:
    """(bytes, files, bytes of each top-level entry of ``_internal/``) of the regular files under ``folder``."""
    total, n, parts = 0, 0, {}
    internal = folder / "_internal"
    for f in folder.rglob("*"):
        if f.is_file() and not f.is_symlink():
            size = f.stat().st_size
            total, n = total + size, n + 1
            if internal in f.parents:
                top = f.relative_to(internal).parts[0]
                parts[top] = parts.get(top, 0) + size
    return total, n, dict(sorted(parts.items(), key=lambda kv: -kv[1])[:8])


def _run(cmd, env, timeout) -> tuple[int, str, float]:
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        rc, out = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out = 124, f"timed out after {timeout} s: {exc}"
    return rc, out, time.perf_counter() - t0


def check_bundle(dist: Path, want_version: str | None, timeout: float = 600) -> dict:
    """Start the bundle at ``dist`` (a ``laa-studio`` folder) and check it; returns the checks."""
    exe = dist / "laa-studio"
    if not exe.is_file():
        return {"ok": False, "error": f"no bundle at {dist} (no laa-studio program)"}
    home = Path(tempfile.mkdtemp(prefix="laa-package-home-"))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(LAA_STUDIO_HOME=str(home), MPLCONFIGDIR=str(home / "mpl"), OMP_NUM_THREADS="1",
               **{f"XDG_{x}_HOME": str(home / f"xdg-{x}") for x in ("DATA", "CONFIG", "CACHE", "STATE")})
    checks = {}
    try:
        rc, out, dt = _run([str(exe), "--version"], env, timeout)
        checks["version"] = {"ok": rc == 0 and (want_version is None or want_version in out),
                             "rc": rc, "seconds": round(dt, 1), "output": out.strip()[-200:]}
        rc, out, dt = _run([str(exe), "info", "--json"], env, timeout)
        try:
            root = Path(json.loads(out[out.index("{"):])["install_root"]).resolve()
            inside = dist.resolve() in (root, *root.parents)
        except (ValueError, KeyError):
            root, inside = None, False
        checks["frozen"] = {"ok": rc == 0 and inside, "rc": rc, "install_root": str(root)}
        sc_out = home / "selfcheck"
        rc, out, dt = _run([str(exe), "--self-check", "--json", "--out", str(sc_out)], env, timeout)
        try:
            report = json.loads(out[out.index("{"):])
            steps = {s["name"]: s["ok"] for s in report["steps"]}
        except (ValueError, KeyError):
            steps = {}
        pdfs = list(sc_out.rglob("*.pdf")) if sc_out.is_dir() else []
        pdf_ok = bool(pdfs) and all(p.read_bytes()[:5] == b"%PDF-" for p in pdfs)
        checks["self_check"] = {"ok": rc == 0 and bool(steps) and all(steps.values()) and pdf_ok,
                                "rc": rc, "seconds": round(dt, 1), "steps": steps, "pdf": pdf_ok,
                                **({} if rc == 0 else {"output": out.strip()[-600:]})}
    finally:
        shutil.rmtree(home, ignore_errors=True)
    size, n, parts = tree_size(dist)
    info_file = dist / "BUILD_INFO.json"
    recorded = json.loads(info_file.read_text()).get("checks", {}) if info_file.is_file() else {}
    return {"ok": all(c["ok"] for c in checks.values()), "checks": checks, "bundle_bytes": size,
            "bundle_gib": round(size / 2**30, 2), "n_files": n,
            "largest_mib": {k: round(v / 2**20) for k, v in parts.items()}, "build_sh_checks": recorded}


def build(rev: str, venv: Path, timeout: float, keep: bool) -> dict:
    """Export ``rev``, run ``make package`` there with ``venv``, check the bundle; the result record."""
    work = Path(tempfile.mkdtemp(prefix="laa-package-"))
    try:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(work)], input=archive, check=True)
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], capture_output=True,
                                text=True).stdout.strip()
        version = subprocess.run([str(venv / "bin" / "python"), "-c",
                                  "import sys; sys.path.insert(0, sys.argv[1]); import laa_core; "
                                  "print(laa_core.__version__)", str(work)], capture_output=True,
                                 text=True).stdout.strip() or None
        env = {**os.environ, "PYTHONPATH": str(work), "PY": str(venv / "bin" / "python"),
               "BUILD_TIMEOUT": str(int(timeout))}
        stamp = venv / ".setup-done"
        cmd = ["make", "-C", str(work), "package", f"VENV={venv}", "-o", str(stamp)]
        cpu0, t0 = _children_cpu(), time.perf_counter()
        try:
            p = subprocess.run(["nice", "-n", "10", *cmd], env=env, capture_output=True, text=True,
                               timeout=timeout + 900)
            rc, log = p.returncode, p.stdout + p.stderr
        except subprocess.TimeoutExpired as exc:
            rc, log = 124, f"make package timed out: {exc}"
        wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
        out = {"rev": rev, "commit": commit, "make_package_rc": rc, "build_wall_s": round(wall),
               "build_cpu_s": round(cpu), "cores": os.cpu_count(), "load_avg_after": os.getloadavg()[0],
               "make_log_tail": log.strip()[-1500:]}
        out.update(check_bundle(work / "dist" / "laa-studio", version))
        out["ok"] = rc == 0 and out["ok"]
        if keep:
            out["kept"] = str(work)
        return out
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--build", action="store_true", help="build the bundle (5-20 min, 2.3 GB) and check it")
    mode.add_argument("--check-only", action="store_true", help="only check an existing bundle (--dist)")
    ap.add_argument("--rev", default="HEAD", help="revision to build (default HEAD)")
    ap.add_argument("--venv", type=Path, default=ROOT / ".venv", help="the venv that builds (default .venv)")
    ap.add_argument("--dist", type=Path, default=ROOT / "dist" / "laa-studio", help="bundle for --check-only")
    ap.add_argument("--timeout", type=float, default=2400, help="PyInstaller time limit, s (default 2400)")
    ap.add_argument("--allow-install", action="store_true",
                    help="let make package run 'make setup' / install PyInstaller into --venv")
    ap.add_argument("--keep", action="store_true", help="keep the exported tree and its bundle")
    args = ap.parse_args(argv)
    if not (args.build or args.check_only):
        print("bench_package: opt-in (a build takes 5-20 min and 2.3 GB): pass --build, or --check-only "
              "for an existing bundle; nothing was run")
        return 0
    if args.check_only:
        res = {"mode": "check-only", "dist": str(args.dist), **check_bundle(args.dist, None)}
    else:
        venv = args.venv.absolute()          # not resolved: a symlinked .venv stays what make sees
        why = refusal(venv, args.allow_install)
        if why:
            print(f"bench_package: refused: {why}", file=sys.stderr)
            return 2
        res = {"mode": "build", **build(args.rev, venv, args.timeout, args.keep)}
    res["when"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    if "error" not in res:
        RESULTS.parent.mkdir(exist_ok=True)
        RESULTS.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "make_log_tail"}, indent=1))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
