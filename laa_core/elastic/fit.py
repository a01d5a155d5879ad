"""How close a matched endpoint got to its target: surface distances in mm (numpy)."""
from __future__ import annotations

import numpy as np

from .multires import closest_barycentric


def point_to_surface(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distance (p,) mm from each point (p, 3) to the triangle surface (verts (n, 3), faces (f, 3)).

    The closest point is searched on the 16 faces with the nearest centres (exact for the
    regular, nearly equilateral meshes the engine works on; an over-estimate otherwise).
    """
    fidx, w = closest_barycentric(points, verts, faces, k=16)
    tri = verts[faces[fidx]]
    proj = (w[:, :, None] * tri).sum(1)
    return np.linalg.norm(proj - points, axis=1)


def surface_distance(av: np.ndarray, af: np.ndarray, bv: np.ndarray, bf: np.ndarray) -> dict:
    """Symmetric surface distance between meshes A and B (mm).

    Both directed distances are measured from vertices (A's vertices to B's surface and B's
    to A's), pooled, and summarised: ``{"mean_mm", "p95_mm", "max_mm"}``. Zero when the two
    surfaces coincide, whatever their meshing; a part of B that A does not cover counts.
    """
    d = np.concatenate([point_to_surface(np.asarray(av, float), np.asarray(bv, float), np.asarray(bf)),
                        point_to_surface(np.asarray(bv, float), np.asarray(av, float), np.asarray(af))])
    return {"mean_mm": float(d.mean()), "p95_mm": float(np.percentile(d, 95)), "max_mm": float(d.max())}
