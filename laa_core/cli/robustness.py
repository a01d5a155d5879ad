"""``laa-studio robustness DIR``: how often a reader's ostium plane changes a patient's cluster."""
from __future__ import annotations

import sys
from pathlib import Path


def register(subparsers) -> None:
    r = subparsers.add_parser(
        "robustness", help="re-clip each LAA with its ostium plane shifted/tilted (the spread between readers), "
                           "place it in the saved clustering and report how often its cluster changes")
    r.add_argument("dir", type=Path, help="project folder (clustered; patients imported with their atrium)")
    r.add_argument("--shift", type=float, default=2.5, metavar="MM",
                   help="shift of the plane along its normal, both ways (default 2.5 mm)")
    r.add_argument("--tilt", type=float, default=10.0, metavar="DEG",
                   help="tilt of the plane about each of its two in-plane axes, both ways (default 10 degrees)")
    r.add_argument("--preset", default=None,
                   help="elastic preset (default: the clustering's; another one must match the clustering's)")
    r.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    r.add_argument("--json", dest="json_out", type=Path, default=None, metavar="OUT",
                   help="also write the full result as JSON")
    r.add_argument("--force", action="store_true", help="replace an existing JSON file")
    r.set_defaults(func=_run)


def _run(args) -> int:
    from laa_core.analysis import reader_robustness as rr
    from laa_core.cli.analysis import _open, _out_ok, _write_json
    from laa_core.cohort import jobs
    from laa_core.report.common import f3

    jobs.check_device(args.device)
    if args.json_out is not None:
        _out_ok(args.dir, args.json_out, args.force)
    rr.perturbations(args.shift, args.tilt)  # range check before any work

    def progress(fraction, message):
        print(f"\r{fraction * 100:5.1f}% {message:<60}", end="", file=sys.stderr, flush=True)

    with _open(args.dir) as project:
        rr.check_ready(project)
        res = rr.run(project, shift_mm=args.shift, tilt_deg=args.tilt, preset=args.preset,
                     match_fn=jobs.default_match_fn(), progress=progress, device=args.device)
        ids = list(res["patients"])
    print(file=sys.stderr)
    print(f"perturbations: {', '.join(res['perturbations'])} (preset {res['preset']})")
    for pid in ids:
        p = res["patients"][pid]
        vol = ("-" if p["max_abs_volume_change_ml"] is None else
               f"{f3(p['max_abs_volume_change_ml'])} mL ({p['max_abs_volume_change_pct']:.1f}%)")
        note = "" if p["baseline_agrees"] is not False else "  (unperturbed placement already differs)"
        fail = f", {p['n_failed']} could not be clipped" if p["n_failed"] else ""
        print(f"  {pid}: cluster {p['cluster']}, changed in {p['n_changed']} of "
              f"{p['n_perturbations'] - p['n_failed']}{fail}; largest volume change {vol}{note}")
    print(rr.summary_sentence(res))
    if args.json_out is not None:
        _write_json(args.json_out, res)
        print(f"wrote {args.json_out}")
    return 0
