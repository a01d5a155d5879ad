"""A third frozen held-out set for the ostium (issue 12, session 6): free-form warps, other remeshers.

    .venv/bin/python benchmarks/bench_ostium_heldout3.py [--write-reference] [--render all|bad|none]

Made before the session's changes to the method, its reference planes written to
``benchmarks/ostium_reference.json`` (``"heldout3"``) before the method ran on it; run once
at the start (today's code, "before") and once at the end. Not used for tuning. The
operations are ones that neither ``bench_ostium.py`` (rigid moves, uniform scaling, one
re-meshing density, quadric decimation, one hole) nor ``bench_ostium_heldout2.py`` (bends,
axis-aligned anisotropic scaling, radial swelling, pymeshlab isotropic re-meshing, Taubin
smoothing, quadric decimation, holes at the tip / half-way / on the body) uses:

- a **free-form warp**: a sum of Gaussian radial-basis displacements
  ``f(p) = p + sum_k a_k exp(-|p - c_k|^2 / (2 s_k^2))`` (centres on the surface, one of them
  near the reader's origin so the neck itself is deformed; the amplitudes are capped so
  that the displacement's gradient stays below 0.35 and the map is one-to-one);
- a **shear** (an affine map ``I + S``, ``S`` off-diagonal 0.08-0.18 in a random frame);
- **other remeshers**: VTK's ``vtkDecimatePro`` (topology kept, 40-70 % fewer triangles),
  VTK's windowed-sinc smoothing, pymeshlab's Loop subdivision (of a 5,000-triangle
  quadric-decimated copy) followed by Laplacian smoothing, pymeshlab's quadric edge collapse to 2,500-4,000
  triangles (coarser than any earlier set) followed by butterfly subdivision;
- **other holes**: one on the body 6-14 mm proximal of the reader's plane (near the neck),
  three to six small ones (1.5-3 mm) scattered on the body, a 3.5-5 mm one on the
  appendage's side a quarter to a third of its depth beyond the reader's plane.

Each base atrium (the nine shared atria and the shipped real-CT fixture) gets five
variants (``rbf_decpro``, ``rbf_sinc_neckhole``, ``loop_lap_holes``, ``coarse_butterfly_shear``,
``rbf_tip_sidehole``); four atria have their appendage cut off and capped, then warped
(they must be refused); ten segmentation phantoms of seeds 500-509 (never used before)
get a free-form warp each, their true ostium carried with it.

The reference plane moves with the warp: origin -> f(origin), normal -> J^-T n (J the warp's
Jacobian at the origin by central differences, :meth:`bench_ostium_heldout2.Warp.plane`);
remeshing, smoothing and holes keep it. A run checks the recomputed planes against the
stored ones (the set is frozen). Results: ``results/ostium_bench_heldout3.md``, renders
(``--render bad``: only cuts that are not ok) in ``results/ostium/heldout3/``.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_ostium as B  # noqa: E402
import bench_ostium_heldout2 as H2  # noqa: E402

REF_PATH = ROOT / "benchmarks" / "ostium_reference.json"
#: Largest gradient norm of the free-form displacement (dimensionless): below 1 the map is
#: one-to-one; 0.35 bends the surface clearly (a 35 % local stretch) without folding it.
MAX_GRAD = 0.35


def _rng(name: str) -> np.random.Generator:
    return H2.seeded_rng("heldout3", name)


def rbf(centres, amps, sigmas):
    """Gaussian radial-basis displacement field as a point map (mm -> mm); the amplitudes
    are scaled down together if the summed gradient bound exceeds :data:`MAX_GRAD`."""
    c, a, s = (np.asarray(x, float) for x in (centres, amps, sigmas))
    bound = float(np.sum(np.linalg.norm(a, axis=1) / (s * np.sqrt(np.e))))  # max |grad| of each term
    if bound > MAX_GRAD:
        a = a * (MAX_GRAD / bound)

    def f(p):
        d2 = ((p[:, None, :] - c[None]) ** 2).sum(axis=2)
        w = np.exp(-d2 / (2 * s[None] ** 2))
        return p + w @ a
    return f


def random_rbf(mesh, rng, n, sigma, amp, near=None, near_mm=15.0):
    centres = mesh.verts[rng.choice(mesh.n_verts, size=n, replace=False)].copy()
    if near is not None:
        centres[0] = np.asarray(near) + rng.uniform(-near_mm, near_mm, size=3)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    amps = dirs * rng.uniform(*amp, size=(n, 1))
    return rbf(centres, amps, rng.uniform(*sigma, size=n))


def shear(center, rng):
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    S = np.zeros((3, 3))
    i, j = rng.choice(3, size=2, replace=False)
    S[i, j] = rng.choice([-1, 1]) * rng.uniform(0.08, 0.18)
    k = 3 - i - j
    S[k, i] = rng.choice([-1, 1]) * rng.uniform(0.08, 0.18)
    A = Q @ (np.eye(3) + S) @ Q.T
    return lambda p: center + (p - center) @ A.T


def _vtk(mesh, name, **calls):
    """``mesh`` through the VTK filter ``vtk.<name>`` configured by ``calls`` (method name ->
    argument, or None for a method without one), triangulated and cleaned, its largest
    component."""
    import pyvista as pv
    import vtk

    from laa_core.io.mesh import TriMesh
    from laa_core.surface.topology import largest_component

    f = getattr(vtk, name)()
    for method, arg in calls.items():
        getattr(f, method)() if arg is None else getattr(f, method)(arg)
    f.SetInputData(mesh.to_pyvista())
    f.Update()
    out = pv.wrap(f.GetOutput()).triangulate().clean()
    return largest_component(TriMesh.from_pyvista(out))


def decimate_pro(mesh, reduction):
    return _vtk(mesh, "vtkDecimatePro", SetTargetReduction=reduction, PreserveTopologyOn=None,
                BoundaryVertexDeletionOff=None, SplittingOff=None)


def sinc_smooth(mesh, passband):
    return _vtk(mesh, "vtkWindowedSincPolyDataFilter", SetNumberOfIterations=15, SetPassBand=passband,
                BoundarySmoothingOff=None, NonManifoldSmoothingOn=None, NormalizeCoordinatesOn=None)


def _clean(mesh):
    from laa_core.io.mesh_check import check_mesh
    from laa_core.surface.topology import largest_component

    m, _ = check_mesh(mesh, repair=True)
    return largest_component(m)


def _coarse_butterfly(mesh, n_faces):
    """pymeshlab's quadric edge collapse to ``n_faces`` triangles (topology kept), then one
    step of butterfly subdivision (an interpolating scheme: the coarse vertices stay), then
    the repairs of an import (:func:`_clean`)."""
    import pymeshlab

    from laa_core.io.mesh import TriMesh

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.verts, face_matrix=mesh.faces.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(n_faces), preservetopology=True,
                                                preserveboundary=True, planarquadric=True)
    ms.meshing_surface_subdivision_butterfly(iterations=1)
    m = ms.current_mesh()
    return _clean(TriMesh(np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64)))


def without_appendage(mesh, ref):
    """The atrium with its appendage removed along the reader's plane, as one clean opening
    capped by a fan (``bench_ostium._without_appendage`` deletes the faces near the clipped
    LAA and leaves the shared atria torn, 29-42 small holes, which the import refuses as a
    torn surface before the appendage search is reached: not a test of the search).

    The vertices beyond the plane connected (through such vertices) to the tip are the
    appendage; the faces touching them go, and the new loop (the one nearest the reader's
    origin) is capped. Returns None when the removal leaves more than one new loop."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from laa_core.io.mesh import MeshError, TriMesh
    from laa_core.surface.topology import compact, largest_component

    o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
    beyond = (mesh.verts - o) @ n > 0
    e = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    e = e[beyond[e[:, 0]] & beyond[e[:, 1]]]
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(mesh.n_verts,) * 2)
    _, lab = connected_components(g, directed=False)
    tip = int(np.argmin(np.linalg.norm(mesh.verts - B._tip_of(mesh, ref), axis=1)))
    laa = beyond & (lab == lab[tip])
    body = largest_component(compact(TriMesh(mesh.verts, mesh.faces[~laa[mesh.faces].any(axis=1)])))
    from laa_core.surface.topology import boundary_loops

    try:
        n0, loops = len(boundary_loops(mesh)), boundary_loops(body)
    except MeshError:
        return None
    if len(loops) != n0 + 1:
        return None
    b = loops[int(np.argmin([np.linalg.norm(body.verts[lp].mean(axis=0) - o) for lp in loops]))]
    verts = np.vstack([body.verts, body.verts[b].mean(axis=0)])
    faces = np.vstack([body.faces, np.stack([np.roll(b, -1), b, np.full(len(b), body.n_verts)], axis=1)])
    return TriMesh(verts, faces)


def _holes_on_body(mesh, o, tip, k, rng, r=(1.5, 3.0)):
    """``k`` holes of radius ``r`` mm on the body, 30 mm (or the farthest tenth) from the
    origin, the tip and the openings; a hole that would pinch the boundary (touching another
    at a vertex) is drawn again."""
    from laa_core.io.mesh import MeshError
    from laa_core.surface.topology import boundary_loops

    for _ in range(k):
        for _try in range(20):
            m = B._punch_hole(mesh, H2._far_vertex(mesh, [o, tip], 30.0, rng), float(rng.uniform(*r)))
            try:
                boundary_loops(m)
            except MeshError:
                continue
            mesh = m
            break
    return mesh


def _vertex_at(mesh, o, n, lo, hi, rng, max_off=25.0):
    """A random vertex at signed distance ``lo..hi`` mm from the plane (o, n), within ``max_off`` of o."""
    d = (mesh.verts - o) @ n
    off = np.linalg.norm(mesh.verts - o, axis=1)
    cand = np.flatnonzero((d >= lo) & (d <= hi) & (off <= max_off))
    if not cand.size:
        cand = np.argsort(np.abs(d - 0.5 * (lo + hi)) + 0.1 * off)[:20]
    return mesh.verts[int(rng.choice(cand))]


def phantom_with_truth(seed: int, family: str):
    """A segmentation phantom's surface (its labels meshed at 1.5 mm voxels) and its true
    ostium: ``(mesh, origin (3,) mm, unit normal (3,))``."""
    from laa_core.segmentation.phantoms import make_phantom
    from laa_core.surface import mask_to_mesh

    _, label, truth = make_phantom(seed, spacing=1.5, source="synthetic", family=family)
    o, n = np.asarray(truth.meta["ostium_origin"], float), np.asarray(truth.meta["ostium_normal"], float)
    return mask_to_mesh(label), o, n


def cases():
    """(name, mesh, ref dict with origin/normal or None, has_laa)."""
    for name, mesh, ref in H2.bases():
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        c = mesh.verts.mean(axis=0)
        tip = B._tip_of(mesh, ref)
        depth = float((tip - o) @ n)

        rng = _rng(name + "rbf_decpro")
        w = H2.Warp().add(random_rbf(mesh, rng, 6, (18, 30), (2.5, 5.0), near=o)).add(H2.rigid(rng))
        red = float(rng.uniform(0.4, 0.7))
        yield (f"{name}~rbf_decpro{int(100 * red)}", H2._apply(decimate_pro(mesh, red), w),
               dict(zip(("origin", "normal"), w.plane(o, n))), True)

        rng = _rng(name + "rbf_sinc")
        w = H2.Warp().add(random_rbf(mesh, rng, 4, (25, 40), (4.0, 7.0), near=o)).add(shear(c, rng))
        m = sinc_smooth(mesh, float(rng.uniform(0.05, 0.1)))
        m = B._punch_hole(m, _vertex_at(m, o, n, -14.0, -6.0, rng), float(rng.uniform(2.5, 4.0)))
        yield f"{name}~rbf_sinc_neckhole", H2._apply(m, w), dict(zip(("origin", "normal"), w.plane(o, n))), True

        rng = _rng(name + "loop")
        from laa_core.surface.meshing import decimate

        m = _clean(H2._pml(decimate(mesh, 5000), "meshing_surface_subdivision_loop", iterations=1))
        m = H2._pml(m, "apply_coord_laplacian_smoothing", stepsmoothnum=3)
        m = _holes_on_body(m, o, tip, int(rng.integers(3, 7)), rng)
        w = H2.Warp().add(H2.uniform(c, rng.uniform(1.05, 1.15))).add(H2.rigid(rng))
        yield f"{name}~loop_lap_holes", H2._apply(m, w), dict(zip(("origin", "normal"), w.plane(o, n))), True

        rng = _rng(name + "butterfly")
        nf = int(rng.integers(2500, 4000))
        m = _coarse_butterfly(mesh, nf)
        w = H2.Warp().add(shear(c, rng)).add(H2.rigid(rng))
        yield f"{name}~coarse{nf / 1000:.1f}k_butterfly_shear", H2._apply(m, w), dict(zip(("origin", "normal"), w.plane(o, n))), True

        rng = _rng(name + "tip")
        cen = [tip - rng.uniform(0.2, 0.5) * depth * n + rng.uniform(-4, 4, size=3) for _ in range(2)]
        dirs = rng.normal(size=(2, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        w = H2.Warp().add(rbf(cen, dirs * rng.uniform(3.0, 5.0, size=(2, 1)), rng.uniform(12, 18, size=2)))
        w.add(H2.rigid(rng))
        m = B._punch_hole(mesh, _vertex_at(mesh, o, n, 0.25 * depth, 0.35 * depth, rng, max_off=30.0),
                          float(rng.uniform(3.5, 5.0)))
        yield f"{name}~rbf_tip_sidehole", H2._apply(m, w), dict(zip(("origin", "normal"), w.plane(o, n))), True

    # Atria without an appendage: four whose appendage comes off as one clean opening
    # (without_appendage; 02-05 leave more than one). kit_la_mri's was torn in the earlier sets
    # (refused at import as torn), here it is clean.
    for name, mesh, ref in H2.bases():
        if name not in ("kit_ssm_la_01", "kit_ssm_la_06", "kit_la_mri", "ct_fixture"):
            continue
        body = without_appendage(mesh, ref)
        assert body is not None, name
        rng = _rng(name + "nolaa")
        w = H2.Warp().add(random_rbf(body, rng, 5, (20, 35), (3.0, 6.0))).add(H2.rigid(rng))
        yield f"{name}~rbf-no_laa", H2._apply(body, w), None, False

    from laa_core.segmentation.phantoms import FAMILIES

    for k in range(10):
        fam = FAMILIES[k % len(FAMILIES)]
        mesh, o, n = phantom_with_truth(500 + k, fam)
        rng = _rng(f"phantom{500 + k}")
        w = H2.Warp().add(random_rbf(mesh, rng, 5, (18, 30), (2.5, 5.0), near=o)).add(H2.rigid(rng))
        yield f"phantom_{500 + k}_{fam}~rbf", H2._apply(mesh, w), dict(zip(("origin", "normal"), w.plane(o, n))), True


def frozen_parser(key: str) -> argparse.ArgumentParser:
    """The options every frozen held-out set ``key`` takes: ``--out``, ``--render``,
    ``--write-reference``, ``--label``, ``--results-name``."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--render", choices=("all", "bad", "none"), default="bad")
    ap.add_argument("--write-reference", action="store_true",
                    help="store the reference planes (once, before any run of the method)")
    ap.add_argument("--label", default="", help="a title line for the results file (which code ran)")
    ap.add_argument("--results-name", default=f"ostium_bench_{key}.md")
    return ap


def frozen_main(key: str, about: str, cases, title: str, reference=None) -> None:
    """The command line of a frozen held-out set ``key`` (``"heldout3"``, ``"heldout4"``):
    ``--write-reference`` stores the planes of ``cases()`` once (with ``about``); a run
    evaluates every case against its stored plane (``reference(data, name, mesh, ref)``, by
    default :func:`bench_ostium_heldout2.frozen_reference`), writes the table (``--results-name``,
    default ``ostium_bench_<key>.md``, titled ``title``) and renders (``results/ostium/<key>/``)."""
    args = frozen_parser(key).parse_args()
    import torch

    t0 = time.process_time()
    torch.set_num_threads(1)
    data = json.loads(REF_PATH.read_text())
    if args.write_reference:
        if key in data:
            raise SystemExit(f"{key} is frozen: its reference planes are already stored")
        H2.write_frozen(data, key, about, cases())
        return
    reference = reference or (lambda data, nm, m, r: H2.frozen_reference(data, key, nm, m, r))
    rows = []
    out_dir = args.out / "ostium" / key
    for nm, m, r, has in cases():
        r = reference(data, nm, m, r)
        row = B.evaluate(nm, m, r, has_laa=has, out_dir=out_dir, render=args.render != "none",
                         render_if=None if args.render == "all" else (lambda row: not row["result"].startswith("ok")))
        rows.append(row)
        print(json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    B._write(args.out / args.results_name, title + (f" -- {args.label}" if args.label else ""), rows)
    phant = [r for r in rows if r["case"].startswith("phantom")]
    real = [r for r in rows if not r["case"].startswith("phantom")]
    for what, rr in (("shared atria and the CT fixture", real), ("phantoms", phant)):
        withl = [r for r in rr if not r["case"].endswith("-no_laa")]
        without = [r for r in rr if r["case"].endswith("-no_laa")]
        print(f"{what}: {sum(r['result'].startswith('ok') for r in withl)} ok, "
              f"{sum(r['result'] == 'refused' for r in withl)} refused, "
              f"{sum(r['result'].startswith('WRONG') for r in withl)} wrong of {len(withl)}; "
              f"{sum(r['result'] == 'ok' for r in without)} of {len(without)} without an appendage refused")
    print(f"CPU {time.process_time() - t0:.0f} s")


def main():
    frozen_main("heldout3", "Frozen held-out set 3 (benchmarks/bench_ostium_heldout3.py, issue 12 session 6): the "
                "reader planes of the base atria (and the phantoms' true ostia) carried through each variant's "
                "warp (origin f(o), normal J^-T n); written before the method was run on these variants.",
                cases, "Ostium benchmark, frozen held-out set 3 (bench_ostium_heldout3.py)")


if __name__ == "__main__":
    main()
