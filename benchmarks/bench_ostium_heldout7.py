"""A seventh frozen held-out set for the ostium (issue 12, session 9): grids in other orientations, partial volume, shrinking smoothers.

    .venv/bin/python benchmarks/bench_ostium_heldout7.py [--write-reference] [--render all|bad|none]

Made before session 9 changed the method: its reference planes written to
``benchmarks/ostium_reference.json`` (``"heldout7"``) before the method ran on any case, then
run once with main's code (720d08c, "before"). Not used for tuning. Like set 6 it imitates
how other pipelines deliver an atrium, with operations and combinations none of sets 1-6 uses
(their lists: the docstrings of ``bench_ostium_heldout4.py`` to ``bench_ostium_heldout6.py``,
and docs/OSTIUM.md section 6). Set 6 voxelised every atrium on the world axes after a random
rigid move, so its slice direction had no relation to the appendage; here the grid is placed
with respect to the appendage's axis (the reader's normal n):

- ``thickN*_stair``: a **thick-slice grid whose slices cross the appendage** (slice normal
  within 0-20 deg of n, so the terraces lie parallel to the ostium plane), anisotropic in plane
  too (0.5-0.9 mm by 0.5-0.9 mm) with 2.5-4.0 mm slices (set 6: 2.0-3.0 mm, square pixels),
  discrete marching cubes (staircase);
- ``thickP*_blur*``: a **thick-slice grid whose slices run along the appendage** (slice normal
  in the ostium plane, +-10 deg: a sagittal/coronal-like stack), 0.5-0.9 x 0.5-0.9 x 1.5-3.0 mm,
  the mask blurred by a Gaussian of 0.5-0.9 mm (physical, so hardly across the slices) and
  meshed by flying edges at 0.5 (set 6 blurred only isotropic grids);
- ``pv*_iso*``: a **partial-volume probability map**: the mask on a fine 0.7 mm grid resampled
  by linear interpolation onto a coarse **oblique** grid (1.8-2.6 mm, axes turned at random
  with respect to the fine grid), meshed by flying edges at an iso level of 0.3-0.7 (not 0.5);
- ``vox*_lapl*``: a 0.9-1.4 mm staircase smoothed by **plain Laplacian smoothing with its
  shrinkage** (VTK's ``vtkSmoothPolyDataFilter``, 15-40 iterations, relaxation 0.1-0.25; set 2's
  Taubin and set 4's HC-Laplacian preserve the volume), on the even bases;
- ``vox*_sinc*_holes*``: a 0.9-1.4 mm staircase through **windowed-sinc at few iterations**
  (3-6, pass band 0.05-0.15: the terraces only half removed; set 3's had 15 on smooth atria),
  then **4-8 small holes** (0.8-1.5 mm radius, 30 mm from the origin, the tip and the
  openings: a segmentation's drop-outs, fewer than the import's limit of 10: expected to be
  closed with a warning), on the odd bases;
- ``thickN*_stair_torn*``: kit_ssm_la_04 and asc2018_06SR5_la once more on a crossing
  thick-slice grid with **11-14 such holes** (expected outcome: the import's refusal of a
  broken surface, a clear refusal);
- **atria without an appendage, cut styles none of sets 3-6 used**: the appendage cut off along
  the reader's plane moved by -2..+2 mm and tilted by 0-15 deg and its **mouth left open** (the
  re-meshed surface re-cut 1 mm inside the cut: a boundary loop the size of the ostium, as a
  pipeline that excludes the appendage delivers it; even bases), or a **flat-ended stump**
  (cut 3-6 mm distal of the reader's plane, tilted 0-20 deg, the opening closed flat; odd
  bases); then voxelised on the grids above (a probability map or a crossing thick-slice
  staircase for the open mouths, a crossing staircase or blurred along-the-axis stack for the
  stumps); and four phantoms (seeds 910-913) whose body label alone is meshed at 1 mm and then
  put on a probability map or an along-the-axis blurred stack.

Each base atrium (the nine shared atria, read in place, and the shipped real-CT fixture) gets
``thickN``, ``thickP``, ``pv`` and ``lapl`` (even) or ``sinc_holes`` (odd); every variant is
first scaled by 0.9-1.1 and turned so that the grid sits as described, and the base's cut
veins and mitral opening are re-cut by their own planes after re-meshing (set 6's
:func:`bench_ostium_heldout6.recut`, at the base's level). Ten segmentation phantoms of new
seeds (900-909) go through the same four operations in turn. The reference plane moves with
the scaling and rotation (origin f(o), normal J^-T n, :meth:`bench_ostium_heldout2.Warp.plane`);
voxelising, smoothing, holes and the openings' cuts keep it. Results:
``results/ostium_bench_heldout7_before.md``; renders (``--render bad``) in
``results/ostium/heldout7/``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_ostium as B  # noqa: E402
import bench_ostium_heldout2 as H2  # noqa: E402
import bench_ostium_heldout3 as H3  # noqa: E402
import bench_ostium_heldout4 as H4  # noqa: E402
import bench_ostium_heldout5 as H5  # noqa: E402
import bench_ostium_heldout6 as H6  # noqa: E402

#: Bases that get an extra crossing thick-slice variant with 11-14 holes (expected: refused).
TORN = ("kit_ssm_la_04", "asc2018_06SR5_la")


def _rng(name: str) -> np.random.Generator:
    return H2.seeded_rng("heldout7", name)


def to_z(axis, rng):
    """A rotation matrix (3, 3) taking the unit ``axis`` to +z, then turned about z by a random angle."""
    a = H2._unit(axis)
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(a, z), float(a @ z)
    if np.linalg.norm(v) < 1e-9:
        r = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        r = H2._rodrigues(H2._unit(v), np.array([np.arccos(np.clip(c, -1, 1))]))[0]
    return H2._rodrigues(z, np.array([rng.uniform(0, 2 * np.pi)]))[0] @ r


def placed(mesh, axis, rng):
    """``(warp, moved mesh)``: ``mesh`` scaled by 0.9-1.1 about its centroid, turned so that
    ``axis`` points along the grid's z (:func:`to_z`) and moved by up to 40 mm."""
    c = mesh.verts.mean(axis=0)
    r, t = to_z(axis, rng), rng.uniform(-40.0, 40.0, size=3)
    w = H2.Warp().add(H2.uniform(c, float(rng.uniform(0.9, 1.1)))).add(lambda p: (p - c) @ r.T + c + t)
    return w, H4.apply(mesh, w)


def _grid(rng, slice_mm):
    return np.array([rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9), rng.uniform(*slice_mm)])


def partial_volume(mesh, coarse_mm, iso, rng, fine_mm=0.7):
    """The surface at ``iso`` (0-1) of ``mesh``'s inside (its openings fan-capped) as a
    partial-volume map: the binary mask on a ``fine_mm`` grid (:func:`bench_ostium_heldout6.voxelise`)
    resampled by linear interpolation onto a grid of ``coarse_mm`` spacing whose axes are a random
    rotation of the fine grid's, meshed by flying edges and repaired (mm, world frame)."""
    import pyvista as pv
    import SimpleITK as sitk
    import vtk

    from laa_core.io.mesh import TriMesh

    img = H6.voxelise(mesh, [fine_mm] * 3)
    im = sitk.GetImageFromArray(np.asarray(img.point_data["m"]).reshape(img.dimensions[::-1]))
    im.SetSpacing(img.spacing)
    im.SetOrigin(img.origin)
    rot = H2._rodrigues(H2._unit(rng.normal(size=3)), np.array([rng.uniform(0.3, 1.2)]))[0]
    c = np.asarray(img.origin) + 0.5 * np.asarray(img.spacing) * (np.asarray(img.dimensions) - 1)
    half = 0.5 * np.linalg.norm(np.asarray(img.spacing) * np.asarray(img.dimensions))
    n = int(np.ceil(2 * half / coarse_mm)) + 1
    origin = c - rot @ np.full(3, half)
    ref = sitk.Image([n] * 3, sitk.sitkFloat32)
    ref.SetSpacing([coarse_mm] * 3)
    ref.SetOrigin(origin.tolist())
    ref.SetDirection(rot.ravel().tolist())
    coarse = sitk.GetArrayFromImage(sitk.Resample(im, ref, sitk.Transform(), sitk.sitkLinear, 0.0))
    g = pv.ImageData(dimensions=coarse.shape[::-1], spacing=(coarse_mm,) * 3)
    g.point_data["m"] = coarse.ravel().astype(np.float32)
    f = vtk.vtkFlyingEdges3D()
    f.SetValue(0, float(iso))
    f.ComputeNormalsOff()
    f.SetInputData(g)
    f.Update()
    out = pv.wrap(f.GetOutput()).triangulate().clean()
    pts = origin + np.asarray(out.points, float) @ rot.T  # index frame -> world (a rotation: faces keep their side)
    return H3._clean(TriMesh(pts, out.faces.reshape(-1, 4)[:, 1:].astype(np.int64)))


def laplacian(mesh, iterations, relax):
    """Plain Laplacian smoothing (``vtkSmoothPolyDataFilter``): the surface shrinks."""
    return H3._vtk(mesh, "vtkSmoothPolyDataFilter", SetNumberOfIterations=int(iterations),
                   SetRelaxationFactor=float(relax), FeatureEdgeSmoothingOff=None, BoundarySmoothingOn=None)


def sinc_few(mesh, iterations, passband):
    """Windowed-sinc smoothing at few iterations (the terraces only partly removed)."""
    return H3._vtk(mesh, "vtkWindowedSincPolyDataFilter", SetNumberOfIterations=int(iterations),
                   SetPassBand=float(passband), BoundarySmoothingOff=None, NonManifoldSmoothingOn=None,
                   NormalizeCoordinatesOn=None)


def small_holes(mesh, o, tip, k, rng, r=(0.8, 1.5), tries=80):
    """``mesh`` with ``k`` more boundary loops: holes of radius ``r`` mm punched 30 mm (or the
    farthest tenth) from ``o``, ``tip`` and the openings (:func:`bench_ostium._punch_hole`); a
    hole that pinches the boundary or merges with another is drawn again (a segmentation's
    drop-outs)."""
    from laa_core.io.mesh import MeshError
    from laa_core.surface.topology import boundary_loops

    want = len(boundary_loops(mesh)) + k
    for _ in range(tries):
        n0 = len(boundary_loops(mesh))
        if n0 == want:
            break
        m = B._punch_hole(mesh, H2._far_vertex(mesh, [o, tip], 30.0, rng), float(rng.uniform(*r)))
        try:
            if len(boundary_loops(m)) == n0 + 1:
                mesh = m
        except MeshError:
            continue
    return mesh


def variant(mesh, o, n, op, rng, extra=()):
    """One operation ``op`` ("thickN", "thickP", "pv", "lapl", "sinc_holes", "torn") on the
    closed or open atrium ``mesh`` whose appendage axis is ``n`` at ``o`` (None: no appendage,
    ``n`` is then the cut's normal): ``(warp, surface, label)``. Its openings (and ``extra``:
    (centre, outward axis, diameter, depth mm) openings in ``mesh``'s frame, the open mouth)
    are re-cut after re-meshing."""
    if op == "thickN":
        axis, _ = H5.tilt(n, rng, (0.0, 20.0))
    elif op == "thickP":
        axis, _ = H5.tilt(H5._across(n, rng), rng, (0.0, 10.0))
    else:
        axis = rng.normal(size=3)
    w, m = placed(mesh, axis, rng)
    if op in ("thickN", "torn"):
        sp = _grid(rng, (2.5, 4.0))
        out, label = H6.isosurface(H6.voxelise(m, sp)), f"thickN{sp[0]:.1f}x{sp[1]:.1f}x{sp[2]:.1f}_stair"
    elif op == "thickP":
        sp, s = _grid(rng, (1.5, 3.0)), float(rng.uniform(0.5, 0.9))
        out, label = H6.isosurface(H6.voxelise(m, sp), s), f"thickP{sp[0]:.1f}x{sp[1]:.1f}x{sp[2]:.1f}_blur{s:.1f}"
    elif op == "pv":
        h, t = float(rng.uniform(1.8, 2.6)), float(rng.uniform(0.3, 0.7))
        out, label = partial_volume(m, h, t, rng), f"pv{h:.1f}_iso{t:.2f}"
    else:
        h = float(rng.uniform(0.9, 1.4))
        out = H6.isosurface(H6.voxelise(m, [h] * 3))
        if op == "lapl":
            it, rl = int(rng.integers(15, 41)), float(rng.uniform(0.1, 0.25))
            out, label = laplacian(out, it, rl), f"vox{h:.1f}_lapl{it}x{rl:.2f}"
        else:
            it, pb = int(rng.integers(3, 7)), float(rng.uniform(0.05, 0.15))
            out, label = sinc_few(out, it, pb), f"vox{h:.1f}_sinc{it}"
    mops = H6.openings(m)
    deeper = [0.0] * len(mops)
    for c, ax, d, dep in extra:
        wc, wax = w.plane(c, ax)
        scale = float(np.linalg.norm(w((c + np.eye(3)[0])[None])[0] - wc))  # the uniform scaling
        mops.append((wc - dep * scale * wax, wax, d * scale))  # the depth in the centre: kept if recut falls back
        deeper.append(0.0)
    if mops:
        keep = H6.appendage_points(m, *w.plane(o, n)) if o is not None else np.full((1, 3), 1e9)
        out = H6.recut(out, mops, deeper, keep)
    if op in ("sinc_holes", "torn"):
        k = int(rng.integers(4, 9)) if op == "sinc_holes" else int(rng.integers(11, 15))
        wo = w.plane(o, n)[0]
        tip = w(B._tip_of(mesh, {"origin": o, "normal": n})[None])[0]
        out = small_holes(out, wo, tip, k, rng)
        label += f"_holes{k}" if op == "sinc_holes" else f"_torn{k}"
    return w, out, label


def _ref(w, o, n):
    return dict(zip(("origin", "normal"), w.plane(o, n)))


def _mouth(body, o, n):
    """(centre, outward unit normal, diameter mm, 1 mm) of the flat cap of ``body`` in the plane (o, n)."""
    cap = body.verts[np.abs((body.verts - o) @ n) < 1e-4]
    c = cap.mean(axis=0)
    return c, n, 2.0 * float(np.linalg.norm(cap - c, axis=1).max()), 1.0


def _label_axis(label_img):
    """The unit direction (3,) from the body label's (1) centroid to the appendage label's (2), mm frame."""
    import SimpleITK as sitk

    a = sitk.GetArrayFromImage(label_img)
    cen = [np.array(label_img.TransformContinuousIndexToPhysicalPoint(np.argwhere(a == v).mean(axis=0)[::-1].tolist()))
           for v in (1, 2)]
    return H2._unit(cen[1] - cen[0])


def cases():
    """(name, mesh, ref dict with origin/normal or None, has_laa)."""
    with_ops = ("thickN", "thickP", "pv")
    for k, (name, mesh, ref) in enumerate(H2.bases()):
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        for op in with_ops + ("lapl" if k % 2 == 0 else "sinc_holes",) + (("torn",) if name in TORN else ()):
            w, out, label = variant(mesh, o, n, op, _rng(name + op))
            yield f"{name}~{label}", out, _ref(w, o, n), True

    for k, (name, mesh, ref) in enumerate(H2.bases()):
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        rng = _rng(name + "nolaa")
        if k % 2 == 0:  # the mouth left open
            got = H5._oblique_body(mesh, o, n, rng, deg=(0.0, 15.0), offset=(-2.0, 2.0))
        else:  # a flat-ended stump
            got = H5._oblique_body(mesh, o, n, rng, deg=(0.0, 20.0), offset=(3.0, 6.0))
        if got is None:
            continue
        body, deg, shift, nt = got
        op = ("pv", "thickN", "thickN", "thickP")[k % 4]
        extra = (_mouth(body, o + shift * n, nt),) if k % 2 == 0 else ()
        _, out, label = variant(body, None, nt, op, rng, extra)
        style = "mouth_open" if k % 2 == 0 else "stump_flat"
        yield f"{name}~tilt{deg:.0f}_cut{shift:+.1f}_{style}_{label}-no_laa", out, None, False

    from laa_core.segmentation.phantoms import FAMILIES, make_phantom

    ops = ("thickN", "thickP", "pv", "lapl", "sinc_holes")
    for k in range(10):
        fam = FAMILIES[k % len(FAMILIES)]
        mesh, o, n = H3.phantom_with_truth(900 + k, fam)
        w, out, label = variant(mesh, o, n, ops[k % 5], _rng(f"phantom{900 + k}"))
        yield f"phantom_{900 + k}_{fam}~{label}", out, _ref(w, o, n), True
    for k in range(4):
        fam = FAMILIES[k % len(FAMILIES)]
        _, label_img, _ = make_phantom(910 + k, spacing=1.0, source="synthetic", family=fam, with_mesh=False)
        body = H6.phantom_stair(label_img, (1,))
        n = _label_axis(label_img)
        _, out, label = variant(body, None, n, ("pv", "thickP")[k % 2], _rng(f"phantom{910 + k}nolaa"))
        yield f"phantom_{910 + k}~body1.0_{label}-no_laa", out, None, False


#: What the stored planes are (``ostium_reference.json``, key "heldout7").
ABOUT = ("Frozen held-out set 7 (benchmarks/bench_ostium_heldout7.py, issue 12 session 9): the reader planes of the "
         "base atria (and the phantoms' true ostia) carried through each variant's scaling and rotation (origin f(o), "
         "normal J^-T n); voxelising on grids placed along or across the appendage, partial-volume resampling, "
         "smoothing, holes and re-cutting the openings keep them; written before the method was run on these variants.")


def main():
    H3.frozen_main("heldout7", ABOUT, cases, "Ostium benchmark, frozen held-out set 7 (bench_ostium_heldout7.py)",
                   reference=H4.tolerant_reference("heldout7"))


if __name__ == "__main__":
    main()
