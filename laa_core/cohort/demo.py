"""The demo cohort: a small project of synthetic LAAs with every distance precomputed.

Build it (slow: it runs the elastic engine on every ordered pair; resumable)::

    python -m laa_core.cohort.demo build resources/demo [--preset laa] [--n-per-family 4] [--n-verts 1200]

Open it: :func:`demo_project_path` copies the shipped project into the user's data folder on
first use (so the shipped copy is never modified) and returns the copy's folder.

Contents: ``n_per_family`` shapes of each family of :mod:`laa_core.synthetic` (patients
``LAA-0001``...; ``meta`` holds the true ``family`` and ``seed``), each with its LAA mesh, its
ostium plane and (when :mod:`laa_core.surface` is there) its measurements; every ordered pair at
the build preset; and one clustering run (:func:`laa_core.analysis.analyse`) when available.
To keep the folder small (< 15 MB), geodesic paths are kept (float32) only for the pairs whose
source was added before the target (one direction per pair); ``Project.load_path`` returns None
for the other direction.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from laa_core import env
from laa_core.cohort.covariates import DEMO_FILE, load_synthetic_demo
from laa_core.cohort.store import DB_NAME, Project, ProjectError
from laa_core.elastic.presets import get_preset



def shipped_demo_dir() -> Path:
    """The shipped demo project folder (``resources/demo`` of the installation)."""
    other = env.get(env.DEMO_DIR)
    if other:
        return Path(other)
    here = Path(__file__).resolve()
    for base in (here.parents[2], Path(getattr(sys, "_MEIPASS", here.parents[2]))):
        cand = base / "resources" / "demo"
        if (cand / DB_NAME).is_file():
            return cand
    return here.parents[2] / "resources" / "demo"


def _tag(root: Path) -> str:
    h = hashlib.sha1()
    with open(root / DB_NAME, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:12]


def demo_project_path(data_dir=None, source=None, refresh: bool = False) -> Path:
    """The folder of a private copy of the demo project (made on first use); open it with Project.open.

    data_dir: where copies live (default: the user's data folder, ``laa_core.system.user_dir``).
    source: the shipped demo folder (default :func:`shipped_demo_dir`). A new shipped demo (a
    different database) gets a new copy; ``refresh=True`` replaces the copy with a fresh one.
    """
    src = Path(source) if source is not None else shipped_demo_dir()
    if not (src / DB_NAME).is_file():
        raise ProjectError(f"the demo project is not installed (no {src / DB_NAME}); build it with "
                           "'python -m laa_core.cohort.demo build resources/demo'")
    if data_dir is None:
        from laa_core.system import user_dir

        data_dir = user_dir("data")
    dest = Path(data_dir) / "demo" / f"demo-{_tag(src)}"
    if (dest / DB_NAME).is_file() and not refresh:
        load_synthetic_demo(dest, src / DEMO_FILE)
        return dest
    tmp = dest.with_name(dest.name + f".tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("*.sqlite-wal", "*.sqlite-shm", "README.md",
                                                           ".tmp-*"))
    if dest.exists():
        shutil.rmtree(dest)
    os.replace(tmp, dest)
    load_synthetic_demo(dest, src / DEMO_FILE)   # synthetic covariates: into the copy, never the shipped file
    return dest


def _measure(mesh, origin, normal):
    from laa_core.surface import Plane, measure_laa

    try:
        return measure_laa(mesh, Plane(origin=origin, normal=normal))
    except Exception:  # noqa: BLE001 - measurements are a bonus of the demo, never a blocker
        return None


def build(out_dir, n_per_family: int = 4, n_verts: int = 1200, preset="laa", workers: int = 2, seed: int = 0,
          match_fn=None, progress=None, keep_all_paths: bool = False) -> dict:
    """Build (or resume building) the demo project in ``out_dir``; returns a summary dict.

    Work happens in ``<out_dir>.building`` (rerunning resumes it); when every pair is done the
    folder replaces ``out_dir``. ``n_verts``: vertices per LAA (about). ``preset``: elastic preset.
    """
    from laa_core.analysis import analyse
    from laa_core.cohort.jobs import run_distances
    from laa_core.synthetic import make_cohort

    out = Path(out_dir)
    work = out.with_name(out.name + ".building")
    if isinstance(preset, str):
        # freeze the preset's parameters: the demo keeps matching its key even if a preset is retuned
        preset = get_preset(preset).to_dict()
    t0 = time.monotonic()
    if not (work / DB_NAME).is_file():
        shutil.rmtree(work, ignore_errors=True)
        with Project.create(work) as p:
            for name, family, mesh in make_cohort(n_per_family, seed=seed, n_verts=n_verts):
                pid = p.add_patient(meta={"family": family, "synthetic": name, "seed": int(mesh.meta["seed"])})
                p.set_mesh(pid, "laa", mesh)
                origin, normal = mesh.meta["ostium_origin"], mesh.meta["ostium_normal"]
                p.set_plane(pid, origin, normal, source="auto")
                m = _measure(mesh, origin, normal)
                if m:
                    p.set_measurements(pid, m)
            p.set_setting("preset", preset)
            p.set_setting("demo", {"n_per_family": n_per_family, "n_verts": n_verts, "seed": seed,
                                   "preset": preset.get("name") if isinstance(preset, dict) else preset})
    summary = run_distances(work, workers=workers, preset=preset, match_fn=match_fn, progress=progress)
    if summary["pending"]:
        raise ProjectError(f"{summary['pending']} demo pairs are still missing; run the build again to resume")
    key = summary["key"]
    with Project.open(work) as p:
        order = {pid: i for i, pid in enumerate(p.laa_ids())}
        if not keep_all_paths:
            p.drop_paths([(r["source"], r["target"]) for r in p.pair_results(key)
                          if order[r["source"]] > order[r["target"]]], key)
        clustering = None
        if p.latest_clustering() is None:
            # K by the elbow, run 1 in the paper's 2-D MDS map, run 2 (the latest, shown first) in
            # 3-D: in the plane the elbow rule cannot single out four equal clusters (docs/ANALYSIS.md)
            ids, D, _ = p.distance_matrix(key)
            for m in (2, 3):
                if m == 3 and len(ids) < 6:
                    break
                result = analyse(D, ids, k="auto", m=m)
                result["key"] = key
                clustering = p.save_clustering(result)
        problems = p.check()
        if problems:
            raise ProjectError(f"the demo project has problems: {problems}")
        p.remove_orphan_files(min_age_s=0)
    _compact(work / DB_NAME)
    if out.exists():
        # files shipped beside the project (the synthetic covariates CSV) are not rebuilt: keep them
        for extra in out.iterdir():
            if extra.is_file() and not extra.name.startswith(DB_NAME) and extra.name != "README.md" \
                    and not (work / extra.name).exists():
                shutil.copy2(extra, work / extra.name)
        shutil.rmtree(out)
    os.replace(work, out)
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    result = {**summary, "clustering_run": clustering, "bytes": size, "build_seconds": time.monotonic() - t0,
              "dir": str(out)}
    write_readme(out, result)
    return result


def standin_demo(folder=None) -> Path:
    """A small demo project for an installation without the shipped one (made once, then reused).

    Six synthetic LAAs of :mod:`laa_core.synthetic` whose distances come from the fast stand-in
    matcher (:func:`laa_core.cohort.standin.fake_match`: simple shape descriptors, *not* elastic
    H2 distances); the project's ``demo_note`` setting says so. ``folder``: default a folder in
    the system's temporary directory.
    """
    from laa_core.cohort.standin import fake_match

    folder = Path(folder) if folder else Path(tempfile.gettempdir()) / "laa-studio-standin-demo"
    if not (folder / DB_NAME).is_file():
        build(folder, n_per_family=2, n_verts=300, preset="test", workers=1, match_fn=fake_match)
        with Project.open(folder) as p:
            p.set_setting("demo_note", "Stand-in demo: descriptor distances, not elastic H2.")
    return folder


def _ari(patients, run) -> float:
    """Adjusted Rand index between a clustering run's labels and the patients' true families."""
    from sklearn.metrics import adjusted_rand_score

    labels = run.get("labels")
    if isinstance(labels, dict):
        labels = [labels.get(x.id) for x in patients]
    return float(adjusted_rand_score([x.meta.get("family") for x in patients], list(labels)))


def _fit_lines(rows) -> list[str]:
    """README lines on how close the paths' ends got to their targets (results that record it)."""
    from laa_core.elastic.result import poor_fit

    fits = [r["params"]["fit"]["mean_mm"] for r in rows if (r.get("params") or {}).get("fit")]
    if not fits:
        return []
    poor = [f"{r['source']} -> {r['target']}" for r in rows if poor_fit(r)]
    return [f"- Fit: the path ends {np.median(fits):.2f} mm from its target (median of the mean surface distance; "
            f"worst {max(fits):.2f} mm); {len(poor)} pair(s) fit poorly"
            + (f" ({', '.join(poor[:8])}{' ...' if len(poor) > 8 else ''})." if poor else ".")]


def write_readme(out, summary: dict) -> Path:
    """Describe a built demo folder in ``<out>/README.md`` (what it holds, how it was made)."""
    out = Path(out)
    with Project.open(out) as p:
        pats = p.patients()
        cfg = p.get_setting("demo", {})
        preset = p.get_setting("preset")
        sizes = p.mesh_sizes()
        key = p.current_key()
        rows = p.pair_results(key)
        runs = [p.get_clustering(c["run_id"]) for c in p.clusterings()]
    fams: dict = {}
    for x in pats:
        fams.setdefault(x.meta.get("family", "?"), []).append(x.id)
    secs = [r["seconds"] for r in rows if r["seconds"]]
    name = preset.get("name") if isinstance(preset, dict) else preset
    lines = [
        "# The demo cohort",
        "",
        "A ready-made LAA Studio project of synthetic left atrial appendages (`laa_core.synthetic`) with",
        "every pairwise elastic distance precomputed. `laa-studio --demo` opens a private copy",
        "(`laa_core.cohort.demo.demo_project_path()`); this folder itself is never modified.",
        "",
        f"- {len(pats)} patients, {cfg.get('n_per_family')} per family: "
        + "; ".join(f"{f}: {', '.join(ids)}" for f, ids in fams.items()),
        f"- LAA meshes of {min(v for v, _ in sizes.values())}-{max(v for v, _ in sizes.values())} vertices "
        f"(target {cfg.get('n_verts')}), seed {cfg.get('seed')}; ostium planes and measurements stored.",
        f"- Distances: all {len(rows)} ordered pairs at the elastic preset `{name}` (key `{key}`; the",
        "  preset's parameters are frozen in the project's `preset` setting).",
        f"  {sum(r['status'] == 'ok' for r in rows)} ok, {sum(r['status'] == 'failed' for r in rows)} failed; "
        f"{(sum(secs) / len(secs) if secs else 0):.0f} s per match on average (wall time of one match in its worker, one torch thread).",
        *_fit_lines(rows),
        "- The symmetric matrix is the mean of the two directions (docs/METHOD.md §4).",
        "- Geodesic paths (float32) are stored for one direction of each pair (source added before the",
        "  target) to keep the folder small; `Project.load_path` returns None for the other direction.",
        f"- Clustering ({len(runs)} runs stored): " + "; ".join(
            f"run {r['run_id']}: MDS m = {r.get('m')}, K = {r.get('k')} ({r.get('k_method')}), agreement with the true families "
            f"ARI {_ari(pats, r):.2f}" for r in runs) + (" (the latest is shown first)." if runs else "none."),
        f"- Size: {summary.get('bytes', 0) / 1e6:.1f} MB.",
        "",
        "Rebuild (resumable; run it niced in the background):",
        "",
        f"    python -m laa_core.cohort.demo build resources/demo --n-per-family {cfg.get('n_per_family')} "
        f"--n-verts {cfg.get('n_verts')} --preset {name}",
        "",
    ]
    if name != "laa":
        lines[-4:-4] = ["Why not `laa`: on the shared 2-core build machine one pair of 1,200-vertex LAAs took about",
                        "50 s with `laa` against 20 s with `test` (one thread, machine moderately loaded), and about 3 min",
                        "with `laa` under heavier load; 800 vertices and the coarser `test` preset made the demo buildable in the time",
                        "available. Rebuild with `--preset laa` on a quiet machine (or a GPU) for production numbers.",
                        ""]
    path = out / "README.md"
    path.write_text("\n".join(lines))
    return path


def _compact(db: Path) -> None:
    """Checkpoint the WAL into the database file and vacuum it (one self-contained file to ship)."""
    con = sqlite3.connect(db)
    try:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        con.execute("VACUUM")
    finally:
        con.close()
    for suffix in ("-wal", "-shm"):
        Path(str(db) + suffix).unlink(missing_ok=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m laa_core.cohort.demo", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build (or resume building) the demo project")
    b.add_argument("dir", type=Path)
    b.add_argument("--n-per-family", type=int, default=4)
    b.add_argument("--n-verts", type=int, default=1200)
    b.add_argument("--preset", default="laa")
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--seed", type=int, default=0)
    c = sub.add_parser("path", help="print the folder of the user's copy of the demo (made on first use)")
    c.add_argument("--refresh", action="store_true")
    args = ap.parse_args(argv)
    if args.cmd == "path":
        print(demo_project_path(refresh=args.refresh))
        return 0
    from laa_core.cohort.jobs import format_progress

    def progress(done, total, eta, msg):
        print(format_progress(done, total, eta, msg), flush=True)

    import signal

    def _term(signum, frame):  # SIGTERM stops like Ctrl-C; the finished pairs are kept
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    try:
        s = build(args.dir, n_per_family=args.n_per_family, n_verts=args.n_verts, preset=args.preset,
                  workers=args.workers, seed=args.seed, progress=progress)
    except KeyboardInterrupt:
        print("interrupted: finished pairs are kept; run the same command again to resume", file=sys.stderr)
        return 130
    print(f"demo built in {s['dir']}: {s['total']} pairs ({s['failed']} failed), "
          f"{s['bytes'] / 1e6:.1f} MB, clustering run {s['clustering_run']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
