"""``laa-studio cluster``, ``laa-studio place`` and ``laa-studio report``."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    c = subparsers.add_parser("cluster", help="cluster the cohort from its distance matrix (MDS, K-means, "
                                              "agglomerative) and store the run")
    c.add_argument("dir", type=Path, help="project folder")
    c.add_argument("--k", default="auto",
                   help="number of clusters, or a rule: 'auto' (default: the knee of the inertia curve), "
                        "'knee', 'elbow' (the paper's rule), 'silhouette', 'gap'")
    c.add_argument("--method", choices=("kmeans", "agglomerative"), default="kmeans",
                   help="whose labels become the cohort's clusters (default kmeans, as the paper)")
    c.add_argument("--kmax", type=int, default=8, help="largest K of the inertia curve (default 8)")
    c.add_argument("--runs", type=int, default=100, help="K-means runs (default 100)")
    c.add_argument("--seed", type=int, default=0, help="first K-means seed (default 0)")
    c.add_argument("--dims", type=int, default=2, help="MDS dimension m (default 2, as the paper)")
    c.add_argument("--bootstrap", type=int, default=100, metavar="N",
                   help="bootstrap resamples for the cluster stability, plus leave-one-out (default 100; "
                        "0 skips the stability)")
    c.add_argument("--preset", default=None, help="use the distances of this elastic preset "
                                                  "(default: the project's preset)")
    c.add_argument("--json", dest="json_out", type=Path, default=None, metavar="OUT",
                   help="also write the full result as JSON")
    c.add_argument("--force", action="store_true", help="replace an existing JSON file")
    c.set_defaults(func=_cluster)

    p = subparsers.add_parser("place", help="place a new LAA against the clustered cohort (the cohort is "
                                            "not changed)")
    p.add_argument("dir", type=Path, help="project folder (clustered)")
    p.add_argument("mesh", type=Path, help="the new LAA mesh file (clipped at the ostium, mm)")
    p.add_argument("--landmarks", default="20", metavar="N|all",
                   help="match against all members ('all') or at most N members: the medoids + "
                        "farthest-point samples in the MDS map (default 20; N at least the number of "
                        "clusters and the MDS dimension + 1)")
    p.add_argument("--preset", default=None, help="elastic preset (default: the clustering's)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--json", dest="json_out", nargs="?", const="-", default=None, metavar="OUT",
                   help="print the result as JSON (or write it to OUT)")
    p.add_argument("--force", action="store_true", help="replace an existing JSON file")
    p.set_defaults(func=_place)

    f = subparsers.add_parser("references", help="place the reference library of the four conventional "
                                                 "morphologies against the clustered cohort (elastic distances)")
    f.add_argument("dir", type=Path, help="project folder (clustered)")
    f.add_argument("--per-family", type=int, default=2, metavar="N",
                   help="reference shapes per morphology (default 2)")
    f.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    f.set_defaults(func=_references)

    r = subparsers.add_parser("report", help="write the cohort report, or one patient's report, as PDF")
    r.add_argument("dir", type=Path, help="project folder (clustered)")
    r.add_argument("--out", type=Path, required=True, help="output PDF")
    r.add_argument("--force", action="store_true", help="replace an existing PDF")
    r.add_argument("--patient", default=None, metavar="ID", help="one patient's report instead of the cohort's")
    r.add_argument("--include-name", action="store_true",
                   help="print the patient's name if one was entered (default: pseudonymous ID only)")
    r.add_argument("--placement", type=Path, default=None, metavar="JSON",
                   help="for a patient outside the clustering: the JSON of `laa-studio place --json OUT`")
    r.add_argument("--date", default=None, help="the date printed (default: the clustering run's date)")
    r.add_argument("--covariates", action="store_true",
                   help="add the clinical covariates pages (per-cluster table and tests; sensitive, off by default)")
    r.set_defaults(func=_report)


def _open(dir_):
    from laa_core.cohort.store import Project

    return Project.open(dir_)


def _out_ok(dir_, out, force: bool, suffix: str | None = None) -> Path:
    """Check an output file of these commands before any work: not the project's own files, not a
    folder, not over an existing file without ``--force``."""
    from laa_core.cohort.store import protected_paths
    from laa_core.io.files import check_output

    out = Path(out)
    if suffix and out.suffix.lower() != suffix and not out.is_dir():
        raise ValueError(f"{out.name}: the output is written as {suffix}; give a {suffix} file name")
    return check_output(out, force=force, protected=protected_paths(dir_, out=out))


def _write_json(out: Path, data: dict) -> None:
    from laa_core.io.files import atomic_write

    text = json.dumps(data, indent=1, sort_keys=True)
    atomic_write(out, lambda tmp: tmp.write_text(text))


def _key(project, preset):
    if preset is None:
        key = project.current_key()
        preset = project.get_setting("preset", "laa")
    else:
        from laa_core.elastic.presets import preset_key

        key = preset_key(preset)
    return key, preset


def _cluster(args) -> int:
    import numpy as np

    from laa_core.analysis import AnalysisError, MissingStepError, analyse, use_method

    from laa_core.analysis.choose_k import RULES

    k = (args.k if args.k == "auto" or args.k in RULES
         else _int(args.k, "--k", "'auto' or a rule name (" + ", ".join(RULES) + ")"))
    if args.json_out is not None:
        _out_ok(args.dir, args.json_out, args.force)
    with _open(args.dir) as project:
        key, preset = _key(project, args.preset)
        if key is None:
            raise MissingStepError(f"the elastic engine is not available to find the project's distances; "
                                   f"pass --preset or install LAA Studio completely")
        ids, D, _ = project.distance_matrix(key)
        if len(ids) < 3:
            raise MissingStepError(f"{args.dir} has {len(ids)} patients with an LAA mesh; clustering needs "
                                   "at least 3")
        missing = int(np.sum(~np.isfinite(D[np.triu_indices(len(ids), 1)])))
        if missing:
            raise MissingStepError(f"{missing} of {len(ids) * (len(ids) - 1) // 2} patient pairs have no distance "
                                   f"(preset {preset}); run `laa-studio distances {args.dir}` first")
        result = analyse(D, ids, k=k, kmax=args.kmax, n_runs=args.runs, seed=args.seed, m=args.dims)
        result = use_method(result, D, args.method)
        if args.bootstrap < 0:
            raise AnalysisError(f"--bootstrap must be 0 or more, got {args.bootstrap}")
        if args.bootstrap:
            from laa_core.analysis.stability import stability

            result["stability"] = stability(D, result, n_boot=args.bootstrap, seed=args.seed)
        result["key"] = key
        result["preset"] = preset
        run_id = project.save_clustering(result)
    result["run_id"] = run_id
    _print_cluster_summary(result)
    if args.json_out is not None:
        _write_json(args.json_out, result)
        print(f"wrote {args.json_out}")
    return 0


def _print_cluster_summary(r: dict) -> None:
    from laa_core.analysis.choose_k import k_method_label
    from laa_core.report.common import f3, interval

    print(f"clustering run {r['run_id']}: {r['n']} patients, K = {r['k']} ({k_method_label(r)}), "
          f"labels from {r.get('method', 'kmeans')}")
    print(f"  MDS stress (Kruskal stress-1): {f3(r['stress'])}")
    rules = r.get("k_rules") or {}
    if rules.get("choices"):
        from laa_core.analysis.choose_k import RULE_LABELS

        print("  K by each rule: " + ", ".join(f"{RULE_LABELS[n]} {k if k is not None else 'n/a'}"
                                               for n, k in rules["choices"].items()))
        if rules.get("disagreement"):
            print(f"  note: {rules['disagreement']}")
    from laa_core.analysis.stability import reliability

    stab = r.get("stability")
    if stab:
        print("  stability (bootstrap Jaccard per cluster): " +
              ", ".join(f"cluster {c} {v:.2f}" for c, v in stab["cluster"].items()))
    for w in reliability(r, stab)["warnings"]:
        if w != (rules.get("disagreement") or None):
            print(f"  warning: {w}")
    km, ag = r["kmeans"], r["agglomerative"]
    print(f"  {'score':<20} {'K-means median (95% of runs); mean':<34} agglomerative")
    for name, label in (("silhouette", "silhouette"), ("calinski_harabasz", "Calinski-Harabasz"),
                        ("davies_bouldin", "Davies-Bouldin")):
        print(f"  {label:<20} {interval(km[name]):<34} {f3(ag[name])}")
    print(f"  ARI {interval(r['ari'])}   NMI {interval(r['nmi'])}")
    for c in sorted(r["medoids"], key=int):
        members = [i for i, v in r["labels"].items() if str(v) == c]
        print(f"  cluster {c}: {len(members)} members, medoid {r['medoids'][c]}")


def _int(text, what, keyword):
    try:
        return int(text)
    except ValueError:
        from laa_core.analysis import AnalysisError

        raise AnalysisError(f"{what} must be an integer or {keyword}, got {text!r}") from None


def _landmarks(text: str, result: dict | None) -> int | None:
    """``--landmarks``: None for 'all', else N checked against the clustering: at least one landmark
    per cluster (the medoids) and the MDS dimension + 1 (to place a point in the map)."""
    from laa_core.analysis import AnalysisError

    if text.strip().lower() == "all":
        return None
    n = _int(text, "--landmarks", "'all'")
    if result:
        k = len(result.get("medoids", {}))
        mds = result.get("mds") or {}
        m = len(next(iter(mds.values()))) if mds else 2
        need = max(k, m + 1)
        if n < need:
            raise AnalysisError(f"--landmarks {n} is too few: the clustering has {k} clusters in a {m}-D map, "
                                f"so at least {need} landmarks are needed (or 'all')")
    elif n < 1:
        raise AnalysisError(f"--landmarks must be a positive integer or 'all', got {n}")
    return n


def _place(args) -> int:
    from laa_core.analysis import place
    from laa_core.cli.project import _check
    from laa_core.cohort import jobs

    jobs.check_device(args.device)
    if args.json_out not in (None, "-"):
        _out_ok(args.dir, args.json_out, args.force)
    with _open(args.dir) as project:
        latest = project.latest_clustering()
    landmarks = _landmarks(args.landmarks, latest)
    # The checks of 'project add': a mesh in metres or x1000, or a whole atrium, is refused here too.
    mesh, notes = _check(args.mesh, repair=True)
    for note in notes:
        print(f"note: {args.mesh.name}: {note}", file=sys.stderr)
    quiet = args.json_out == "-"

    def progress(fraction, message):
        if not quiet:
            print(f"\r{fraction * 100:5.1f}% {message:<40}", end="", file=sys.stderr, flush=True)

    with _open(args.dir) as project:
        out = place(project, mesh, preset=args.preset, max_landmarks=landmarks,
                    match_fn=jobs.default_match_fn(), progress=progress, device=args.device)
    if not quiet:
        print(file=sys.stderr)
    from laa_core.cli.project import file_token

    out["mesh_file"] = file_token(args.mesh)  # pseudonymous: the file's name may hold a patient's name
    if args.json_out == "-":
        print(json.dumps(out, indent=1, sort_keys=True))
        return 0
    from laa_core.report.common import f3

    print(f"nearest cluster: {out['cluster']} (confidence {f3(out['confidence'])}), MDS position "
          f"({', '.join(f3(v) for v in out['position'])}), matched against {len(out['landmarks'])} members")
    for c in sorted(out["medoid_distances"], key=int):
        print(f"  distance to the medoid of cluster {c}: {f3(out['medoid_distances'][c])}")
    if args.json_out is not None:
        _write_json(Path(args.json_out), out)
        print(f"wrote {args.json_out}")
    return 0


def _references(args) -> int:
    from laa_core.analysis import AnalysisError
    from laa_core.analysis.references import compute_references, family_label, nearest
    from laa_core.cohort import jobs

    if args.per_family < 1:
        raise AnalysisError(f"--per-family must be at least 1, got {args.per_family}")

    def progress(fraction, message):
        print(f"\r{fraction * 100:5.1f}% {message:<40}", end="", file=sys.stderr, flush=True)

    with _open(args.dir) as project:
        rec = compute_references(project, match_fn=jobs.default_match_fn(), n_per_family=args.per_family,
                                 progress=progress, device=args.device)
        result = project.latest_clustering()
    print(file=sys.stderr)
    near = nearest(result, rec)
    for c, v in near["clusters"].items():
        print(f"cluster {c}: nearest conventional morphology {family_label(v['family'])} "
              f"(mean distance {v['mean_distance']:.3f}; a reference, not a diagnosis)")
    return 0


def _report(args) -> int:
    from laa_core.io.files import atomic_write
    from laa_core.report import build_cohort_report, build_patient_report

    final = _out_ok(args.dir, args.out, args.force, suffix=".pdf")
    placement = None
    if args.placement is not None:
        try:
            placement = json.loads(Path(args.placement).read_text())
        except ValueError as exc:
            raise ValueError(f"{args.placement.name} is not the JSON of 'laa-studio place --json OUT' ({exc})") from None
    with _open(args.dir) as project:
        if args.patient is None:
            if args.include_name or args.placement:
                print("note: --include-name and --placement apply to patient reports only", file=sys.stderr)
            atomic_write(final, lambda tmp: build_cohort_report(project, tmp, date=args.date,
                                                                covariates=args.covariates))
        else:
            if args.covariates:
                print("note: --covariates applies to the cohort report only", file=sys.stderr)
            atomic_write(final, lambda tmp: build_patient_report(
                project, args.patient, tmp, include_name=args.include_name, date=args.date, placement=placement))
    print(f"wrote {final}")
    return 0
