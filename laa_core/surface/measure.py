"""Clinical measurements of a clipped LAA: ostium size, depth, volume."""
from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from laa_core.io.mesh import TriMesh
from laa_core.io.mesh_check import boundary_loops
from laa_core.surface.errors import ClipError
from laa_core.surface.plane import Plane, polygon_area_2d


def feret_diameters(points_2d: np.ndarray) -> tuple[float, float]:
    """Minimum and maximum Feret (caliper) diameters (mm) of a planar point set (k, 2).

    Maximum: the largest distance between two points. Minimum: the smallest width
    between two parallel support lines (rotating calipers over the convex hull edges).
    """
    p = np.asarray(points_2d, dtype=np.float64)
    hull = p[ConvexHull(p).vertices]
    diff = hull[:, None, :] - hull[None, :, :]
    dmax = float(np.sqrt((diff ** 2).sum(-1)).max())
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    proj = hull @ normals.T  # (k, e)
    widths = proj.max(axis=0) - proj.min(axis=0)
    return float(widths.min()), dmax


def measure_laa(laa: TriMesh, plane: Plane) -> dict:
    """Ostium and size measurements of an LAA clipped by ``plane``.

    ``laa``: open surface (mm) with the ostium as its (largest) boundary loop.
    Returns a JSON-safe dict:

    - ``ostium_area_mm2``: area of the ostium contour projected on the plane (mm^2);
    - ``ostium_perimeter_mm``: length of that projected contour (mm);
    - ``ostium_dmin_mm``, ``ostium_dmax_mm``: minimum / maximum Feret (caliper) diameters
      of the projected contour (mm);
    - ``ostium_deq_mm``: diameter of the circle with the ostium's area (mm);
    - ``ostium_solidity``: the contour's area / its convex hull's area (1 for an oval; a plane
      that runs through a fold instead of across the neck gives a notched outline, < 1);
    - ``depth_mm``: the largest distance of the LAA surface from the ostium plane (mm)
      (not the centreline length: a folded chicken wing is shallower than it is long);
    - ``volume_ml``: volume enclosed by the LAA surface and the ostium plane (mL);
    - ``surface_area_mm2``: area of the LAA wall without the cap (mm^2);
    - ``ostium_center``: centroid of the ostium contour (x, y, z mm); ``n_verts``, ``n_faces``.

    Raises :class:`ClipError` when the mesh has no boundary loop (not clipped).
    """
    if not isinstance(plane, Plane):
        plane = Plane(*plane)
    loops = boundary_loops(laa)
    if not loops:
        raise ClipError("the LAA mesh has no opening: clip it with an ostium plane before measuring")
    loop = laa.verts[loops[0]]
    p2 = plane.to_2d(loop)
    area = polygon_area_2d(p2)
    perim = float(np.linalg.norm(p2 - np.roll(p2, -1, axis=0), axis=1).sum())
    dmin, dmax = feret_diameters(p2)
    hull = float(ConvexHull(p2).volume)
    # Volume: tetrahedra from a point on the plane; the planar cap then adds nothing.
    v = laa.verts[laa.faces] - plane.origin
    vol = abs(float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum()) / 6.0)
    depth = float(max(plane.signed_distance(laa.verts).max(), 0.0))
    return {
        "ostium_area_mm2": area,
        "ostium_perimeter_mm": perim,
        "ostium_dmin_mm": dmin,
        "ostium_dmax_mm": dmax,
        "ostium_deq_mm": float(2.0 * np.sqrt(area / np.pi)),
        "ostium_solidity": float(area / hull) if hull > 0 else 1.0,
        "depth_mm": depth,
        "volume_ml": vol / 1000.0,
        "surface_area_mm2": laa.area,
        "ostium_center": [float(x) for x in loop.mean(axis=0)],
        "n_verts": laa.n_verts,
        "n_faces": laa.n_faces,
    }
