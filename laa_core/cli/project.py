"""``laa-studio project create|add|list`` and ``laa-studio distances``: the cohort store from a shell."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("project", help="create a cohort project, add LAA meshes, list patients")
    sub = p.add_subparsers(dest="project_command", metavar="ACTION")
    sub.required = True

    c = sub.add_parser("create", help="create an empty project folder")
    c.add_argument("dir", type=Path, help="project folder (created)")
    c.set_defaults(func=_create)

    a = sub.add_parser("add", help="add one patient per LAA mesh file (checked first)")
    a.add_argument("dir", type=Path, help="project folder")
    a.add_argument("meshes", type=Path, nargs="+", metavar="MESH", help="LAA mesh files (.ply .stl .obj .vtk .vtp .off)")
    a.add_argument("--id", dest="ids", action="append", default=None, metavar="ID",
                   help="patient ID (one per mesh, in order; default LAA-0001, LAA-0002, ...)")
    a.add_argument("--no-repair", action="store_true", help="reject meshes that need repair instead of repairing them")
    a.set_defaults(func=_add)

    ck = sub.add_parser("check", help="check a project: database integrity, missing or damaged array files, "
                                      "stale results")
    ck.add_argument("dir", type=Path, help="project folder")
    ck.add_argument("--quick", action="store_true", help="skip reading every geodesic path file")
    ck.add_argument("--remove-stale", action="store_true",
                    help="delete pair results computed on an LAA mesh that changed since (recomputed by "
                         "'laa-studio distances')")
    ck.set_defaults(func=_check_cmd)

    bk = sub.add_parser("backup", help="copy a project (a consistent snapshot, safe while it is in use)")
    bk.add_argument("dir", type=Path, help="project folder")
    bk.add_argument("--out", type=Path, default=None, metavar="FOLDER",
                    help="new folder for the copy (default: DIR-backup-YYYYmmdd-HHMMSS beside DIR)")
    bk.set_defaults(func=_backup_cmd)

    ls = sub.add_parser("list", help="patients and their state")
    ls.add_argument("dir", type=Path, help="project folder")
    ls.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ls.set_defaults(func=_list)

    d = subparsers.add_parser("distances", help="compute every missing pairwise distance of a project (resumable)")
    d.add_argument("dir", type=Path, help="project folder")
    d.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    d.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    d.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (tcp://host:port) to run the pairs on a cluster")
    d.add_argument("--preset", default=None,
                   help="elastic preset (default: the project's preset, else laa; 'test' is fast and coarse)")
    d.add_argument("--retry-failed", action="store_true", help="compute failed pairs again")
    d.add_argument("--quiet", action="store_true", help="no progress line")
    d.set_defaults(func=_distances)


def _create(args) -> int:
    from laa_core.cohort.store import Project

    Project.create(args.dir).close()
    print(f"created project {args.dir}")
    return 0


def _check(path: Path, repair: bool):
    """Load and check one mesh file: ``(mesh, notes)``; raises MeshError/ProjectError naming the file.

    Meshes above the elastic engine's face budget are decimated to it (a note says so).
    """
    from laa_core.cohort.store import ProjectError, validate_mesh
    from laa_core.io.mesh import MeshError, load_mesh
    from laa_core.io import mesh_check
    from laa_core.io.mesh_check import check_mesh, fit_face_budget
    from laa_core.surface.plausibility import ImportCheckError, check_laa, enforce

    mesh = load_mesh(path)
    try:
        fixed, report = check_mesh(mesh, repair=repair)
        if not repair and report.problems:
            raise MeshError(f"{'; '.join(report.problems)} (run without --no-repair to repair)")
        if fixed.n_faces > mesh_check.LAA_FACE_BUDGET:
            print(f"{path.name}: {fixed.n_faces} faces, above the elastic engine's budget of "
                  f"{mesh_check.LAA_FACE_BUDGET}: decimating (this can take a minute)", file=sys.stderr)
        mesh, notes = fit_face_budget(fixed)
        notes = list(report.repairs) + ([notes] if notes else [])
        validate_mesh(mesh, path.name)
        notes += enforce(check_laa(mesh))  # units, closed surface / whole atrium, holes
    except (MeshError, ProjectError, ImportCheckError) as exc:
        msg = str(exc)
        raise MeshError(msg if msg.startswith(f"{path.name}: ") else f"{path.name}: {msg}") from None
    return mesh, notes


def file_token(path: Path) -> str:
    """A pseudonymous token for a source file (a hash of its content): the store never records a
    file's name or folder, which may hold a patient's name."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return "file-" + h.hexdigest()[:12]


def _add(args) -> int:
    from laa_core.cohort.store import Project, ProjectError

    if args.ids is not None and len(args.ids) != len(args.meshes):
        raise ProjectError(f"{len(args.ids)} --id given for {len(args.meshes)} meshes; give one --id per mesh "
                           "or none")
    rejected = 0
    with Project.open(args.dir) as project:
        if project.read_only:
            raise ProjectError(f"the project {args.dir} is read-only; copy it to a writable folder to add patients")
        for i, path in enumerate(args.meshes):
            try:
                mesh, notes = _check(path, repair=not args.no_repair)
            except ValueError as exc:
                msg = str(exc)
                msg = msg[len(path.name) + 2:] if msg.startswith(f"{path.name}: ") else msg
                print(f"rejected {path}: {msg}", file=sys.stderr)
                rejected += 1
                continue
            try:
                pid = project.add_patient(args.ids[i] if args.ids else None,
                                          meta={"source": file_token(path)})
            except ProjectError as exc:
                print(f"rejected {path}: {exc}", file=sys.stderr)
                rejected += 1
                continue
            try:
                project.set_mesh(pid, "laa", mesh)
            except ValueError as exc:
                project.remove_patient(pid)
                print(f"rejected {path}: {exc}", file=sys.stderr)
                rejected += 1
                continue
            extra = f" ({'; '.join(notes)})" if notes else ""
            print(f"added {pid}: {path.name}, {mesh.n_verts} vertices, {mesh.n_faces} faces{extra}")
    if rejected and len(args.meshes) > 1:
        print(f"{rejected} of {len(args.meshes)} meshes rejected (the others were added)", file=sys.stderr)
    return 2 if rejected else 0


def _check_cmd(args) -> int:
    from laa_core.cohort.store import Project

    with Project.open(args.dir, allow_damaged=True) as project:
        damage = list(project.damage)
        if args.remove_stale and not damage:
            print(f"removed {project.remove_stale_pairs()} stale pair results")
        problems = damage or project.check(deep=not args.quick)
        orphans = [] if damage else project.orphan_files()
        n_patients = len(project.patient_ids()) if not damage else None
        ro = project.read_only
    for p in problems:
        print(f"problem: {p}")
    if orphans:
        print(f"note: {len(orphans)} array files no row points to (left by an interrupted write); they are "
              "harmless and removed by the next clean-up")
    if ro:
        print(f"note: {args.dir} is read-only (opened read-only)")
    if problems:
        how = ("restore project.sqlite from a backup ('laa-studio project backup' copies a project)" if damage
               else "set the affected meshes again or remove those patients, then recompute their distances")
        raise ValueError(f"{args.dir}: {len(problems)} problems found; {how}")
    print(f"{args.dir}: ok ({n_patients} patients; database, array files and results checked)")
    return 0


def _backup_cmd(args) -> int:
    from datetime import datetime

    from laa_core.cohort.store import Project

    dest = args.out or args.dir.resolve().parent / f"{args.dir.resolve().name}-backup-" \
        f"{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    with Project.open(args.dir, allow_damaged=True) as project:
        if project.damage:
            print(f"warning: {args.dir} is damaged; the copy keeps the damage (restore an older backup "
                  "if you have one)", file=sys.stderr)
        info = project.backup(dest)
    print(f"backed up {args.dir} to {info['dest']} ({info['files']} array files, "
          f"{info['bytes'] / 1e6:.1f} MB)")
    if info["missing"]:
        raise ValueError(f"{len(info['missing'])} array files the database refers to are missing and were not "
                         "copied; run 'laa-studio project check' on the project")
    return 0


_COLS = ("scan", "mask_model", "mask_user", "reviewed", "atrium", "plane", "laa", "distances")


def _list(args) -> int:
    from laa_core.cohort.store import Project

    with Project.open(args.dir) as project:
        if project.read_only:
            print(f"note: {args.dir} is read-only: opened read-only (nothing can be changed)", file=sys.stderr)
        patients = project.patients()
        info = project.mesh_sizes("laa")
        if args.json:
            print(json.dumps([{"id": p.id, "created": p.created, "state": p.state,
                               "laa_vertices": info.get(p.id, (None,))[0]} for p in patients], indent=2))
            return 0
        if not patients:
            print(f"{args.dir}: no patients yet (add LAA meshes with 'laa-studio project add {args.dir} MESH...')")
            return 0
        head = ["patient", "LAA verts"] + list(_COLS)
        rows = [[p.id, str(info.get(p.id, ("-",))[0])] + ["yes" if p.state[c] else "-" for c in _COLS]
                for p in patients]
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
        print("  ".join(h.ljust(w) for h, w in zip(head, widths)))
        for r in rows:
            print("  ".join(v.ljust(w) for v, w in zip(r, widths)))
        print(f"{len(patients)} patients")
    return 0


def _distances(args) -> int:
    from laa_core.cohort.jobs import format_progress

    tty = sys.stderr.isatty()

    def progress(done, total, eta, message):
        if args.quiet:
            return
        line = format_progress(done, total, eta, message)
        if tty:
            sys.stderr.write("\r\033[K" + line[:200])
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    import signal
    import threading

    def _term(signum, frame):  # a polite kill (SIGTERM) stops like Ctrl-C: finished pairs are kept
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _term)
    else:
        old_term = None
    try:
        return _run(args, progress, tty)
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


def _run(args, progress, tty) -> int:
    from laa_core.cohort.jobs import run_distances
    from laa_core.cohort.store import Project

    preset = args.preset
    if preset is None:  # the project's own preset (a name, or frozen parameters as in the demo)
        with Project.open(args.dir) as project:
            preset = project.get_setting("preset", "laa")
    name = preset.get("name", "custom") if isinstance(preset, dict) else preset
    resume = f"laa-studio distances {args.dir}" + (f" --preset {args.preset}" if args.preset else "")
    try:
        summary = run_distances(args.dir, workers=args.workers, device=args.device, scheduler=args.scheduler,
                                preset=preset, progress=progress, retry_failed=args.retry_failed)
    except KeyboardInterrupt:
        if tty:
            sys.stderr.write("\n")
        print(f"interrupted: the pairs finished so far are stored; resume with: {resume}", file=sys.stderr)
        return 130
    if tty and not args.quiet:
        sys.stderr.write("\n")
    print(f"{summary['computed']} pairs computed ({summary['ok']} ok, {summary['failed']} failed) in "
          f"{summary['seconds']:.1f} s; {summary['total'] - summary['pending']}/{summary['total']} done "
          f"for preset {name} (key {summary['key']})")
    poor = summary.get("poor_fit") or []
    if poor:
        shown = "; ".join(f"{p['source']} -> {p['target']} ({p['why']})" for p in poor[:5])
        print(f"{len(poor)} pair(s) fit poorly (the path ends short of the target): {shown}"
              + (" ..." if len(poor) > 5 else ""), file=sys.stderr)
    if summary["failed"]:
        print(f"failed pairs are kept with their message; retry them with: {resume} --retry-failed",
              file=sys.stderr)
    if summary["pending"]:
        print(f"{summary['pending']} pairs still missing; resume with: {resume}", file=sys.stderr)
        return 1
    return 0
