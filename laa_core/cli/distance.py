"""``laa-studio distance A B``: the elastic H2 shape distance between two meshes."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("distance", help="elastic H2 shape distance between two surface meshes",
                              description="Relaxed elastic matching of mesh A onto mesh B (both in mm); "
                                          "prints d(A, B) = sqrt(path energy).")
    p.add_argument("source", help="source mesh file (.ply .stl .obj .vtk .vtp .off)")
    p.add_argument("target", help="target mesh file")
    p.add_argument("--json", action="store_true", help="print a JSON object instead of the bare distance")
    p.add_argument("--preset", default="laa", help="parameter preset (laa, test); default laa")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="compute device")
    p.add_argument("--dtype", default=None, choices=("float32", "float64"), help="floating point precision")
    p.add_argument("--no-align", action="store_true", help="skip the rigid pre-alignment")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--path-out", metavar="FILE.npz", default=None,
                   help="save the geodesic path (path (T+1,n,3), faces (f,3)) to this .npz file")
    p.add_argument("--force", action="store_true", help="replace an existing --path-out file")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from laa_core.elastic import get_preset, match
    from laa_core.io.mesh import load_mesh

    from laa_core.cohort.jobs import check_device
    from laa_core.io.files import atomic_write, check_output
    from laa_core.io.mesh_check import check_mesh, fit_face_budget

    preset = get_preset(args.preset)  # unknown names raise ValueError -> one-line error
    check_device(args.device)
    out = None
    if args.path_out:
        from laa_core.cohort.store import protected_paths

        out = args.path_out if str(args.path_out).endswith(".npz") else f"{args.path_out}.npz"
        out = check_output(out, force=args.force, protected=protected_paths(out=out))
    meshes = []
    for path in (args.source, args.target):
        # The repairs 'project add' makes (duplicate / degenerate faces, orientation): the matcher
        # counts a duplicated face twice (a copy of a cup with 50 faces twice: 70 instead of 3.3).
        mesh, report = check_mesh(load_mesh(path), repair=True, name=Path(path).name)
        mesh, note = fit_face_budget(mesh)
        for n in list(report.repairs) + ([note] if note else []):
            print(f"note: {Path(path).name}: {n}", file=sys.stderr)
        meshes.append(mesh)
    def progress(fraction, message):  # long matches say where they are (stderr; stdout stays the result)
        if sys.stderr.isatty():
            print(f"\r{100 * fraction:5.1f}% {message[:60]:<60}", end="", file=sys.stderr, flush=True)

    res = match(*meshes, preset=preset, device=args.device, dtype=args.dtype, align=not args.no_align,
                seed=args.seed, progress=progress)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    if out is not None:
        atomic_write(out, lambda tmp: np.savez_compressed(tmp, path=res.path, faces=res.faces,
                                                          distance=res.distance))
    if args.json:
        d = res.to_dict()
        d.update(source=str(args.source), target=str(args.target), preset=preset.name)
        d["params"].pop("preset", None)
        print(json.dumps(d))
    else:
        print(f"{res.distance:.6g}")
        if not res.converged:
            print("warning: the optimisation did not fully converge", file=sys.stderr)
    return 0
