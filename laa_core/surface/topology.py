"""Topology helpers of the surface room on :class:`TriMesh` arrays (edges, components, caps).

Plain numpy/scipy; used by meshing, clipping and measuring. Boundary loops, the
largest component and the signed volume are those of :mod:`laa_core.io.mesh_check`
(one implementation each).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from laa_core.io.mesh import TriMesh
from laa_core.io.mesh_check import boundary_loops, largest_component, signed_volume  # noqa: F401 - defined there


def edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges of ``faces`` (f, 3) and how many faces share each.

    Returns ``(edges (e, 2) int64 with edges[:, 0] < edges[:, 1], counts (e,) int64)``.
    """
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    return edges, counts


def is_watertight(mesh: TriMesh) -> bool:
    """True when every edge is shared by exactly two faces (closed, edge-manifold)."""
    if mesh.n_faces == 0:
        return False
    _, counts = edge_counts(mesh.faces)
    return bool(np.all(counts == 2))


def face_components(mesh: TriMesh) -> tuple[int, np.ndarray]:
    """Connected components of faces (sharing a vertex). Returns ``(n, labels (f,))``."""
    f = mesh.n_faces
    rows = np.repeat(np.arange(f), 3)
    adj = sp.csr_matrix((np.ones(3 * f), (rows, mesh.faces.ravel())), shape=(f, mesh.n_verts))
    ff = adj @ adj.T
    return connected_components(ff, directed=False)


def compact(mesh: TriMesh) -> TriMesh:
    """Drop vertices that no face uses (indices renumbered)."""
    used = np.unique(mesh.faces)
    remap = -np.ones(mesh.n_verts, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return TriMesh(mesh.verts[used], remap[mesh.faces], dict(mesh.meta))


def vertex_graph(mesh: TriMesh) -> sp.csr_matrix:
    """Sparse symmetric (n, n) graph of mesh edges weighted by their length (mm)."""
    edges, _ = edge_counts(mesh.faces)
    w = np.linalg.norm(mesh.verts[edges[:, 0]] - mesh.verts[edges[:, 1]], axis=1)
    w = np.maximum(w, 1e-9)
    g = sp.coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(mesh.n_verts, mesh.n_verts))
    return (g + g.T).tocsr()


def edge_face_components(faces: np.ndarray, keep: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Components of faces joined through shared edges (not just vertices).

    ``keep`` (f,) bool limits the graph to those faces; others get label -1.
    Returns ``(n_components, labels (f,))``.
    """
    f = faces.shape[0]
    keep = np.ones(f, bool) if keep is None else np.asarray(keep, bool)
    idx = np.flatnonzero(keep)
    sub = faces[idx]
    e = np.concatenate([sub[:, [0, 1]], sub[:, [1, 2]], sub[:, [2, 0]]])
    e = np.sort(e, axis=1)
    owner = np.tile(np.arange(len(idx)), 3)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, owner = e[order], owner[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    a, b = owner[:-1][same], owner[1:][same]
    g = sp.coo_matrix((np.ones(a.size), (a, b)), shape=(len(idx), len(idx)))
    n, lab = connected_components(g, directed=False)
    labels = -np.ones(f, dtype=np.int64)
    labels[idx] = lab
    return n, labels


def cap_holes(mesh: TriMesh) -> tuple[TriMesh, np.ndarray]:
    """Close every boundary loop with a fan from its centroid (orientation kept).

    For open atria (veins, mitral valve cut open). Returns ``(closed mesh, cap_faces
    (f,) bool)`` marking the added faces; the original vertices keep their indices.
    """
    loops = boundary_loops(mesh)
    if not loops:
        return mesh, np.zeros(mesh.n_faces, bool)
    verts, faces = [mesh.verts], [mesh.faces]
    nv = mesh.n_verts
    for b in loops:
        verts.append(mesh.verts[b].mean(axis=0)[None])
        # Boundary edges run a->b in the faces; the cap runs b->a.
        faces.append(np.stack([np.roll(b, -1), b, np.full(len(b), nv)], axis=1))
        nv += 1
    out = TriMesh(np.vstack(verts), np.vstack(faces), dict(mesh.meta))
    cap = np.zeros(out.n_faces, bool)
    cap[mesh.n_faces:] = True
    return out, cap


def vertex_normals(mesh: TriMesh) -> np.ndarray:
    """(n_verts, 3) unit area-weighted vertex normals of ``mesh``."""
    v, f = mesh.verts, mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for i in range(3):
        np.add.at(vn, f[:, i], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def taubin_smooth(mesh: TriMesh, passes: int, lam: float = 0.5, mu: float = -0.53) -> TriMesh:
    """A copy of ``mesh`` smoothed by ``passes`` Taubin steps (uniform Laplacian: a step
    ``lam`` toward the neighbours' mean, then ``mu`` < 0 back, which keeps the size: no
    shrinking). Removes roughness at the scale of a few edges (vertex noise, staircases)
    and leaves shapes much larger than the edges. Faces and vertex indices are kept."""
    if passes <= 0:
        return TriMesh(mesh.verts.copy(), mesh.faces, dict(mesh.meta))
    edges, _ = edge_counts(mesh.faces)
    n = mesh.n_verts
    a = sp.coo_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                      shape=(n, n)).tocsr()
    deg = np.maximum(np.asarray(a.sum(axis=1)).ravel(), 1.0)
    mean_of = sp.diags(1.0 / deg) @ a
    v = mesh.verts.astype(np.float64).copy()
    for _ in range(int(passes)):
        v = v + lam * (mean_of @ v - v)
        v = v + mu * (mean_of @ v - v)
    return TriMesh(v, mesh.faces, dict(mesh.meta))
