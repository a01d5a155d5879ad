"""``laa-studio import-ct | import-atrium | clip | export``: from a CT or an atrium to the LAA."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from laa_core.measurements import format_measurements


def register(subparsers) -> None:
    c = subparsers.add_parser("import-ct", help="load a CT, segment the LA, clip the LAA, store it all")
    c.add_argument("dir", type=Path, help="project folder (created if missing)")
    c.add_argument("scan", type=Path, help="DICOM folder or volume file (.nii.gz .nrrd .mha)")
    c.add_argument("--id", required=True, help="pseudonymous patient ID")
    c.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    c.add_argument("--apex", type=float, nargs=3, metavar=("X", "Y", "Z"), help="LAA tip (mm), else automatic")
    c.add_argument("--series", default=None, metavar="UID",
                   help="DICOM series to use when the folder holds several (the error lists them)")
    c.add_argument("--replace", action="store_true",
                   help="replace the scan, segmentation, atrium, LAA and distances of an existing patient")
    c.add_argument("--json", action="store_true", help="print the result as JSON")
    c.set_defaults(func=_import_ct)

    a = subparsers.add_parser("import-atrium", help="clip the LAA from an existing atrium surface and store it")
    a.add_argument("dir", type=Path, help="project folder (created if missing)")
    a.add_argument("mesh", type=Path, help="closed atrium surface (.ply .stl .obj .vtk .vtp .off), mm")
    a.add_argument("--id", required=True, help="pseudonymous patient ID")
    a.add_argument("--apex", type=float, nargs=3, metavar=("X", "Y", "Z"), help="LAA tip (mm), else automatic")
    a.add_argument("--replace", action="store_true",
                   help="replace the atrium, ostium plane, LAA and distances of an existing patient")
    a.add_argument("--json", action="store_true", help="print the result as JSON")
    a.set_defaults(func=_import_atrium)

    k = subparsers.add_parser("clip", help="clip the stored atrium again with a given ostium plane")
    k.add_argument("dir", type=Path, help="project folder")
    k.add_argument("--id", required=True, help="patient ID")
    k.add_argument("--origin", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"), help="a point of the plane (mm)")
    k.add_argument("--normal", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                   help="plane normal, pointing into the LAA")
    k.add_argument("--json", action="store_true", help="print the result as JSON")
    k.set_defaults(func=_clip)

    e = subparsers.add_parser("export", help="write a patient's LAA, atrium, mask, plane or measurements")
    e.add_argument("dir", type=Path, help="project folder")
    who = e.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", help="patient ID")
    who.add_argument("--all", action="store_true", help="every patient (OUT must be a folder)")
    e.add_argument("--what", required=True, choices=("laa", "atrium", "mask", "plane", "measurements"))
    e.add_argument("--out", required=True, type=Path, help="file (suffix picks the format) or folder "
                                                            "(outside the project's database and arrays/)")
    e.add_argument("--force", action="store_true", help="replace an existing file")
    e.set_defaults(func=_export)


def _print_result(res: dict, as_json: bool) -> None:
    m = res["measurements"]
    if as_json:
        print(json.dumps({"patient_id": res["patient_id"], "plane": res["plane"], "measurements": m,
                          "apex_source": res.get("apex_source"), "confidence": res.get("confidence"),
                          "reason": res.get("reason"), "warnings": res.get("warnings", [])},
                         indent=2))
        return
    pl = res["plane"]
    print(f"patient {res['patient_id']}: LAA clipped ({pl['source']} plane at "
          f"{' '.join(f'{x:.1f}' for x in pl['origin'])} mm, normal {' '.join(f'{x:.3f}' for x in pl['normal'])})")
    if res.get("apex_source"):
        print(f"  LAA apex from: {res['apex_source']}")
    if res.get("confidence") is not None:
        print(f"  ostium confidence {res['confidence']:.2f}: {res.get('reason', '')}")
    for label, value in format_measurements(m):
        print(f"  {label:<32} {value}")
    for w in res.get("warnings", []):
        print(f"  warning: {w}")


def _pair_count(dir_, pid: str) -> int:
    from laa_core.cohort.store import DB_NAME, Project

    if not (Path(dir_) / DB_NAME).is_file():
        return 0
    with Project.open(dir_) as p:
        if pid not in p.patient_ids():
            return 0
        return sum(1 for r in p.pair_results() if pid in (r["source"], r["target"]))


def _guard_existing(dir_, pid: str, replace: bool, what: str) -> tuple[int, object]:
    """Refuse to overwrite an existing patient's data unless ``--replace``. Returns the patient's
    number of pair results now and a ``say()`` that prints what is lost ("replacing ..."): the
    pipeline calls it (``on_store``) only once the replacement is going to happen, after every
    check that could still refuse the import (a refusal replaces nothing)."""
    from laa_core.cohort.store import DB_NAME, Project

    def quiet():
        pass

    if not (Path(dir_) / DB_NAME).is_file():
        return 0, quiet
    with Project.open(dir_) as p:
        if pid not in p.patient_ids():
            return 0, quiet
        state = p.get_patient(pid).state
    n_pairs = _pair_count(dir_, pid)
    held = [k for k in ("scan", "mask_model", "mask_user", "atrium", "plane", "laa") if state.get(k)]
    if not held:
        return n_pairs, quiet
    lost = f"its {what}" + (f"; a changed LAA also deletes its {n_pairs} pair distances (recomputed by "
                            "'laa-studio distances')" if n_pairs else "")
    if not replace:
        raise ValueError(f"patient {pid} already exists (it has: {', '.join(held)}); pass --replace to "
                         f"replace {lost}, or choose another --id")

    def say():
        print(f"replacing {lost} of patient {pid}", file=sys.stderr)

    return n_pairs, say


def _say_recompute(dir_, pid: str, before: int) -> None:
    """After a replacement: how many of the patient's distances were deleted (to recompute)."""
    if before:
        gone = before - _pair_count(dir_, pid)
        print(f"{gone} of {pid}'s {before} pair distances deleted" + (
            f"; compute them again with 'laa-studio distances {dir_}'" if gone else " (the LAA did not change)"),
            file=sys.stderr)


def _end_progress_line() -> None:
    if sys.stderr.isatty():
        print(file=sys.stderr)


def _import_ct(args) -> int:
    from laa_core.cohort.jobs import check_device
    from laa_core.pipeline import check_apex, import_ct

    check_device(args.device)
    check_apex(args.apex)
    before, say = _guard_existing(args.dir, args.id, args.replace, "scan, segmentation, atrium, ostium plane, LAA "
                                                                "and measurements")

    def progress(f, msg):
        if sys.stderr.isatty():
            print(f"\r{100 * f:5.1f}% {msg:<60}", end="", file=sys.stderr, flush=True)

    res = import_ct(args.dir, args.scan, args.id, device=args.device, progress=progress, apex=args.apex,
                    series_uid=args.series, on_store=lambda: (_end_progress_line(), say()))
    if sys.stderr.isatty():
        print(file=sys.stderr)
    _print_result(res, args.json)
    _say_recompute(args.dir, args.id, before)
    return 0


def _import_atrium(args) -> int:
    from laa_core.io.mesh import load_mesh
    from laa_core.pipeline import check_apex, import_atrium

    check_apex(args.apex)
    mesh = load_mesh(args.mesh)  # a damaged file is refused before the project is touched
    before, say = _guard_existing(args.dir, args.id, args.replace, "atrium, ostium plane, LAA and measurements")
    _print_result(import_atrium(args.dir, args.id, mesh, apex=args.apex, on_store=say), args.json)
    _say_recompute(args.dir, args.id, before)
    return 0


def _clip(args) -> int:
    from laa_core.pipeline import reclip

    _print_result(reclip(args.dir, args.id, args.origin, args.normal), args.json)
    return 0


def _export(args) -> int:
    from laa_core.cohort.store import Project
    from laa_core.pipeline import export

    if args.all:
        if args.out.exists() and not args.out.is_dir():
            raise ValueError(f"--all writes one file per patient: give a folder for --out, not the file "
                             f"{args.out.name}")
        if args.out.suffix and not args.out.exists():
            raise ValueError(f"--all writes one file per patient: give a folder for --out, not {args.out.name}")
        with Project.open(args.dir) as p:
            ids = p.patient_ids()
            written, skipped = [], []
            for pid in ids:
                try:
                    written.append(export(p, pid, args.what, args.out, force=args.force))
                except ValueError as exc:
                    skipped.append(f"{pid}: {exc}")
        for w in written:
            print(w)
        for s in skipped:
            print(f"skipped {s}", file=sys.stderr)
        if not written:
            raise ValueError(f"nothing exported (first: {skipped[0]})" if skipped
                             else "the project has no patients to export")
        return 0
    print(export(args.dir, args.id, args.what, args.out, force=args.force))
    return 0
