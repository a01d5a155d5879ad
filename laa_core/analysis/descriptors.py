"""Shape descriptors that clinicians use to describe an LAA: bend of the main axis, lobes, length/width.

All from the clipped LAA surface (mm, open at its ostium) alone:

1. ``g``: the geodesic distance of every vertex from the ostium loop along the
   mesh edges (Dijkstra, mm).
2. **Lobes** (0-dimensional persistence of the super-level sets of ``g``):
   sweeping ``g`` downwards from the deepest point, a new connected piece of
   surface is born at every local maximum (a lobe tip) and dies when it joins
   a deeper piece. A lobe is a piece that lives at least
   ``max(min_lobe_mm, min_lobe_frac · max g)`` mm; the deepest piece always
   counts. So small ripples do not count as lobes.
3. **Main axis**: the surface path of steepest descent from the deepest tip
   back to the ostium (Dijkstra predecessors); at ``n_bands`` equal steps of
   ``g`` along it, the centroid of the band of vertices around the path vertex
   (the band's connected component containing it) is a centreline point.
   ``length_mm`` is the centreline's length from the ostium centre.
4. **Bend angle**: with O the ostium centre, T the centreline's last point and
   B the centreline point farthest from the chord OT, the angle between OB and
   BT (degrees): 0 straight, 90 a right-angle bend, 180 folded back on itself.
5. **Width**: twice the mean distance of the band vertices from their
   centroid along the centreline (mm); ``length_width`` = length / width.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from laa_core.io.mesh import TriMesh
from laa_core.io.mesh_check import boundary_loops

from .errors import AnalysisError


def _edge_graph(mesh: TriMesh):
    f = mesh.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(mesh.verts[e[:, 0]] - mesh.verts[e[:, 1]], axis=1)
    n = mesh.n_verts
    G = coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    return G, e


def lobe_persistence(g: np.ndarray, edges: np.ndarray) -> list[float]:
    """Persistence (mm) of each super-level-set component of ``g`` on the graph ``edges``,
    deepest first (the deepest piece gets ``max g - min g``)."""
    order = np.argsort(-g, kind="stable")
    parent = np.full(len(g), -1)
    birth = np.zeros(len(g))
    nbrs: list[list[int]] = [[] for _ in range(len(g))]
    for a, b in edges:
        nbrs[a].append(b)
        nbrs[b].append(a)

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    pers = []
    for v in order:
        parent[v] = v
        birth[v] = g[v]
        for u in nbrs[v]:
            if parent[u] < 0:
                continue
            ru, rv = find(u), find(v)
            if ru == rv:
                continue
            young, old = (ru, rv) if birth[ru] < birth[rv] else (rv, ru)
            if young != v or birth[young] > g[v]:      # a real piece dies here (not the new vertex)
                pers.append(float(birth[young] - g[v]))
            parent[young] = old
    pers.append(float(g.max() - g.min()))
    return sorted(pers, reverse=True)


def describe(mesh: TriMesh, n_bands: int = 12, min_lobe_mm: float = 4.0, min_lobe_frac: float = 0.15) -> dict:
    """Descriptors of an LAA ``mesh`` (see module doc). Returns a JSON-safe dict:
    ``bend_deg``, ``n_lobes``, ``length_mm``, ``width_mm``, ``length_width``,
    ``geodesic_depth_mm`` and ``centreline`` ((k, 3) mm, as lists)."""
    loops = boundary_loops(mesh)
    if not loops:
        raise AnalysisError("the LAA mesh has no opening (ostium): clip it before describing its shape")
    loop = max(loops, key=len)
    G, edges = _edge_graph(mesh)
    g, pred, _ = dijkstra(G, indices=loop, min_only=True, return_predecessors=True)
    if not np.all(np.isfinite(g)):
        keep = np.isfinite(g)
        g = np.where(keep, g, 0.0)
    gmax = float(g.max())
    if gmax <= 0:
        raise AnalysisError("the LAA mesh is flat (no vertex away from the ostium)")
    pers = lobe_persistence(g, edges)
    thr = max(min_lobe_mm, min_lobe_frac * gmax)
    n_lobes = int(sum(p >= thr for p in pers))

    # steepest-descent path from the deepest tip
    path = [int(np.argmax(g))]
    while pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    path_g = g[path]
    o = mesh.verts[loop].mean(axis=0)
    h = gmax / n_bands
    pts, widths = [o], []
    for t in np.linspace(h / 2, gmax - h / 2, n_bands):
        band = np.flatnonzero(np.abs(g - t) <= h)          # overlapping bands: connected pieces
        if band.size < 3:
            continue
        anchor = path[int(np.argmin(np.abs(path_g - t)))]
        sub = G[band][:, band]
        _, comp = connected_components(sub, directed=False)
        where = np.flatnonzero(band == anchor)
        sel = band[comp == comp[where[0]]] if where.size else band
        c = mesh.verts[sel].mean(axis=0)
        pts.append(c)
        widths.append(2.0 * float(np.linalg.norm(mesh.verts[sel] - c, axis=1).mean()))
    C = np.array(pts)
    length = float(np.linalg.norm(np.diff(C, axis=0), axis=1).sum())
    T = C[-1]
    chord = T - o
    L = float(np.linalg.norm(chord))
    if L > 1e-9 and len(C) > 2:
        u = chord / L
        off = (C - o) - np.outer((C - o) @ u, u)
        B = C[int(np.argmax(np.linalg.norm(off, axis=1)))]
        a, b = B - o, T - B
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        bend = float(np.degrees(np.arccos(np.clip(a @ b / (na * nb), -1, 1)))) if na > 1e-9 and nb > 1e-9 else 0.0
    else:
        bend = 0.0
    width = float(np.mean(widths)) if widths else 0.0
    return {"bend_deg": bend, "n_lobes": n_lobes, "length_mm": length, "width_mm": width,
            "length_width": length / width if width > 0 else None, "geodesic_depth_mm": gmax,
            "centreline": C.tolist()}


#: (label, key, unit, decimals) of the descriptors shown in reports and tables.
DESCRIPTORS = [
    ("Bend of the main axis", "bend_deg", "°", 0),
    ("Lobes", "n_lobes", "", 0),
    ("Centreline length", "length_mm", "mm", 1),
    ("Length / width", "length_width", "", 2),
]
