"""An eighth frozen held-out set for the ostium (issue 12, session 11): oblique staircases, holes through a staircase appendage.

    .venv/bin/python benchmarks/bench_ostium_heldout8.py [--write-reference] [--render all|bad|none]
        [--label TEXT] [--results-name NAME] [--out DIR]

Made, and its reference planes written to ``benchmarks/ostium_reference.json`` (``"heldout8"``),
before the method ran on any of its cases; then run once with main's code (6f4f3ad, "before").
Not used for tuning; its builder did not study the failures. It is meant to judge a change for
thick-slice staircases (the terraces of a binary mask's marching cubes inflate
``classify_openings``' rim test, so cut veins are filed as holes and closed): such a change must
keep cut veins open on staircases AND still take a real hole in a staircase appendage for a
hole, which is the case the rim test protects. Operations and combinations none of sets 1-7
uses (their lists: the docstrings of ``bench_ostium_heldout4.py`` to ``bench_ostium_heldout7.py``
and docs/OSTIUM.md section 6). Set 6 voxelised on the world axes after a random move, set 7 with
the slice normal within 20 deg of the appendage's axis (the reader's normal n) or in the ostium
plane (+-10 deg); here **every grid is oblique to the appendage: its slice normal 30-70 deg from
n** (:func:`bench_ostium_heldout5.tilt`, then :func:`bench_ostium_heldout7.placed`, which also
scales by 0.9-1.1), anisotropic in plane, and the mask meshed by discrete marching cubes (a
staircase) unless said otherwise:

- ``oblA``: an MRI-like grid, **coarse pixels** (1.0-1.4 mm in plane, each axis its own) and
  1.8-2.6 mm slices, 30-50 deg from n, no hole (sets 6-7: pixels 0.5-0.9 mm);
- ``oblB`` + ``tiphole``: **fine pixels, very thick slices** (0.45-0.6 mm, 3.5-5.0 mm: set 7 at most
  4.0), 50-70 deg from n, with a **hole of 4-8 mm radius at the appendage's tip** (its loop can
  look like a cut vein: flat, a tube of about its size behind it);
- ``oblC`` + ``midhole`` / ``neckhole``: thin slices (0.6-1.0 mm pixels, 1.25-2.0 mm slices),
  30-70 deg, with a **3-6 mm hole half-way along the appendage's wall** (even bases) or a **3-5 mm
  one 2-5 mm beyond the reader's plane** (odd bases);
- ``oblD`` + ``bodyhole`` + ``veinhole`` (0.5-0.75 mm, 2.5-3.5 mm slices, 30-70 deg): a **4-7 mm
  hole on the body** (30 mm from the origin, the tip and the openings) and a **3-5 mm one on the
  body beside a cut vein** (its rim 1.5-4 mm from the vein's loop); the closed bases (kit_la_mri,
  asc2018, the CT fixture) get a second body hole instead;
- ``oblE`` + ``sinc`` + ``dec`` + a hole: a **segmentation program's export**: the oblique
  thick-slice staircase (0.6-0.9 mm, 2.0-3.0 mm slices) smoothed by 20 windowed-sinc iterations at
  a pass band of 10^(-4 f), f 0.3-0.6 (3D Slicer's "smoothing factor"; set 7: 3-6 iterations on
  isotropic staircases), then quadric decimation to 40-70 % of its triangles, and a hole at the
  tip, half-way or near the neck in turn (even bases).

The holes are punched after the staircase is made and its openings re-cut (so they are real holes
in the delivered surface, not capped by the voxelisation), with
:func:`bench_ostium._punch_hole` (the faces within the radius of a centre); a hole that does not
give exactly one new clean loop, or leaves the surface in two pieces, is drawn again (another
centre, or 0.85 / 0.7 of the radius; the label gives the radius used). Holes keep the reference
plane: the expected outcome is the appendage cut at its neck, or a clear refusal.

**Atria without an appendage, cut styles none of sets 3-7 used**, on those grids and on the
export-like surface:

- ``lbl``: **cut in the mask, not the mesh** (even bases): the voxels beyond the reader's plane
  (moved -1..+3 mm, tilted 0-25 deg) connected to the tip, **dilated by 1.5-3 mm** into the body
  (a segmentation's appendage label painted generously) and subtracted from the atrium's mask, so
  the mouth is a rounded shallow crater with no seam; a component that reaches beyond the
  appendage (more than 40 mm from the plane's origin, or near a cut vein) is rejected and the
  next shift tried;
- ``stump_open``: a **stump 4-8 mm long, tilted 20-40 deg, left open at its end** (odd bases;
  set 7's open mouth was at -2..+2 mm and 0-15 deg, its stumps closed): the flat-capped body of
  :func:`bench_ostium_heldout5._oblique_body` voxelised and its end re-cut 1 mm inside the cap as
  an extra opening (a tube-like loop the size of the neck, like a cut vein's);
- and four phantoms (seeds 1010-1013) whose appendage label, dilated by 1.5-3 mm, is taken out of
  the body label (sets 4, 6, 7 meshed the body label as it is), meshed at 1.5 mm and then put on an
  oblique grid.

Each base atrium (the nine shared atria, read in place, and the shipped real-CT fixture) gets
``oblA``, ``oblB`` + tip hole, ``oblC`` + wall hole and ``oblD`` + body holes, and the even ones
``oblE``; every variant's cut veins and mitral opening are re-cut by their own planes at the base's
level (:func:`bench_ostium_heldout6.recut`). Ten segmentation phantoms of new seeds (1000-1009) go
through the five operations in turn. The reference plane moves with the scaling and rotation
(origin f(o), normal J^-T n, :meth:`bench_ostium_heldout2.Warp.plane`); voxelising, smoothing,
decimation, holes and the openings' cuts keep it. Every surface is checked as it is made
(:func:`_checked`: edge-manifold, one piece, the boundary loops expected: the base's openings, the
holes, the open stump). Results: ``results/ostium_bench_heldout8_before.md``; renders
(``--render bad``) in ``results/ostium/heldout8/``.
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
import bench_ostium_heldout7 as H7  # noqa: E402

#: The grids: (angle of the slice normal to the appendage's axis, deg), (in-plane spacing, mm,
#: drawn per axis), (slice distance, mm).
GRIDS = {
    "oblA": ((30.0, 50.0), (1.0, 1.4), (1.8, 2.6)),
    "oblB": ((50.0, 70.0), (0.45, 0.6), (3.5, 5.0)),
    "oblC": ((30.0, 70.0), (0.6, 1.0), (1.25, 2.0)),
    "oblD": ((30.0, 70.0), (0.5, 0.75), (2.5, 3.5)),
    "oblE": ((30.0, 70.0), (0.6, 0.9), (2.0, 3.0)),
}
#: Hole radii (mm) by place.
HOLE_MM = {"tip": (4.0, 8.0), "mid": (3.0, 6.0), "neck": (3.0, 5.0), "body": (4.0, 7.0), "vein": (3.0, 5.0)}


#: The set's key in ``ostium_reference.json``, what its stored planes are, and its table's title.
KEY = "heldout8"
ABOUT = ("Frozen held-out set 8 (benchmarks/bench_ostium_heldout8.py, issue 12 session 11): the reader planes of the "
         "base atria (and the phantoms' true ostia) carried through each variant's scaling and rotation (origin f(o), "
         "normal J^-T n); voxelising on grids oblique to the appendage (30-70 deg), smoothing, decimation, holes "
         "punched in the appendage and the body and re-cutting the openings keep them; written before the method was "
         "run on these variants.")
TITLE = "Ostium benchmark, frozen held-out set 8 (bench_ostium_heldout8.py)"


def _rng(name: str) -> np.random.Generator:
    return H2.seeded_rng(KEY, name)


def on_grid(mesh, n, grid, rng):
    """``mesh`` scaled, turned and moved (:func:`bench_ostium_heldout7.placed`) so that the grid's
    slice normal (z) lies at the ``grid``'s angle to ``n``, and voxelised there:
    ``(warp, moved mesh, binary image, spacing (3,), angle deg)``."""
    deg, inplane, thick = GRIDS[grid]
    axis, ang = H5.tilt(n, rng, deg)
    w, m = H7.placed(mesh, axis, rng)
    sp = np.array([rng.uniform(*inplane), rng.uniform(*inplane), rng.uniform(*thick)])
    return w, m, H6.voxelise(m, sp), sp, ang


def surface(img, grid, rng):
    """The staircase of ``img`` (:func:`bench_ostium_heldout6.isosurface`); for ``oblE`` smoothed and
    decimated as a segmentation program exports it. ``(mesh, label suffix)``."""
    from laa_core.surface.meshing import decimate

    out = H6.isosurface(img)
    if grid != "oblE":
        return out, "_stair"
    f, keep = float(rng.uniform(0.3, 0.6)), float(rng.uniform(0.4, 0.7))
    out = H7.sinc_few(out, 20, 10.0 ** (-4.0 * f))
    return H3._clean(decimate(out, int(keep * out.n_faces))), f"_sinc{f:.2f}_dec{100 * keep:.0f}"


def _sound(mesh, n_loops):
    """True when ``mesh`` is edge-manifold, one piece (faces joined through vertices) and has
    exactly ``n_loops`` simple boundary loops."""
    from laa_core.io.mesh import MeshError
    from laa_core.surface.topology import boundary_loops, edge_counts, face_components

    try:
        loops = boundary_loops(mesh)
    except MeshError:
        return False
    return bool(edge_counts(mesh.faces)[1].max() <= 2) and face_components(mesh)[0] == 1 and len(loops) == n_loops


def expected_loops(mops, n_holes=0):
    """The boundary loops a remade surface may have: one per opening of ``mops`` (centre, axis,
    diameter) plus ``n_holes``, or one fewer where two openings lie side by side (rims within 5 mm:
    kit_ssm_la_05's 7.5 mm opening and the vein beside it become one loop on some grids, as on set
    7's map)."""
    c, d = np.array([op[0] for op in mops]).reshape(-1, 3), np.array([op[2] for op in mops])
    gap = np.linalg.norm(c[:, None] - c[None], axis=2) - 0.5 * (d[:, None] + d[None]) + np.diag(np.full(len(d), np.inf))
    return (len(mops) + n_holes,) + ((len(mops) + n_holes - 1,) if (gap < 5.0).any() else ())


def _checked(name, mesh, counts):
    """``mesh``, after checking it is sound (:func:`_sound`) with one of ``counts`` boundary loops."""
    assert any(_sound(mesh, k) for k in counts), (name, counts)
    return mesh


def punched(mesh, centres, radius):
    """``mesh`` with one more boundary loop: a hole of ``radius`` mm (or 0.85, 0.7 of it) at the first
    of ``centres`` where it is one clean new loop and the surface stays one piece
    (:func:`bench_ostium._punch_hole`). ``(mesh, radius used)``."""
    from laa_core.surface.topology import boundary_loops

    want = len(boundary_loops(mesh)) + 1
    for r in (radius, 0.85 * radius, 0.7 * radius):
        for c in centres:
            m = B._punch_hole(mesh, c, r)
            if _sound(m, want):
                return m, r
    raise RuntimeError("no clean hole")


def appendage_tip(mesh, o, n):
    """The appendage's tip (3,) mm: the vertex farthest beyond the reader's plane (o, n) of the part
    :func:`laa_core.surface.clip_laa` cuts off along it, or, where that part holds an opening
    (kit_ssm_la_02), :func:`bench_ostium._tip_of`. (On kit_ssm_la_04 ``_tip_of`` lies on a vein
    that reaches farther beyond the plane than the appendage.)"""
    from laa_core.surface import Plane, clip_laa
    from laa_core.surface.errors import SurfaceError

    try:
        laa = clip_laa(mesh, Plane(o, n), remesh=False)
    except SurfaceError:
        return B._tip_of(mesh, {"origin": o, "normal": n})
    return laa.verts[int(np.argmax((laa.verts - o) @ n))]


def appendage_vertices(out, wo, wn, wtip):
    """The vertices of ``out`` on the appendage: beyond the reader's plane (wo, wn), joined to the
    vertex nearest the tip ``wtip`` by edges beyond it, within 25 mm of the plane's axis and 8 mm or
    more from every boundary loop (the cut veins)."""
    from scipy.sparse.csgraph import connected_components

    from laa_core.surface.topology import boundary_loops, vertex_graph

    q = out.verts - wo
    beyond = np.flatnonzero(q @ wn > 0)
    _, lab = connected_components(vertex_graph(out)[beyond][:, beyond], directed=False)
    part = beyond[lab == lab[int(np.argmin(np.linalg.norm(out.verts[beyond] - wtip, axis=1)))]]
    rim = np.concatenate([np.zeros(0, np.int64)] + boundary_loops(out))
    far = np.full(len(part), np.inf) if not len(rim) else \
        np.min(np.linalg.norm(out.verts[part][:, None] - out.verts[rim][None], axis=2), axis=1)
    off = np.linalg.norm(np.cross(q[part], wn), axis=1)
    return part[(off < 25.0) & (far >= 8.0)]


def hole_centres(out, wo, wn, wtip, place, rng, k=12):
    """Up to ``k`` candidate centres (mm) for a hole at ``place``: "tip" (the vertices of ``out``
    nearest the moved tip ``wtip``), "mid" (appendage vertices at 40-60 % of the tip's depth) or
    "neck" (appendage vertices 2-5 mm beyond the plane, within 14 mm of its origin or 3 mm of the
    nearest such vertex's distance: a phantom's wide neck)."""
    if place == "tip":
        return out.verts[np.argsort(np.linalg.norm(out.verts - wtip, axis=1))[:k]]
    idx = appendage_vertices(out, wo, wn, wtip)
    d = (out.verts[idx] - wo) @ wn
    depth = float((wtip - wo) @ wn)
    if place == "mid":
        cand = idx[(d >= 0.4 * depth) & (d <= 0.6 * depth)]
    else:  # on the neck's wall, not the body's beyond the plane
        idx = idx[(d >= 2.0) & (d <= 5.0)]
        r = np.linalg.norm(out.verts[idx] - wo, axis=1)
        cand = idx[r <= max(14.0, r.min(initial=np.inf) + 3.0)]
    return out.verts[rng.permutation(cand)[:k]]


def vein_side_centres(out, radius, rng, k=12):
    """Candidate centres for a hole of ``radius`` on the body beside a cut vein: vertices whose
    distance to one vein's loop (not the largest loop, the mitral) is radius + 1.5-4 mm, on the
    body's side of the loop (1 mm or more inward along its axis). Empty when there is no vein."""
    loops = H4._loop_axes(out, kinds=None)
    veins = [v for v in loops if v[3] < max(x[3] for x in loops)] if len(loops) > 1 else []
    if not veins:
        return np.zeros((0, 3))
    lp, c, ax, _ = veins[int(rng.integers(len(veins)))]
    dist = np.min(np.linalg.norm(out.verts[:, None, :] - out.verts[lp][None], axis=2), axis=1)
    ok = (dist >= radius + 1.5) & (dist <= radius + 4.0) & ((out.verts - c) @ ax < -1.0)
    return out.verts[rng.permutation(np.flatnonzero(ok))[:k]]


def body_centres(out, wo, wtip, rng, k=12):
    return np.array([H2._far_vertex(out, [wo, wtip], 30.0, rng) for _ in range(k)])


#: The operation of each with-appendage variant: (grid, hole places).
OPS = {"A": ("oblA", ()), "B": ("oblB", ("tip",)), "C": ("oblC", ("mid",)), "C'": ("oblC", ("neck",)),
       "D": ("oblD", ("body", "vein")), "E": ("oblE", ("tip",)), "E'": ("oblE", ("mid",)), "E\"": ("oblE", ("neck",))}


def with_appendage(mesh, o, n, op, rng):
    """One variant ``op`` (a key of :data:`OPS`) of the atrium ``mesh`` whose reader plane is (o, n):
    ``(warp, surface, label)``."""
    grid, places = OPS[op]
    w, m, img, sp, ang = on_grid(mesh, n, grid, rng)
    out, suffix = surface(img, grid, rng)
    label = f"{grid}{sp[0]:.1f}x{sp[1]:.1f}x{sp[2]:.1f}_t{ang:.0f}{suffix}"
    mops = H6.openings(m)
    wo, wn = w.plane(o, n)
    if mops:
        out = H6.recut(out, mops, [0.0] * len(mops), H6.appendage_points(m, wo, wn))
    wtip = w(appendage_tip(mesh, o, n)[None])[0]
    for place in places:
        r = float(rng.uniform(*HOLE_MM[place]))
        if place == "vein":
            cand = vein_side_centres(out, r, rng)
            if not len(cand):  # a closed atrium: a second hole on the body
                place, r = "body", float(rng.uniform(*HOLE_MM["vein"]))
        if place == "body":
            cand = body_centres(out, wo, wtip, rng)
        elif place != "vein":
            cand = hole_centres(out, wo, wn, wtip, place, rng)
        out, r = punched(out, cand, r)
        label += f"_{place}hole{r:.1f}"
    return w, _checked(label, out, expected_loops(mops, len(places))), label


def mask_cut(mesh, o, n, rng, grid, tries=6):
    """``mesh`` without its appendage, cut in the mask on ``grid``: the voxels beyond the plane
    through o + shift n (shift -1..+3 mm) with ``n`` tilted 0-25 deg, connected (6-neighbours) to
    the tip, dilated by 1.5-3 mm and taken out of the atrium's mask; a component reaching more than
    40 mm from the plane's origin, or within the dilation + 3 mm of an opening's loop (beyond the
    appendage), is rejected and the next shift tried.
    ``(warp, moved mesh, image, spacing, grid angle, label)``."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    from laa_core.surface.topology import boundary_loops

    w, m, img, sp, ang = on_grid(mesh, n, grid, rng)
    a = np.asarray(img.point_data["m"]).reshape(img.dimensions[::-1]) > 0.5
    pts = np.asarray(img.points).reshape(tuple(img.dimensions[::-1]) + (3,))
    wtip = w(appendage_tip(mesh, o, n)[None])[0]
    nt, deg = H5.tilt(n, rng, (0.0, 25.0))
    dil = float(rng.uniform(1.5, 3.0))
    loops = boundary_loops(m)
    rim = cKDTree(m.verts[np.concatenate(loops)]) if loops else None
    shift0 = float(rng.uniform(-1.0, 3.0))
    for shift in (shift0 + 1.0 * j for j in range(tries)):
        wo, wn = w.plane(o + shift * n, nt)
        lab, _ = ndimage.label(a & (((pts - wo) @ wn) > 0))
        inside = np.argwhere(lab > 0)
        at = tuple(inside[np.argmin(np.linalg.norm(pts[lab > 0] - wtip, axis=1))])
        comp = lab == lab[at]
        if np.linalg.norm(pts[comp] - wo, axis=1).max() <= 40.0 and (rim is None or rim.query(pts[comp])[0].min() > dil + 3.0):
            break
    else:
        return None
    gone = ndimage.distance_transform_edt(~comp, sampling=tuple(sp[::-1])) <= dil
    img = img.copy()
    img.point_data["m"] = (a & ~gone).ravel().astype(np.float32)
    return w, m, img, sp, ang, f"tilt{deg:.0f}_cut{shift:+.1f}_lbl{dil:.1f}"


def without_appendage(name, mesh, o, n, k, rng):
    """The k-th base ``mesh`` without an appendage (``lbl`` for even k, ``stump_open`` for odd k), on
    a staircase (k % 4 in 0, 1) or the export-like surface (k % 4 in 2, 3): ``(surface, label)`` or None."""
    grid = ("oblB" if k % 8 == 0 else "oblD", "oblA", "oblE", "oblE")[k % 4]
    extra = []
    if k % 2 == 0:
        got = mask_cut(mesh, o, n, rng, grid)
        if got is None:
            return None
        w, m, img, sp, ang, style = got
    else:
        got = H5._oblique_body(mesh, o, n, rng, deg=(20.0, 40.0), offset=(4.0, 8.0))
        if got is None:
            return None
        body, deg, shift, nt = got
        c, _, d, inset = H7._mouth(body, o + shift * n, nt)
        w, m, img, sp, ang = on_grid(body, n, grid, rng)
        wc, wnt = w.plane(c, nt)
        s = float(np.linalg.norm(w(c[None] + wnt)[0] - wc))  # the uniform scaling
        extra = [(wc - inset * s * wnt, wnt, d * s)]
        style = f"tilt{deg:.0f}_cut{shift:+.1f}_stump_open"
    out, suffix = surface(img, grid, rng)
    mops = H6.openings(m) + extra  # the veins and the mitral (and the stump's open end)
    out = H6.recut(out, mops, [0.0] * len(mops), np.full((1, 3), 1e9))
    label = f"{name}~{style}_{grid}{sp[0]:.1f}x{sp[1]:.1f}x{sp[2]:.1f}_t{ang:.0f}{suffix}-no_laa"
    return _checked(label, out, expected_loops(mops)), label


def phantom_without_appendage(seed, family, rng, grid):
    """Phantom ``seed``'s body label with its appendage label, dilated by 1.5-3 mm, taken out
    (labelled 1.5 mm grid, staircase), then put on ``grid``: ``(surface, label)``."""
    import SimpleITK as sitk
    from scipy import ndimage

    from laa_core.segmentation.phantoms import make_phantom

    _, lab_img, _ = make_phantom(seed, spacing=1.5, source="synthetic", family=family, with_mesh=False)
    a = sitk.GetArrayFromImage(lab_img)
    dil = float(rng.uniform(1.5, 3.0))
    a = np.where((a == 1) & (ndimage.distance_transform_edt(a != 2, sampling=lab_img.GetSpacing()[::-1]) <= dil), 2, a)
    lab2 = sitk.GetImageFromArray(a)
    lab2.CopyInformation(lab_img)
    body = H6.phantom_stair(lab2, (1,))
    _, _, img, sp, ang = on_grid(body, H7._label_axis(lab_img), grid, rng)
    out, suffix = surface(img, grid, rng)
    label = f"phantom_{seed}~lbl{dil:.1f}_{grid}{sp[0]:.1f}x{sp[1]:.1f}x{sp[2]:.1f}_t{ang:.0f}{suffix}-no_laa"
    return _checked(label, out, (0,)), label


def cases():
    """(name, mesh, ref dict with origin/normal or None, has_laa)."""
    for k, (name, mesh, ref) in enumerate(H2.bases()):
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        ops = ("A", "B", "C" if k % 2 == 0 else "C'", "D") + ((("E", "E'", 'E"')[(k // 2) % 3],) if k % 2 == 0 else ())
        for op in ops:
            w, out, label = with_appendage(mesh, o, n, op, _rng(name + op))
            yield f"{name}~{label}", out, H7._ref(w, o, n), True

    for k, (name, mesh, ref) in enumerate(H2.bases()):
        o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
        got = without_appendage(name, mesh, o, n, k, _rng(name + "nolaa"))
        if got is not None:
            yield got[1], got[0], None, False

    from laa_core.segmentation.phantoms import FAMILIES

    phantom_ops = ("A", "B", "C", "D", "E", "A", "B", "C'", "D", "E'")
    for k in range(10):
        fam = FAMILIES[k % len(FAMILIES)]
        mesh, o, n = H3.phantom_with_truth(1000 + k, fam)
        w, out, label = with_appendage(mesh, o, n, phantom_ops[k], _rng(f"phantom{1000 + k}"))
        yield f"phantom_{1000 + k}_{fam}~{label}", out, H7._ref(w, o, n), True
    for k in range(4):
        fam = FAMILIES[k % len(FAMILIES)]
        out, label = phantom_without_appendage(1010 + k, fam, _rng(f"phantom{1010 + k}nolaa"),
                                               ("oblB", "oblE", "oblC", "oblA")[k])
        yield label, out, None, False


def main():
    """The command line of :func:`bench_ostium_heldout3.frozen_main` for :data:`KEY` (the mesh sizes
    checked to 3 %: :func:`bench_ostium_heldout4.tolerant_reference`)."""
    H3.frozen_main(KEY, ABOUT, cases, TITLE, reference=H4.tolerant_reference(KEY))


if __name__ == "__main__":
    main()
