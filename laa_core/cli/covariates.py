"""``laa-studio covariates DIR``: per-patient clinical fields (import/export CSV, user fields).

Values are never printed: the command reports counts only (they are sensitive).
"""
from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "covariates", help="clinical covariates per patient: import/export CSV keyed by patient_id, user fields",
        description="Without an option: list the fields and how many patients have data for each. "
                    "Options combine in this order: --define, --remove-field, --import, --export.")
    p.add_argument("dir", type=Path, help="project folder")
    p.add_argument("--import", dest="import_csv", type=Path, default=None, metavar="FILE.csv",
                   help="import values (header: patient_id and field names); all rows checked, all or nothing")
    p.add_argument("--export", dest="export_csv", type=Path, default=None, metavar="FILE.csv",
                   help="write every patient's values (empty cells: not recorded); a template if none yet")
    p.add_argument("--force", action="store_true", help="with --export: replace an existing file")
    p.add_argument("--define", action="append", default=[], metavar="NAME:KIND[:DETAIL]",
                   help="add a user field: lvef:number:0-100, nyha:number:1-4:int, smoker:yesno, "
                        "rhythm:category:sinus|af (repeatable; with --import, in the same transaction)")
    p.add_argument("--remove-field", action="append", default=[], metavar="NAME",
                   help="delete a user field and all its values")
    p.add_argument("--stats", action="store_true",
                   help="print the per-cluster table and the tests of association for the latest clustering "
                        "(totals per cluster only)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from laa_core.cohort import covariates as cov
    from laa_core.cohort.store import Project

    defs = [cov.parse_field_spec(s) for s in args.define]
    with Project.open(args.dir) as project:
        for name in args.remove_field:
            n = cov.remove_field(project, name)
            print(f"removed field {name} ({n} values)")
        if args.import_csv is not None:
            s = cov.import_csv(project, args.import_csv, define=defs)
            extra = f"; new fields: {', '.join(s.defined)}" if s.defined else ""
            print(f"imported {args.import_csv.name}: {s.rows} patients, {s.values_set} values set, "
                  f"{s.values_cleared} cleared, columns {', '.join(s.columns) or 'none'}{extra}")
        else:
            for f in defs:
                cov.define_field(project, f)
                print(f"field {f.name}: {f.kind}, {f.describe()}")
        if args.export_csv is not None:
            n = cov.export_csv(project, args.export_csv, force=args.force)
            print(f"exported {n} patients to {args.export_csv}")
        if args.stats:
            _print_stats(project)
        elif args.import_csv is None and args.export_csv is None and not defs and not args.remove_field:
            n_pat = len(project.patient_ids())
            counts = cov.counts(project)
            print(f"{'field':<20} {'kind':<9} {'with data':>9}  allowed")
            for f in cov.fields(project):
                print(f"{f.name:<20} {f.kind:<9} {counts[f.name]:>4}/{n_pat:<4}  {f.describe()}")
    return 0


def _print_stats(project) -> None:
    from laa_core.analysis.covariate_stats import project_covariates
    from laa_core.report.covariates import effect_text, fmt_p, note_text, summary_rows

    stats = project_covariates(project)
    clusters = [str(c) for c in stats["clusters"]]
    n = stats["n_patients"]
    head = ["field"] + [f"cluster {c} (n={stats['sizes'][c]})" for c in clusters] + [f"all (n={n})"]
    rows, empty = summary_rows(stats)
    _print_table(head, rows)
    if empty:
        print(f"no data: {', '.join(empty)}")
    print()
    tests = [[f["label"], f["test"].get("test") or "not tested", fmt_p(f["test"].get("p")), effect_text(f["test"]),
              f"{f['n_with_data']}/{n}", note_text(f["test"])] for f in stats["fields"] if f["n_with_data"]]
    _print_table(["field", "test", "p", "effect size", "with data", "note"], tests)
    lm = stats["logistic"]
    print()
    if lm["fitted"]:
        print(f"logistic model of prior stroke/TIA adjusted for CHA2DS2-VASc ({lm['n']} patients, {lm['events']} "
              f"events, reference cluster {lm['reference']}): {lm['cluster_test']} p = {fmt_p(lm['cluster_p'])}")
        for t in lm["terms"]:
            print(f"  {t['term']}: odds ratio {t['odds_ratio']:.2f} (95% CI {t['ci_low']:.2f}-{t['ci_high']:.2f}), "
                  f"p = {fmt_p(t['p'])}")
    else:
        print(f"logistic model of prior stroke/TIA not fitted: {lm['reason']}")
    print()
    print(stats["p_value_sentence"])


def _print_table(head, rows) -> None:
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) if rows else len(str(h)) for i, h in enumerate(head)]
    print("  ".join(str(h).ljust(w) for h, w in zip(head, widths)))
    for r in rows:
        print("  ".join(str(v).ljust(w) for v, w in zip(r, widths)))
