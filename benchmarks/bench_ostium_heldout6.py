"""A sixth frozen held-out set for the ostium (issue 12, session 8): atria as other pipelines make them.

    .venv/bin/python benchmarks/bench_ostium_heldout6.py [--write-reference] [--render all|bad|none]

Made before session 8 changed the method: its reference planes written to
``benchmarks/ostium_reference.json`` (``"heldout6"``) before the method ran on any case, then
run once with main's code (039b0f2, "before"). Not used for tuning. Held-out checks run on
real atria from other sources, so the variants imitate how other pipelines deliver an atrium;
none of sets 1-5 uses these operations (their lists: the docstrings of
``bench_ostium_heldout4.py`` and ``bench_ostium_heldout5.py``, and docs/OSTIUM.md section 6):

- **a segmentation's surface**: the atrium (openings fan-capped) moved rigidly and scaled by
  0.9-1.1, voxelised in the scanner's axes (the moved frame) at 0.9-1.6 mm and meshed by
  marching cubes without smoothing (``vox*_stair``: the terraced surface of a binary mask) or
  after a Gaussian blur of the mask (sigma 0.6-1.0 mm, flying edges at 0.5; ``vox*_blur``);
  an **anisotropic grid** of thick slices (0.6-0.8 mm in plane, 2.0-3.0 mm apart) and its
  staircase (``thick*_stair``); then the openings re-cut by planes (below);
- **an electro-anatomical-map-like surface** (``eam*``): the capped atrium sampled by
  Poisson-disk points 3-4 mm apart (pymeshlab), each moved 0.3-0.5 mm along its normal, a
  surface rebuilt from the points by ball pivoting (coarse, irregular triangles), its small
  gaps filled, the openings re-cut;
- **openings cut at other levels**: every voxelised or rebuilt atrium gets its cut veins and
  mitral opening back by clipping with each opening's own plane (fitted to the base's loop);
  on ``vox*_blur_trim`` the veins are cut 1.5-3.5 mm shorter and the mitral plane moved
  1.5-3 mm into the body (a larger opening), on ``thick*_stair_mitral`` the mitral opening alone
  2-4 mm; a cut that would reach the appendage, or merge two openings, is kept at the base's
  level, and the slivers a plane leaves where it grazes a terrace are fan-capped;
- **atria without an appendage**: cut off along the reader's plane moved by -3..+4 mm and
  tilted by 0-30 deg (:func:`bench_ostium_heldout5._oblique_body`), the flat cap replaced by
  pymeshlab's hole filling with an off-centre Gaussian bulge (-2..+4 mm), then the whole
  atrium voxelised and re-meshed (blurred, thick-slice staircase or map-like, in turn) so
  that the cap's seam is gone; and four phantoms (seeds 812-815) whose body label alone is
  voxelised on a thick-slice grid.

Each base atrium (the nine shared atria and the shipped real-CT fixture) gets the four
variants ``vox_stair``, ``vox_blur(_trim)``, ``thick_stair(_mitral)``, ``eam``; eight
segmentation phantoms of new seeds (800-807) are made on a thick-slice grid and meshed as a
staircase (even) or rebuilt as a map (odd). The reference plane moves with the rigid motion
and scaling (origin f(o), normal J^-T n, :meth:`bench_ostium_heldout2.Warp.plane`);
voxelising, blurring, re-sampling and the openings' cuts keep it (none reaches the
appendage). Results: ``results/ostium_bench_heldout6_before.md``; renders (``--render bad``)
in ``results/ostium/heldout6/``.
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

#: Thick-slice grid: in-plane spacing and slice distance (mm).
THICK_INPLANE, THICK_SLICE = (0.6, 0.8), (2.0, 3.0)


def _rng(name: str) -> np.random.Generator:
    return H2.seeded_rng("heldout6", name)


def voxelise(mesh, spacing):
    """The inside of ``mesh`` (its open loops fan-capped) as a binary ``pyvista.ImageData`` on a
    grid of ``spacing`` (3,) mm along the world axes, padded by two empty voxels."""
    import pyvista as pv

    from laa_core.surface.topology import cap_holes

    img = cap_holes(mesh)[0].to_pyvista().voxelize_binary_mask(spacing=tuple(float(s) for s in spacing))
    a = np.pad(np.asarray(img.point_data[img.active_scalars_name]).reshape(img.dimensions[::-1]), 2)
    out = pv.ImageData(dimensions=a.shape[::-1], spacing=img.spacing,
                       origin=np.asarray(img.origin) - 2 * np.asarray(img.spacing))
    out.point_data["m"] = a.ravel().astype(np.float32)
    return out


def isosurface(img, blur_mm=0.0):
    """The surface of a binary image: discrete marching cubes (a terraced staircase), or,
    with ``blur_mm`` > 0, flying edges at 0.5 of the mask blurred by a Gaussian of that sigma
    (mm); repaired as an import would (:func:`bench_ostium_heldout3._clean`)."""
    import pyvista as pv
    import SimpleITK as sitk
    import vtk

    from laa_core.io.mesh import TriMesh

    if blur_mm > 0:
        im = sitk.GetImageFromArray(np.asarray(img.point_data["m"]).reshape(img.dimensions[::-1]))
        im.SetSpacing(img.spacing)
        img = img.copy()
        img.point_data["m"] = sitk.GetArrayFromImage(sitk.SmoothingRecursiveGaussian(im, blur_mm)).ravel()
        f = vtk.vtkFlyingEdges3D()
        f.SetValue(0, 0.5)
        f.ComputeNormalsOff()
    else:
        f = vtk.vtkDiscreteMarchingCubes()
        f.SetValue(0, 1.0)
    f.SetInputData(img)
    f.Update()
    out = pv.wrap(f.GetOutput()).triangulate().clean()
    return H3._clean(TriMesh(np.asarray(out.points, float), out.faces.reshape(-1, 4)[:, 1:].astype(np.int64)))


def map_like(mesh, spacing, noise, rng):
    """An electro-anatomical-map-like surface: Poisson-disk samples 0.7 ``spacing`` mm apart on
    the fan-capped ``mesh`` (a catheter's points), moved ``noise`` mm (sd) along their normals, a
    closed surface rebuilt from them by screened Poisson reconstruction (pymeshlab, octree
    depth 7), then collapsed to edges of about ``spacing`` mm (quadric edge collapse: coarse,
    irregular triangles) and repaired. (Ball pivoting was tried first: non-manifold
    edges on most atria.)"""
    import pymeshlab

    from laa_core.io.mesh import TriMesh
    from laa_core.surface.meshing import decimate
    from laa_core.surface.topology import cap_holes, largest_component

    closed = cap_holes(mesh)[0]
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=closed.verts, face_matrix=closed.faces.astype(np.int32)))
    ms.generate_sampling_poisson_disk(samplenum=int(closed.area / (0.4 * spacing * spacing)),
                                      radius=pymeshlab.PureValue(0.7 * spacing), exactnumflag=False)
    pts = ms.current_mesh()
    p = np.asarray(pts.vertex_matrix(), float)
    nrm = np.asarray(pts.vertex_normal_matrix(), float)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    p = p + rng.normal(scale=noise, size=(len(p), 1)) * nrm
    ms2 = pymeshlab.MeshSet()
    ms2.add_mesh(pymeshlab.Mesh(vertex_matrix=p, v_normals_matrix=nrm))
    ms2.generate_surface_reconstruction_screened_poisson(depth=7, preclean=True)
    m = ms2.current_mesh()
    rec = largest_component(H3._clean(TriMesh(np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64))))
    return H3._clean(decimate(rec, int(closed.area / (0.433 * spacing * spacing))))  # edges ~ spacing


def openings(mesh):
    """(centre, outward unit axis, diameter mm) of every boundary loop of ``mesh`` at least
    2 mm across (the mitral opening and the cut veins; kit_ssm_la_03's 0.2 mm slit is left);
    the centre moved along the axis to the loop's innermost point (the mitral ring is a
    saddle: a cut through its mean plane would leave flaps of the cap)."""
    return [(c + float(np.min((mesh.verts[lp] - c) @ ax)) * ax, ax, d)
            for lp, c, ax, d in H4._loop_axes(mesh, kinds=None) if d >= 2.0]


def _cut_open(mesh, opens, deeper, keep_clear):
    """``mesh`` with each opening of ``opens`` clipped along its plane moved ``deeper[k]`` mm
    into the body (the surface within 2.5 mm beyond the loop's radius of its axis, from that
    plane to 4 mm beyond the base's); an opening whose cut would come within 3 mm of a point
    of ``keep_clear`` (the appendage) is cut at the base's level. The largest component."""
    from scipy.spatial import cKDTree

    from laa_core.surface.clip import _clip_scalar
    from laa_core.surface.topology import largest_component

    tree = cKDTree(keep_clear)
    f = np.full(mesh.n_verts, 50.0)
    for (c, ax, d), dz in zip(opens, deeper):
        q = mesh.verts - c
        a = q @ ax
        r = np.linalg.norm(q - a[:, None] * ax, axis=1)
        for dep in (dz, 0.0):
            inside = (r < 0.5 * d + 2.5) & (a > -dep - 8.0) & (a < 4.0)
            g = np.where(inside, -dep - a, 50.0)
            gone = g <= 0
            if dep == 0.0 or not gone.any() or tree.query(mesh.verts[gone])[0].min() > 3.0:
                break
        f = np.minimum(f, g)
    return largest_component(_clip_scalar(mesh, f))


def recut(mesh, opens, deeper, keep_clear):
    """``mesh`` (a closed re-meshed atrium) cut open again at the openings ``opens`` of its base
    (:func:`_cut_open`), one loop per opening: each new loop belongs to the opening whose centre
    is nearest; the largest of each opening's stays open, the slivers the cut leaves where the
    plane grazes a terrace are fan-capped. When two openings would share a loop (trimmed veins
    merging) the openings are cut at the base's level instead (an opening still without a loop
    of its own stays closed)."""
    from laa_core.io.mesh import TriMesh
    from laa_core.surface.plausibility import _loop_frame
    from laa_core.surface.topology import boundary_loops, cap_holes, compact

    for dz in (deeper, [0.0] * len(opens)):
        out = _cut_open(mesh, opens, dz, keep_clear)
        loops = boundary_loops(out)
        owner = [int(np.argmin([np.linalg.norm(_loop_frame(out, lp)[0] - c) for c, _, _ in opens])) for lp in loops]
        keep = {k: max((i for i in range(len(loops)) if owner[i] == k), key=lambda i: len(loops[i]), default=None)
                for k in range(len(opens))}
        if None not in keep.values():
            break
    closed, _ = cap_holes(out)  # every loop capped, in the order of boundary_loops ...
    start = np.cumsum([0] + [len(lp) for lp in loops]) + out.n_faces
    drop = np.zeros(closed.n_faces, bool)
    for i in (i for i in keep.values() if i is not None):  # ... and the openings' caps taken off again
        drop[start[i]:start[i + 1]] = True
    return compact(TriMesh(closed.verts, closed.faces[~drop]))


def appendage_points(mesh, o, n):
    """The base's vertices beyond the reader's plane (o, n) within 25 mm of its axis."""
    q = mesh.verts - o
    d = q @ n
    return mesh.verts[(d > 0) & (np.linalg.norm(q - d[:, None] * n, axis=1) < 25.0)]


def filled_bulge(body, o, n, rng):
    """``body`` (:func:`bench_ostium_heldout5._oblique_body`: its flat cap in the plane (o, n))
    with that cap replaced by pymeshlab's hole filling, the fill's vertices (those in the plane)
    pushed along ``n`` by an off-centre Gaussian bulge of -2..+4 mm."""
    from laa_core.io.mesh import TriMesh
    from laa_core.surface.topology import compact

    d = (body.verts - o) @ n
    on = np.abs(d) < 1e-6
    open_body = compact(TriMesh(body.verts, body.faces[~on[body.faces].all(axis=1)]))
    filled = H2._pml(open_body, "meshing_close_holes", maxholesize=100000, refinehole=True,
                     refineholeedgelen=__import__("pymeshlab").PureValue(1.5), selfintersection=False)
    d = (filled.verts - o) @ n
    on = np.abs(d) < 1e-4
    cap = filled.verts[on]
    c = cap.mean(axis=0)
    rad = float(np.linalg.norm(cap - c, axis=1).max())
    ce = c + 0.3 * rad * H5._across(n, rng)
    h, s = float(rng.uniform(-2.0, 4.0)), 0.35 * rad
    w = np.where(on, h * np.exp(-np.sum((filled.verts - ce) ** 2, axis=1) / (2 * s * s)), 0.0)
    return TriMesh(filled.verts + w[:, None] * n, filled.faces), h


def _moved(mesh, rng):
    w = H2.Warp().add(H2.uniform(mesh.verts.mean(axis=0), float(rng.uniform(0.9, 1.1)))).add(H2.rigid(rng))
    return w, H4.apply(mesh, w)


def _thick(rng):
    s = float(rng.uniform(*THICK_INPLANE))
    return np.array([s, s, float(rng.uniform(*THICK_SLICE))])


def cases():
    """(name, mesh, ref dict with origin/normal or None, has_laa)."""
    for name, mesh, ref in H2.bases():
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        ops = openings(mesh)

        def remade(tag, build, deeper=None, _o=o, _n=n, _ops=ops):
            rng = _rng(name + tag)
            w, m = _moved(mesh, rng)
            wo, wn = w.plane(_o, _n)
            out, label = build(m, rng)
            if _ops:
                mops = openings(m)
                out = recut(out, mops, deeper(rng, mops) if deeper else [0.0] * len(mops),
                            appendage_points(m, wo, wn))
            return f"{name}~{label}", out, {"origin": wo, "normal": wn}, True

        def stair(m, rng):
            h = float(rng.uniform(0.9, 1.6))
            return isosurface(voxelise(m, [h] * 3)), f"vox{h:.1f}_stair"

        def blur(m, rng):
            h = float(rng.uniform(0.9, 1.6))
            return isosurface(voxelise(m, [h] * 3), float(rng.uniform(0.6, 1.0))), f"vox{h:.1f}_blur" + ("_trim" if ops else "")

        def thick(m, rng):
            sp = _thick(rng)
            return isosurface(voxelise(m, sp)), f"thick{sp[0]:.1f}x{sp[2]:.1f}_stair" + ("_mitral" if ops else "")

        def eam(m, rng):
            sp = float(rng.uniform(3.0, 4.0))
            return map_like(m, sp, float(rng.uniform(0.3, 0.5)), rng), f"eam{sp:.1f}"

        def trim(rng, mops):  # veins 1.5-3.5 mm shorter, the mitral (the largest loop) 1.5-3 mm deeper
            k = int(np.argmax([d for _, _, d in mops]))
            return [rng.uniform(1.5, 3.0) if i == k else rng.uniform(1.5, 3.5) for i in range(len(mops))]

        def mitral(rng, mops):
            k = int(np.argmax([d for _, _, d in mops]))
            return [rng.uniform(2.0, 4.0) if i == k else 0.0 for i in range(len(mops))]

        yield remade("stair", stair)
        yield remade("blur", blur, trim)
        yield remade("thick", thick, mitral)
        yield remade("eam", eam)

    for k, (name, mesh, ref) in enumerate(H2.bases()):
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        rng = _rng(name + "nolaa")
        got = H5._oblique_body(mesh, o, n, rng, deg=(0.0, 30.0), offset=(-3.0, 4.0))
        if got is None:
            continue
        body, deg, shift, nt = got
        w, m = _moved(body, rng)
        mops = openings(m)  # the veins' and mitral cuts (the flat cap closes the new opening)
        m, h = filled_bulge(m, *w.plane(o + shift * n, nt), rng)
        if k % 3 == 0:
            out, tag = isosurface(voxelise(m, [float(rng.uniform(0.9, 1.6))] * 3), float(rng.uniform(0.6, 1.0))), "blur"
        elif k % 3 == 1:
            out, tag = isosurface(voxelise(m, _thick(rng))), "thick_stair"
        else:
            out, tag = map_like(m, float(rng.uniform(3.0, 4.0)), 0.4, rng), "eam"
        if mops:
            out = recut(out, mops, [0.0] * len(mops), np.full((1, 3), 1e9))
        yield f"{name}~tilt{deg:.0f}_cut{shift:+.1f}_bulge{h:+.1f}_{tag}-no_laa", out, None, False

    from laa_core.segmentation.phantoms import FAMILIES, make_phantom

    for k in range(8):
        fam = FAMILIES[k % len(FAMILIES)]
        rng = _rng(f"phantom{800 + k}")
        mesh, o, n = H3.phantom_with_truth(800 + k, fam)  # the true ostium as sets 3-5 take it
        if k % 2 == 0:  # the same phantom (its geometry follows the seed) on a thick-slice grid
            sp = _thick(rng)
            _, label, _ = make_phantom(800 + k, spacing=tuple(sp), source="synthetic", family=fam, with_mesh=False)
            mesh, tag = phantom_stair(label), f"thick{sp[0]:.1f}x{sp[2]:.1f}_stair"
        else:
            mesh, tag = map_like(mesh, float(rng.uniform(3.0, 4.0)), float(rng.uniform(0.3, 0.5)), rng), "eam"
        w = H2.Warp().add(H2.rigid(rng))
        wo, wn = w.plane(o, n)
        yield f"phantom_{800 + k}_{fam}~{tag}", H4.apply(mesh, w), {"origin": wo, "normal": wn}, True
    for k in range(4):
        fam = FAMILIES[k % len(FAMILIES)]
        rng = _rng(f"phantom{812 + k}nolaa")
        sp = _thick(rng)
        _, label, _ = make_phantom(812 + k, spacing=tuple(sp), source="synthetic", family=fam, with_mesh=False)
        w = H2.Warp().add(H2.rigid(rng))
        yield f"phantom_{812 + k}~body_thick{sp[0]:.1f}x{sp[2]:.1f}_stair-no_laa", H4.apply(phantom_stair(label, (1,)), w), None, False


def phantom_stair(label, labels=(1, 2)):
    """The staircase surface (:func:`isosurface`) of a phantom's ``labels`` on its own grid (mm)."""
    import pyvista as pv
    import SimpleITK as sitk

    a = np.isin(sitk.GetArrayFromImage(label), labels).astype(np.float32)
    a = np.pad(a, 2)
    sp = np.asarray(label.GetSpacing())
    img = pv.ImageData(dimensions=a.shape[::-1], spacing=sp, origin=np.asarray(label.GetOrigin()) - 2 * sp)
    img.point_data["m"] = a.ravel()
    return isosurface(img)


def main():
    H3.frozen_main("heldout6", "Frozen held-out set 6 (benchmarks/bench_ostium_heldout6.py, issue 12 session 8): the "
                   "reader planes of the base atria (and the phantoms' true ostia) carried through each variant's "
                   "rigid motion and scaling (origin f(o), normal J^-T n); voxelising, re-meshing and re-cutting the "
                   "openings keep them; written before the method was run on these variants.",
                   cases, "Ostium benchmark, frozen held-out set 6 (bench_ostium_heldout6.py)",
                   reference=H4.tolerant_reference("heldout6"))


if __name__ == "__main__":
    main()
