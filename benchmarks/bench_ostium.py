"""The automatic ostium against a reader's planes, on every atrium we have and on variants.

    .venv/bin/python benchmarks/bench_ostium.py [--out benchmarks/results] [--quick] [--no-render] [--heldout]

Cases (the reader's planes are in benchmarks/ostium_reference.json; see its "about"):

- the shared atria (../shared/data/la_meshes): automatic, and from the apex landmark of
  kit_la_mri;
- the real CT (../shared/data/ct) through the CNN (``import_ct``): with the appendage label
  (the import's path) and from the surface alone;
- variants made here from four of them: a random rotation + translation, isotropic re-meshing
  (1.6 mm edges), scaling by 0.8, a hole punched 3 mm from the LAA tip, and the atrium with
  its appendage cut off and capped (must be refused);
- segmentation phantoms (``laa_core.segmentation.phantoms``, truth labels meshed): their own
  true ostium plane is the reference;
- ``--heldout``: variants made after the neck rules were set (:func:`heldout_cases`), to
  ``ostium_bench_heldout.md`` (renders, unless ``--no-render``, in ``ostium/heldout/``, not kept).

For each: the proposal's origin error (mm: its section centroid to the reader's origin), the
plane offset (mm: the reader's origin to the proposed plane, along its normal) and normal
angle (deg) against the reference,
the cut's volume, ostium diameters, depth, the confidence and what the import would do
(``ok``: cut within 6 mm / 30 deg; ``refused``; ``WRONG``: a cut kept that misses the
reference; for the no-appendage atria ``ok`` means refused). Prints a Markdown table and
writes it to ``ostium_bench.md``; renders each cut to ``ostium/<case>_<mode>.png`` (grey
atrium, orange LAA, blue proposed plane, green reader's plane; the repository keeps those of
the shared atria and the CT, the variants' are remade by a run). CPU seconds (time.process_time) on
the shared, loaded machine.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = Path(os.environ.get("LAA_SHARED_DATA", ROOT.parent / "shared" / "data"))
REF = json.loads((ROOT / "benchmarks" / "ostium_reference.json").read_text())
OK_MM, OK_DEG = 6.0, 30.0


def _rotation(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _seed(name: str, salt: int = 0) -> int:
    """A seed from a case name that is the same in every run (``hash`` of a str is not)."""
    return (zlib.crc32(name.encode()) + salt) % 1000


def _transform(mesh, ref, R=np.eye(3), t=np.zeros(3), scale=1.0):
    from laa_core.io.mesh import TriMesh

    out = TriMesh(scale * mesh.verts @ R.T + t, mesh.faces.copy())
    r = dict(ref)
    r["origin"] = (scale * np.asarray(ref["origin"]) @ R.T + t).tolist()
    r["normal"] = (np.asarray(ref["normal"]) @ R.T).tolist()
    if ref.get("apex") is not None:
        r["apex"] = (scale * np.asarray(ref["apex"]) @ R.T + t).tolist()
    return out, r


def _remesh(mesh, h=1.6):
    import pymeshlab

    from laa_core.io.mesh import TriMesh

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.verts, face_matrix=mesh.faces.astype(np.int32)))
    ms.meshing_isotropic_explicit_remeshing(iterations=4, targetlen=pymeshlab.PureValue(h))
    m = ms.current_mesh()
    return TriMesh(np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64))


def _tip_of(mesh, ref):
    """The LAA tip: the mesh vertex farthest from the reader's plane on its LAA side, near its axis."""
    d = (mesh.verts - np.asarray(ref["origin"])) @ np.asarray(ref["normal"])
    off = np.linalg.norm(np.cross(mesh.verts - np.asarray(ref["origin"]), np.asarray(ref["normal"])), axis=1)
    score = np.where(off < 25.0, d, -np.inf)
    return mesh.verts[int(np.argmax(score))]


def _punch_hole(mesh, point, radius=3.0):
    from laa_core.io.mesh import TriMesh
    from laa_core.surface.topology import compact

    c = mesh.verts[mesh.faces].mean(axis=1)
    keep = np.linalg.norm(c - point, axis=1) > radius
    return compact(TriMesh(mesh.verts, mesh.faces[keep]))


def _without_appendage(mesh, ref):
    """The atrium with its appendage cut off at the reader's plane and the hole capped."""
    from scipy.spatial import cKDTree

    from laa_core.io.mesh import TriMesh
    from laa_core.surface import Plane, clip_laa
    from laa_core.surface.topology import boundary_loops, cap_holes, compact, largest_component

    laa = clip_laa(mesh, Plane(ref["origin"], ref["normal"]), remesh=False)
    near = cKDTree(laa.verts).query(mesh.verts[mesh.faces].mean(axis=1))[0] < 0.5
    from laa_core.io.mesh_check import check_mesh

    body, _ = check_mesh(largest_component(compact(TriMesh(mesh.verts, mesh.faces[~near]))), repair=True)
    n_before = len(boundary_loops(mesh))
    loops = boundary_loops(body)
    # Cap only the new opening (the one nearest the reader's origin); keep the veins' cuts open.
    if len(loops) > n_before:
        o = np.asarray(ref["origin"])
        k = int(np.argmin([np.linalg.norm(body.verts[b].mean(axis=0) - o) for b in loops]))
        b = loops[k]
        verts = np.vstack([body.verts, body.verts[b].mean(axis=0)])
        faces = np.vstack([body.faces, np.stack([np.roll(b, -1), b, np.full(len(b), body.n_verts)], axis=1)])
        return TriMesh(verts, faces)
    return cap_holes(body)[0] if n_before == 0 else body


def evaluate(name, mesh, ref, apex=None, appendage_points=None, has_laa=True, out_dir=None, render=True,
             render_if=None):
    """One case: propose, clip, measure, judge as the import does; returns a row dict.

    ``render_if``: a predicate of the row; with it only the cuts it accepts are rendered."""
    from laa_core.surface import clip_laa, measure_laa, propose_plane
    from laa_core.surface.errors import SurfaceError
    from laa_core.surface.ostium import assess_cut

    from laa_core.surface.plausibility import prepare_atrium

    row = {"case": name, "mode": "apex" if apex is not None else ("label" if appendage_points is not None else "auto")}
    t0 = time.process_time()
    try:
        mesh, _ = prepare_atrium(mesh)  # as import-atrium does: refuse bad units, close holes
        plane = propose_plane(mesh, apex=apex, appendage_points=appendage_points)
        laa = clip_laa(mesh, plane)
        m = measure_laa(laa, plane)
        verdict = assess_cut(plane, m)
    except SurfaceError as exc:
        row.update({"cpu_s": round(time.process_time() - t0, 1), "result": "ok" if not has_laa else "refused",
                    "why": str(exc)[:110]})
        return row
    row["cpu_s"] = round(time.process_time() - t0, 1)
    row.update({"volume_ml": m["volume_ml"], "dmin": m["ostium_dmin_mm"], "dmax": m["ostium_dmax_mm"],
                "depth": m["depth_mm"], "conf": verdict["confidence"], "rule": plane.meta.get("rule", "")})
    if ref is not None and ref.get("normal") is not None:
        row["err_mm"] = float(np.linalg.norm(plane.origin - np.asarray(ref["origin"])))
        row["ang_deg"] = float(np.degrees(np.arccos(np.clip(abs(plane.normal @ np.asarray(ref["normal"])), -1, 1))))
        row["offset_mm"] = float(abs(plane.signed_distance(np.asarray(ref["origin"])[None])[0]))
    if verdict["refused"]:
        row["result"] = "ok" if not has_laa else "refused"
        row["why"] = verdict["reason"][:110]
    elif not has_laa:
        row["result"] = "WRONG"
        row["why"] = "cut kept on an atrium without an appendage"
    else:
        good = row.get("err_mm", 99) <= OK_MM and row.get("ang_deg", 99) <= OK_DEG
        row["result"] = ("ok" if good else "WRONG") + (" (unsure)" if verdict["unsure"] else "")
    if render and out_dir is not None and (render_if is None or render_if(row)):
        render_case(mesh, laa, plane, ref, out_dir / f"{name}_{row['mode']}.png", f"{name} ({row['mode']}) {row['result']}")
    return row


def render_case(atrium, laa, plane, ref, path, title):
    """2 x 2 off-screen views around the cut: whole atrium and close-ups from two sides."""
    from laa_core.render import ensure_offscreen

    ensure_offscreen()
    import pyvista as pv
    from scipy.spatial import cKDTree

    from laa_core.io.mesh import TriMesh

    near = cKDTree(laa.verts).query(atrium.verts[atrium.faces].mean(axis=1))[0] < 1.0
    body = TriMesh(atrium.verts, atrium.faces[~near]).to_pyvista()
    n = plane.normal
    a = np.array([0, 0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0, 0])
    s1 = np.cross(n, a)
    s1 /= np.linalg.norm(s1)
    s2 = np.cross(n, s1)
    focus = plane.origin
    far = 2.0 * np.ptp(atrium.verts, axis=0).max()
    close = 3.5 * max(np.ptp(laa.verts, axis=0).max(), 20.0)
    pl = pv.Plotter(off_screen=True, shape=(2, 2), window_size=(1200, 1000))
    views = [(s1, atrium.verts.mean(axis=0), far, n), (s2, focus, close, n), (s1, focus, close, n), (-n, focus, close, s1)]
    discs = [(plane.origin, plane.normal, "royalblue")]
    if ref is not None and ref.get("normal") is not None:
        discs.append((ref["origin"], ref["normal"], "green"))
    draw_views(pl, views, body, laa, discs, title, path)


def draw_views(pl, views, body, laa, discs, title, path):
    """Fill the 2 x 2 plotter ``pl``: per view ``(direction, focus, distance, up)`` the body (grey,
    see-through in the fourth), the LAA (orange) and each disc ``(origin, normal, colour)`` of
    22 mm radius; the title in the first; saved to ``path`` (PNG) and closed."""
    import pyvista as pv

    for k, (d, at, dist, up) in enumerate(views):
        pl.subplot(k // 2, k % 2)
        pl.add_mesh(body, color="lightgrey", smooth_shading=True, opacity=0.4 if k == 3 else 1.0)
        pl.add_mesh(laa.to_pyvista(), color="orange", smooth_shading=True)
        for origin, normal, colour in discs:
            pl.add_mesh(pv.Disc(center=origin, inner=0, outer=22, normal=normal, c_res=48), color=colour, opacity=0.5)
        if k == 0:
            pl.add_text(title, font_size=9)
        pl.camera.position = at + dist * d
        pl.camera.focal_point = at
        pl.camera.up = up
    path.parent.mkdir(parents=True, exist_ok=True)
    pl.screenshot(str(path))
    pl.close()


def shared_cases(quick=False):
    from laa_core.io.mesh import load_mesh

    for c in REF["cases"]:
        if not c["mesh"].startswith("la_meshes/"):
            continue
        if quick and c["case"] not in ("kit_la_mri", "kit_ssm_la_05", "asc2018_06SR5_la"):
            continue
        yield c["case"], load_mesh(SHARED / c["mesh"]), c


def ct_atrium(tmp: Path):
    """The real CT through the CNN: (atrium mesh, appendage label points, label apex)."""
    from laa_core.pipeline import import_ct
    from laa_core.surface.meshing import apex_from_labels, label_points

    res = import_ct(tmp / "ct_project", SHARED / "ct" / "cta_heart_crop.nii.gz", "CT")
    from laa_core.cohort.store import Project

    with Project.open(tmp / "ct_project") as p:
        mask = p.get_mask("CT", "model")
    return res["atrium"], label_points(mask), apex_from_labels(mask)


def phantom_cases(n):
    from laa_core.segmentation.phantoms import FAMILIES, make_phantom
    from laa_core.surface import mask_to_mesh
    from laa_core.surface.meshing import label_points

    for k in range(n):
        fam = FAMILIES[k % len(FAMILIES)]
        _, label, truth = make_phantom(300 + k, spacing=1.5, source="synthetic", family=fam)
        ref = {"origin": list(truth.meta["ostium_origin"]), "normal": list(truth.meta["ostium_normal"])}
        yield f"phantom_{300 + k}_{fam}", mask_to_mesh(label), ref, label_points(label)


def _hole_near_tip(mesh, ref, depth_mm=6.0, radius=5.0):
    """A wider hole than the standard variant's, ``depth_mm`` from the tip toward the ostium."""
    tip = _tip_of(mesh, ref)
    p = tip - depth_mm * np.asarray(ref["normal"])
    return _punch_hole(mesh, mesh.verts[int(np.argmin(np.linalg.norm(mesh.verts - p, axis=1)))], radius)


def heldout_cases(tmp: Path, n_phantoms: int = 12):
    """Variants not looked at while the rules were set: (name, mesh, ref, has_laa).

    Every shared atrium: another rotation + translation, quadric decimation to 4,000
    triangles (as the shipped fixture), re-meshing at 2.2 mm, scaling by 1.2 and a 5 mm hole
    6 mm from the tip; the real CT's atrium: the shipped decimated fixture, a rotation, a
    re-meshing; segmentation phantoms of seeds 400-411."""
    from laa_core.io.mesh import load_mesh
    from laa_core.surface.meshing import decimate

    for name, mesh, ref in shared_cases():
        R = _rotation(_seed(name, 7))
        yield f"{name}+rotated2", *_transform(mesh, ref, R, np.array([-60.0, 90.0, -150.0]))
        yield f"{name}+decimated4k", decimate(mesh, 4000), ref
        yield f"{name}+remeshed2.2", _remesh(mesh, 2.2), ref
        yield f"{name}+scaled1.2", *_transform(mesh, ref, scale=1.2)
        yield f"{name}+hole5mm", _hole_near_tip(mesh, ref), ref
    ref = next(c for c in REF["cases"] if c["case"] == "ct_cnn")
    yield "ct_fixture_decimated", load_mesh(ROOT / "tests" / "data" / "real_ct_atrium.vtp"), ref
    if (SHARED / "ct" / "cta_heart_crop.nii.gz").exists():
        atrium, _, _ = ct_atrium(tmp)
        yield "ct_cnn+rotated2", *_transform(atrium, ref, _rotation(_seed("ct_cnn", 7)), np.array([30.0, 10.0, -500.0]))
        yield "ct_cnn+remeshed2.2", _remesh(atrium, 2.2), ref
    from laa_core.segmentation.phantoms import FAMILIES, make_phantom
    from laa_core.surface import mask_to_mesh

    for k in range(n_phantoms):
        fam = FAMILIES[k % len(FAMILIES)]
        _, label, truth = make_phantom(400 + k, spacing=1.5, source="synthetic", family=fam)
        yield (f"phantom_{400 + k}_{fam}", mask_to_mesh(label),
               {"origin": list(truth.meta["ostium_origin"]), "normal": list(truth.meta["ostium_normal"])})


def table(rows) -> str:
    head = ("| case | mode | result | origin err mm | plane offset mm | normal deg | volume mL | ostium min/max mm | depth mm "
            "| confidence | rule | CPU s | note |")
    lines = [head, "|" + "---|" * 13]

    def f(r, k, fmt="{:.1f}"):
        return fmt.format(r[k]) if r.get(k) is not None else ""

    for r in rows:
        dd = f"{r['dmin']:.1f} / {r['dmax']:.1f}" if "dmin" in r else ""
        lines.append(f"| {r['case']} | {r['mode']} | {r['result']} | {f(r, 'err_mm')} | {f(r, 'offset_mm')} | {f(r, 'ang_deg', '{:.0f}')} | "
                     f"{f(r, 'volume_ml', '{:.2f}')} | {dd} | {f(r, 'depth')} | {f(r, 'conf', '{:.2f}')} | "
                     f"{r.get('rule', '')} | {r['cpu_s']} | {r.get('why', '')} |")
    return "\n".join(lines)


def main():
    import tempfile

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--quick", action="store_true", help="three atria, no phantoms, fewer variants")
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--phantoms", type=int, default=8)
    ap.add_argument("--heldout", action="store_true",
                    help="the held-out variants instead (ostium_bench_heldout.md, renders in ostium/heldout/)")
    ap.add_argument("--start-at", default=None, help="with --heldout: skip the cases before this one (resume)")
    args = ap.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    out_dir = args.out / "ostium"
    render = not args.no_render
    rows = []

    def add(row):
        rows.append(row)
        print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)

    variants_of = ("kit_la_mri", "asc2018_06SR5_la", "kit_ssm_la_05", "kit_ssm_la_07")
    if args.heldout:
        with tempfile.TemporaryDirectory() as tmp:
            for name, mesh, ref in heldout_cases(Path(tmp)):
                if args.start_at is not None and name != args.start_at and not rows:
                    continue
                add(evaluate(name, mesh, ref, out_dir=out_dir / "heldout", render=render))
        _write(args.out / "ostium_bench_heldout.md", "Ostium benchmark, held-out variants (--heldout)", rows)
        return
    for name, mesh, ref in shared_cases(args.quick):
        add(evaluate(name, mesh, ref, out_dir=out_dir, render=render))
        if name == "kit_la_mri":
            apex = np.array([float(x) for x in (SHARED / "la_meshes" / "kit_la_mri_laa_apex.csv")
                             .read_text().splitlines()[1].split(",")[1:]])
            add(evaluate(name, mesh, ref, apex=apex, out_dir=out_dir, render=render))
        if name not in variants_of:
            continue
        tip = _tip_of(mesh, ref)
        R = _rotation(_seed(name))
        m2, r2 = _transform(mesh, ref, R, np.array([120.0, -40.0, 300.0]))
        add(evaluate(f"{name}+rotated", m2, r2, out_dir=out_dir, render=render))
        if args.quick:
            continue
        add(evaluate(f"{name}+remeshed", _remesh(mesh), ref, out_dir=out_dir, render=render))
        m3, r3 = _transform(mesh, ref, scale=0.8)
        add(evaluate(f"{name}+scaled0.8", m3, r3, out_dir=out_dir, render=render))
        add(evaluate(f"{name}+hole_at_tip", _punch_hole(mesh, tip), ref, out_dir=out_dir, render=render))
        add(evaluate(f"{name}+hole_at_tip", _punch_hole(mesh, tip), ref, apex=tip, out_dir=out_dir, render=render))
        add(evaluate(f"{name}-no_laa", _without_appendage(mesh, ref), None, has_laa=False, out_dir=out_dir,
                     render=render))
    if (SHARED / "ct" / "cta_heart_crop.nii.gz").exists():
        ref = next(c for c in REF["cases"] if c["case"] == "ct_cnn")
        with tempfile.TemporaryDirectory() as tmp:
            atrium, pts, apex = ct_atrium(Path(tmp))
        add(evaluate("ct_cnn", atrium, ref, apex=apex, appendage_points=pts, out_dir=out_dir, render=render))
        add(evaluate("ct_cnn", atrium, ref, out_dir=out_dir, render=render))
    if not args.quick:
        for name, mesh, ref, pts in phantom_cases(args.phantoms):
            add(evaluate(name, mesh, ref, out_dir=out_dir, render=render))
    _write(args.out / "ostium_bench.md", "Ostium benchmark (benchmarks/bench_ostium.py)", rows)


def _write(path: Path, title: str, rows) -> None:
    text = table(rows)
    print(text)
    with_laa = [r for r in rows if not r["case"].endswith("-no_laa")]
    n_ok = sum(r["result"].startswith("ok") for r in with_laa)
    n_wrong = sum(r["result"].startswith("WRONG") for r in rows)
    n_ref = sum(r["result"] == "refused" for r in with_laa)
    summary = (f"\n{len(rows)} cases: {n_ok} of {len(with_laa)} with an appendage cut within {OK_MM:g} mm / "
               f"{OK_DEG:g} deg, {n_ref} refused, {n_wrong} wrong (a cut kept that misses, or one kept on an "
               f"atrium without an appendage).")
    print(summary)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# {title}\n\n" + text + "\n" + summary + "\n")


if __name__ == "__main__":
    main()
