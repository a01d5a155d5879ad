"""Cut the LAA off the atrium with the ostium plane and re-mesh it isotropically."""
from __future__ import annotations

import logging

import numpy as np

from laa_core.io.mesh import MeshError, TriMesh
from laa_core.io.mesh_check import boundary_loops, largest_component, remesh_isotropic
from laa_core.surface.errors import ClipError
from laa_core.surface.plane import (Plane, closed_section_loops_faces, point_in_polygon_2d,
                                    polygon_area_2d)
from laa_core.surface.topology import cap_holes, compact, edge_counts, edge_face_components, face_components

log = logging.getLogger(__name__)

#: The kept part may be at most this fraction of the atrium's area (else the normal is flipped).
MAX_AREA_FRACTION = 0.5
#: The kept part must have at least this area (mm^2): a few mm^2 is a grazing cut, not an LAA.
MIN_AREA_MM2 = 30.0


def default_edge_length(area_mm2: float) -> float:
    """Target edge length (mm) for re-meshing an LAA of this surface area: ~1 mm for a typical LAA."""
    return float(np.clip(0.018 * np.sqrt(max(area_mm2, 1.0)), 0.5, 1.2))


def clip_laa(atrium: TriMesh, plane: Plane, target_edge_mm: float | None = None,
             remesh: bool = True) -> TriMesh:
    """The appendage cut off ``atrium`` by ``plane``: an open, re-meshed surface.

    ``atrium``: closed (or open) surface in mm. ``plane``: :class:`Plane` whose normal
    points into the LAA. The surface is cut exactly along one contour of the plane's
    section: the one that contains (or is nearest to) the plane's origin; the part of
    the surface beyond it, on the normal's side, is kept. Other places where the atrium
    crosses the plane are ignored, and an appendage that folds back across the plane
    (a chicken wing) stays whole.
    The piece is re-meshed (pymeshlab isotropic remeshing, ``target_edge_mm``, default
    from its size, ~1 mm) with its ostium boundary kept on the plane.

    Returns a :class:`TriMesh` with one boundary loop (the ostium) and
    ``meta["plane"]``. Raises :class:`ClipError` when the plane misses the mesh, when
    the kept part is tiny or most of the atrium (normal pointing the wrong way), or when
    the contour does not separate the appendage (a handle) or leaves several openings.
    """
    if isinstance(plane, dict):
        plane = Plane.from_dict(plane)
    elif not isinstance(plane, Plane):
        plane = Plane(*plane)
    if atrium.n_faces < 4:
        raise ClipError("the atrium mesh has fewer than 4 faces: import a real atrium surface")
    n_orig = atrium.n_verts
    atrium, cap = cap_holes(atrium)  # open atria: veins / mitral valve closed for the cut
    d = plane.signed_distance(atrium.verts)
    d = np.where(np.abs(d) < 1e-9, 1e-9, d)  # as in the section: a vertex on the plane counts as beyond it
    if d.max() <= 0 or d.min() >= 0:
        side = "behind" if d.max() <= 0 else "in front of"
        raise ClipError(f"the plane misses the atrium (the whole mesh lies {side} it, "
                        f"{np.abs(d).min():.1f} mm away at the nearest): move its origin onto the LAA neck")

    loops = closed_section_loops_faces(atrium, plane)
    if not loops:
        raise ClipError("the plane touches the atrium but cuts no closed contour: move it onto the LAA neck")
    loop, band = _pick_loop(loops, plane)
    dist = float(np.min(np.linalg.norm(loop - plane.origin, axis=1)))
    inside = point_in_polygon_2d(np.zeros(2), plane.to_2d(loop))
    if not inside and dist > 15.0:
        raise ClipError(f"the plane's origin is {dist:.0f} mm from the nearest cut contour: "
                        "put the origin inside the LAA's ostium")

    notes: list[str] = []
    try:
        laa = _cut_along_loop(atrium, d, band)
    except ClipError as exc:
        if "handle" not in str(exc):
            raise
        laa, notes = _cut_halfspace(atrium, d, loop)
        log.warning("clip: %s", "; ".join(notes) or "surface with a handle, cut by the half-space")

    if cap.any():
        cap_pts = atrium.verts[n_orig:]
        if np.min(np.linalg.norm(laa.verts[:, None, :] - cap_pts[None], axis=2)) < 1e-6:
            raise ClipError("the part cut off contains an opening of the atrium (a vein or the mitral "
                            "valve), not only the appendage: move the plane onto the LAA neck")
    frac = laa.area / max(atrium.area, 1e-9)
    if frac > MAX_AREA_FRACTION:
        raise ClipError(f"the part on the normal's side is {100 * frac:.0f}% of the atrium, not an appendage: "
                        "the normal probably points into the atrial body; flip it")
    if laa.area < MIN_AREA_MM2:
        raise ClipError(f"the part cut off is only {laa.area:.1f} mm^2: the plane grazes the surface; "
                        "move it toward the atrial body")
    try:
        n_open = len(boundary_loops(laa))
    except MeshError:  # a pinched border: no single ostium contour to measure
        raise ClipError("the cut's border touches itself at a vertex: move or tilt the plane a little "
                        "so that it crosses the neck cleanly") from None
    if n_open != 1:
        raise ClipError(f"the plane cuts the appendage into a piece with {n_open} openings: "
                        "tilt or move the plane so that it crosses only the neck once")

    if remesh:
        h = float(target_edge_mm) if target_edge_mm else default_edge_length(laa.area)
        if not (0.05 <= h <= 20):
            raise ClipError(f"target edge length {h} mm is out of range (0.05-20 mm)")
        laa = remesh_open(laa, h, plane)
    laa.meta.update({"plane": plane.to_dict(), "source": "clip_laa", "warnings": notes,
                     "target_edge_mm": None if not remesh else h})
    return laa


def _pick_loop(loops, plane: Plane):
    """The smallest closed section contour containing the plane's origin, else the nearest one.

    ``loops``: ``[(points (k, 3), faces (k,)), ...]``; returns one such pair.
    """
    containing = [lp for lp in loops if point_in_polygon_2d(np.zeros(2), plane.to_2d(lp[0]))]
    if containing:
        return min(containing, key=lambda lp: polygon_area_2d(plane.to_2d(lp[0])))
    return min(loops, key=lambda lp: np.min(np.linalg.norm(lp[0] - plane.origin, axis=1)))


def _cut_along_loop(mesh: TriMesh, d: np.ndarray, band: np.ndarray) -> TriMesh:
    """The surface on the positive side of one section contour, cut exactly along it.

    ``d`` (n,): signed distances to the plane; ``band``: the faces the contour crosses.
    Only this contour is cut: parts of the appendage that fold back across the plane
    elsewhere stay attached (a chicken wing whose tip re-crosses the plane is kept whole).
    """
    keep = np.ones(mesh.n_faces, bool)
    keep[band] = False
    n, labels = edge_face_components(mesh.faces, keep)
    band_verts = np.unique(mesh.faces[band])
    pos_band = np.zeros(mesh.n_verts, bool)
    neg_band = np.zeros(mesh.n_verts, bool)
    pos_band[band_verts[d[band_verts] > 0]] = True
    neg_band[band_verts[d[band_verts] <= 0]] = True
    side = np.zeros(n, dtype=np.int64)  # +1 appendage side, -1 body side, 0 untouched
    for k in range(n):
        verts = np.unique(mesh.faces[labels == k])
        p, q = bool(pos_band[verts].any()), bool(neg_band[verts].any())
        if p and q:
            raise ClipError("the plane's cut around the appendage does not separate it from the atrium "
                            "(the surface has a handle there): move or tilt the plane")
        side[k] = 1 if p else (-1 if q else 0)
    laa_faces = np.isin(labels, np.flatnonzero(side == 1))
    if not laa_faces.any():
        raise ClipError("the plane cuts nothing off the atrium on the side its normal points to")
    in_laa = np.zeros(mesh.n_verts, bool)
    in_laa[np.unique(mesh.faces[laa_faces])] = True
    in_band = np.zeros(mesh.n_verts, bool)
    in_band[band_verts] = True
    f = np.where(in_band, d, np.where(in_laa, np.abs(d) + 1e-6, -(np.abs(d) + 1e-6)))
    return largest_component(_clip_scalar(mesh, f))


def _clip_scalar(mesh: TriMesh, f: np.ndarray) -> TriMesh:
    """The part of ``mesh`` where the per-vertex scalar ``f`` (n,) is > 0, cut exactly at f = 0."""
    import pyvista as pv
    import vtk

    poly = mesh.to_pyvista()
    poly.point_data["f"] = f
    poly.set_active_scalars("f")
    clip = vtk.vtkClipPolyData()
    clip.SetInputData(poly)
    clip.GenerateClipScalarsOff()
    clip.SetValue(0.0)
    clip.Update()
    out = pv.wrap(clip.GetOutput())
    if out.n_cells == 0:
        raise ClipError("the plane cuts nothing off the atrium")
    out = out.triangulate().clean(tolerance=1e-9, absolute=True)
    cut = TriMesh.from_pyvista(out)
    # Drop zero-area slivers the clip can leave next to the plane.
    return compact(TriMesh(cut.verts, cut.faces[cut.face_areas() > 1e-10]))


def _cut_halfspace(mesh: TriMesh, d: np.ndarray, loop: np.ndarray) -> tuple[TriMesh, list[str]]:
    """Fallback for a surface with a handle: the piece beyond the plane that the contour
    ``loop`` (k, 3) borders; its other openings on the plane are capped.

    Returns ``(mesh with one boundary loop, notes)``.
    """
    from scipy.spatial import cKDTree

    pieces = _clip_scalar(mesh, d)
    n, labels = face_components(pieces)
    tree = cKDTree(loop)
    best, best_d = None, np.inf
    for k in range(n):
        part = compact(TriMesh(pieces.verts, pieces.faces[labels == k]))
        try:
            bl = boundary_loops(part)
        except MeshError:  # a piece with a pinched border cannot be the appendage
            continue
        if not bl:
            continue
        med = min(float(np.median(tree.query(part.verts[b])[0])) for b in bl)
        if med < best_d:
            best, best_d = part, med
    if best is None:
        raise ClipError("the plane cuts nothing off the atrium")
    loops = boundary_loops(best)
    ost = min(range(len(loops)), key=lambda i: float(np.median(tree.query(best.verts[loops[i]])[0])))
    notes = []
    faces = [best.faces]
    verts = best.verts
    for i, b in enumerate(loops):
        if i == ost:
            continue
        # A fan from the opening's centroid; boundary edges run a->b in the faces, so the
        # cap runs b->a to keep the orientation consistent.
        c = len(verts)
        verts = np.vstack([verts, verts[b].mean(axis=0)])
        faces.append(np.stack([np.roll(b, -1), b, np.full(len(b), c)], axis=1))
        notes.append(f"the appendage touches the atrium beyond the plane; an extra opening of "
                     f"{len(b)} edges there was closed")
    return TriMesh(verts, np.vstack(faces)), notes


def remesh_open(mesh: TriMesh, target_edge_mm: float, plane: Plane | None = None,
                iterations: int = 6) -> TriMesh:
    """Isotropic re-meshing of an open surface to ``target_edge_mm`` (pymeshlab), border kept.

    Uses :func:`laa_core.io.mesh_check.remesh_isotropic`, or pymeshlab directly with
    ``iterations`` when that fails. Border vertices are projected back onto ``plane`` when
    given. When re-meshing changes the border, the un-remeshed cut is kept.
    """
    try:
        out = remesh_isotropic(mesh, target_edge_mm)
    except MeshError as exc:
        log.info("remesh_isotropic failed (%s); calling pymeshlab directly", exc)
        out = _pymeshlab_remesh(mesh, target_edge_mm, iterations)
    out = compact(out)
    try:
        loops = boundary_loops(out)
    except MeshError:  # a pinched border
        loops = []
    _, counts = edge_counts(out.faces)
    if len(loops) != 1 or np.any(counts > 2):
        log.info("re-meshing changed the border (%d loops); keeping the un-remeshed cut", len(loops))
        out = mesh.copy()
        loops = boundary_loops(out)
    if plane is not None and loops:
        b = loops[0]
        out.verts[b] -= np.outer(plane.signed_distance(out.verts[b]), plane.normal)
    out.meta = dict(mesh.meta)
    return out


def _pymeshlab_remesh(mesh: TriMesh, h: float, iterations: int) -> TriMesh:
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.verts, face_matrix=mesh.faces.astype(np.int32)))
    value = pymeshlab.PureValue(h) if hasattr(pymeshlab, "PureValue") else pymeshlab.AbsoluteValue(h)
    ms.meshing_isotropic_explicit_remeshing(iterations=iterations, targetlen=value, featuredeg=60.0,
                                            checksurfdist=False, adaptive=False)
    m = ms.current_mesh()
    return TriMesh(np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64))
