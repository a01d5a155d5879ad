"""Mesh checks, repairs and re-meshing for triangle surfaces (open or closed).

Every function takes and returns :class:`~laa_core.io.mesh.TriMesh` (vertices in
mm). ``check_mesh`` finds what would break later steps (the elastic matcher, the
clipping, the volume measurement) and either repairs it, saying what it did in
the report, or raises :class:`~laa_core.io.mesh.MeshError` with a sentence the
user can act on.

Repairs done by ``check_mesh(repair=True)`` (each one listed in ``report.repairs``):

- duplicate vertices (same coordinates) merged;
- degenerate faces (repeated vertex or zero area) removed;
- duplicate faces (same three vertices) removed;
- unreferenced vertices removed;
- non-manifold vertices (two sheets touching at a vertex): split, one copy per fan;
- several connected components: all but the largest (by area) removed;
- inconsistent orientation: faces re-oriented consistently; closed surfaces
  and open ones with boundary loops get outward normals (positive volume).

Problems that are not repaired raise ``MeshError``: NaN/inf coordinates,
non-triangle faces, out-of-range indices, non-manifold edges (an edge shared
by more than two faces), a non-orientable surface, fewer than 4 faces left.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from laa_core.io.mesh import MeshError, TriMesh

__all__ = [
    "MeshReport", "check_mesh", "boundary_loops", "boundary_edges", "count_boundary_loops",
    "connected_components",
    "largest_component", "signed_volume", "orient_outward", "resample_mesh", "remesh_isotropic", "decimate",
    "LAA_FACE_BUDGET", "fit_face_budget",
]


# ----------------------------------------------------------------------------- topology
def _edges(faces: np.ndarray) -> np.ndarray:
    """(3f, 2) directed half-edges (a -> b) of the faces, in face order."""
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).reshape(3, -1, 2) \
        .transpose(1, 0, 2).reshape(-1, 2)


def _edge_keys(e: np.ndarray) -> np.ndarray:
    """One int64 key per (a, b) row (fast to sort and compare)."""
    return e[:, 0].astype(np.int64) * (int(e.max(initial=0)) + 1) + e[:, 1]


def _undirected_edge_counts(faces: np.ndarray):
    """Unique undirected edges (e, 2) (sorted pairs), the edge of each half-edge (3f,), and
    how many faces use each edge (e,)."""
    e = np.sort(_edges(faces), axis=1)
    _, first, inverse, counts = np.unique(_edge_keys(e), return_index=True, return_inverse=True,
                                          return_counts=True)
    return e[first], inverse.ravel(), counts


def boundary_edges(mesh: TriMesh) -> np.ndarray:
    """(b, 2) directed boundary half-edges (edges used by exactly one face), oriented as in their face."""
    he = _edges(mesh.faces)
    _, inverse, counts = _undirected_edge_counts(mesh.faces)
    return he[counts[inverse] == 1]


def boundary_loops(mesh: TriMesh) -> list[np.ndarray]:
    """Ordered boundary loops: a list of (k,) int64 vertex-index arrays, longest first.

    Each loop follows the boundary half-edges in the direction of their faces.
    A closed surface has none; an LAA clipped at its ostium has exactly one.
    Raises ``MeshError`` when the boundary is not a set of simple loops (a vertex
    where two boundary loops touch).
    """
    be = boundary_edges(mesh)
    if len(be) == 0:
        return []
    nxt: dict[int, int] = {}
    for a, b in be:
        a, b = int(a), int(b)
        if a in nxt:
            raise MeshError("the mesh boundary touches itself at a vertex (a non-manifold vertex); "
                            "re-mesh the surface or remove the pinched part")
        nxt[a] = b
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            if v not in nxt:
                raise MeshError("the mesh boundary is broken (inconsistently oriented faces along it); "
                                "run check_mesh(repair=True) first")
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def count_boundary_loops(mesh: TriMesh) -> int:
    """Number of boundary loops (orientation not needed: loops of the boundary-edge graph)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    uniq, _, counts = _undirected_edge_counts(mesh.faces)
    be = uniq[counts == 1]
    if len(be) == 0:
        return 0
    verts, inv = np.unique(be.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    g = coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(len(verts), len(verts)))
    return int(cc(g, directed=False)[0])


def connected_components(mesh: TriMesh) -> list[np.ndarray]:
    """Face-connected components: a list of (k,) face-index arrays, largest area first.

    Two faces are connected when they share a vertex.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    f = mesh.faces
    if len(f) == 0:
        return []
    n = mesh.n_verts
    # vertex graph from the face edges, then each face takes its first vertex's label
    e = _edges(f)
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, vlab = cc(g, directed=False)
    flab = vlab[f[:, 0]]
    areas = mesh.face_areas()
    labels = np.unique(flab)
    comps = [np.flatnonzero(flab == lab) for lab in labels]
    comps.sort(key=lambda c: (-areas[c].sum(), c[0]))
    return comps


def _vertex_fans(faces: np.ndarray, n_verts: int) -> np.ndarray:
    """(f, 3) fan label of each face corner: corners of one vertex with different labels lie in
    separate fans (the surface touches itself at that vertex: a non-manifold vertex)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    f = faces
    v = f.ravel()                                    # corner vertex, face order
    nxt = f[:, [1, 2, 0]].ravel()
    prv = f[:, [2, 0, 1]].ravel()
    # nodes: (vertex, neighbour) pairs; each corner links its two neighbours in the vertex's link
    keys_a = v * np.int64(n_verts) + nxt
    keys_b = v * np.int64(n_verts) + prv
    uniq, inv = np.unique(np.r_[keys_a, keys_b], return_inverse=True)
    ia, ib = inv[: len(v)], inv[len(v):]
    g = coo_matrix((np.ones(len(v)), (ia, ib)), shape=(len(uniq), len(uniq)))
    _, lab = cc(g, directed=False)
    return lab[ia].reshape(-1, 3)


def _split_nonmanifold_vertices(mesh: TriMesh) -> tuple[TriMesh, int]:
    """Give each extra fan of a non-manifold vertex its own copy of the vertex; (mesh, n_split)."""
    fan = _vertex_fans(mesh.faces, mesh.n_verts)
    v = mesh.faces.ravel()
    pairs = np.unique(np.c_[v, fan.ravel()], axis=0)          # (vertex, fan) pairs, sorted by vertex
    first = np.r_[True, pairs[1:, 0] != pairs[:-1, 0]]
    extra = pairs[~first]
    if len(extra) == 0:
        return mesh, 0
    new_index = {(int(a), int(b)): mesh.n_verts + k for k, (a, b) in enumerate(extra)}
    faces = mesh.faces.copy().ravel()
    fl = fan.ravel()
    for idx in np.flatnonzero(np.isin(v, extra[:, 0])):
        key = (int(v[idx]), int(fl[idx]))
        if key in new_index:
            faces[idx] = new_index[key]
    verts = np.vstack([mesh.verts, mesh.verts[extra[:, 0]]])
    return TriMesh(verts, faces.reshape(-1, 3), dict(mesh.meta)), int(len(np.unique(extra[:, 0])))


def _submesh(mesh: TriMesh, face_idx: np.ndarray) -> TriMesh:
    """The mesh made of the given faces, without unreferenced vertices."""
    faces = mesh.faces[face_idx]
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    return TriMesh(mesh.verts[used], inv.reshape(-1, 3), dict(mesh.meta))


def largest_component(mesh: TriMesh) -> TriMesh:
    """The connected component with the largest area (unreferenced vertices dropped)."""
    comps = connected_components(mesh)
    if not comps:
        raise MeshError("the mesh has no faces")
    return _submesh(mesh, comps[0])


def signed_volume(mesh: TriMesh) -> float:
    """Enclosed volume in mm^3, positive for outward normals.

    For an open surface the boundary loops are closed by fans to each loop's
    centroid (exact for a planar ostium).
    """
    v = mesh.verts
    c = v.mean(axis=0) if mesh.n_verts else np.zeros(3)
    tri = v[mesh.faces] - c
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if mesh.n_faces:
        for loop in boundary_loops(mesh):
            p = v[loop] - c
            q = p.mean(axis=0)
            a, b = p[::-1], np.roll(p[::-1], -1, axis=0)  # cap faces run against the boundary
            vol += np.einsum("j,ij->i", q, np.cross(a, b)).sum() / 6.0
    return float(vol)


# ----------------------------------------------------------------------------- orientation
def _orient_consistently(mesh: TriMesh) -> tuple[np.ndarray, bool]:
    """Faces flipped so that neighbours agree; returns (faces, changed).

    Raises ``MeshError`` for a non-orientable surface (e.g. a Moebius strip).
    """
    from collections import deque

    f = mesh.faces.copy()
    nf = len(f)
    uniq, inverse, counts = _undirected_edge_counts(f)
    if np.any(counts > 2):
        raise MeshError(f"the mesh has {int(np.sum(counts > 2))} non-manifold edges (shared by more "
                        "than two faces); it cannot be used as a surface — re-mesh it")
    he = _edges(f)
    if len(np.unique(_edge_keys(he))) == len(he):  # every interior edge runs both ways: consistent
        return f, False
    face_of = np.repeat(np.arange(nf), 3)
    # for each interior edge the two faces and whether they traverse it in the same direction
    order = np.argsort(inverse, kind="stable")
    inv_sorted = inverse[order]
    pairs = order
    # group half-edges by undirected edge
    starts = np.flatnonzero(np.r_[True, inv_sorted[1:] != inv_sorted[:-1]])
    ends = np.r_[starts[1:], len(inv_sorted)]
    two = (ends - starts) == 2
    h1, h2 = pairs[starts[two]], pairs[starts[two] + 1]
    same_dir = np.all(he[h1] == he[h2], axis=1)
    fa, fb = face_of[h1], face_of[h2]
    adj = [[] for _ in range(nf)]
    for a, b, s in zip(fa.tolist(), fb.tolist(), same_dir.tolist()):
        adj[a].append((b, s))
        adj[b].append((a, s))
    flip = np.zeros(nf, dtype=bool)
    visited = np.zeros(nf, dtype=bool)
    for seed in range(nf):
        if visited[seed]:
            continue
        visited[seed] = True
        queue = deque([seed])
        while queue:
            a = queue.popleft()
            for b, s in adj[a]:
                want = flip[a] ^ s  # same direction means one of the two must flip
                if not visited[b]:
                    visited[b] = True
                    flip[b] = want
                    queue.append(b)
                elif flip[b] != want:
                    raise MeshError("the surface is not orientable (like a Moebius strip); "
                                    "it cannot be used as an LAA surface")
    f[flip] = f[flip][:, ::-1]
    return f, bool(flip.any())


def orient_outward(mesh: TriMesh) -> TriMesh:
    """Consistently oriented copy with outward normals (positive :func:`signed_volume`).

    A (nearly) flat open surface keeps the orientation of its first face.
    """
    faces, _ = _orient_consistently(mesh)
    out = TriMesh(mesh.verts, faces, dict(mesh.meta))
    if signed_volume(out) < -1e-4 * out.area ** 1.5:
        out = TriMesh(mesh.verts, faces[:, ::-1], dict(mesh.meta))
    return out


# ----------------------------------------------------------------------------- re-meshing
def _to_meshset(mesh: TriMesh):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=mesh.verts, face_matrix=mesh.faces.astype(np.int32)))
    return ms


def _run_filter(ms, name: str, **params) -> None:
    """Apply a pymeshlab filter; failures become a MeshError that says what to install."""
    try:
        getattr(ms, name)(**params)
    except Exception as exc:  # noqa: BLE001 - pymeshlab raises its own exception types
        raise MeshError(f"pymeshlab could not run {name} ({type(exc).__name__}: {exc}); if its filter "
                        "plugins failed to load, install the system library libopengl0") from None


def _from_meshset(ms, meta) -> TriMesh:
    m = ms.current_mesh()
    return TriMesh(np.asarray(m.vertex_matrix(), dtype=np.float64),
                   np.asarray(m.face_matrix(), dtype=np.int64), dict(meta))


def remesh_isotropic(mesh: TriMesh, target_edge_mm: float, iterations: int = 5) -> TriMesh:
    """Isotropic re-meshing (pymeshlab) to edges of about ``target_edge_mm`` mm.

    Open surfaces keep their boundary loops (the boundary is re-sampled along
    itself); sharp features above 60 degrees are kept. The result is oriented
    like the input.
    """
    if not np.isfinite(target_edge_mm) or target_edge_mm <= 0:
        raise MeshError(f"target edge length must be a positive number of mm, got {target_edge_mm}")
    expected_faces = 4.0 * mesh.area / (np.sqrt(3.0) * target_edge_mm ** 2)
    if expected_faces > 5e6:
        raise MeshError(f"{target_edge_mm:.3g} mm edges would make about {expected_faces:.3g} faces on this "
                        f"{mesh.area:.0f} mm^2 surface; use a longer edge length")
    import pymeshlab

    ms = _to_meshset(mesh)
    _run_filter(ms, "meshing_isotropic_explicit_remeshing", iterations=int(iterations),
                targetlen=pymeshlab.PureValue(float(target_edge_mm)), featuredeg=60.0,
                checksurfdist=False, reprojectflag=True)
    out = _from_meshset(ms, mesh.meta)
    if out.n_faces < 4:
        raise MeshError(f"re-meshing with {target_edge_mm:.3g} mm edges left fewer than 4 faces; "
                        "use a shorter edge length")
    return out


def _edge_for_count(area_mm2: float, n_verts: int) -> float:
    """Edge length (mm) of an equilateral triangulation with about ``n_verts`` vertices."""
    n_faces = max(2 * n_verts, 4)
    return float(np.sqrt(4.0 * area_mm2 / (np.sqrt(3.0) * n_faces)))


def decimate(mesh: TriMesh, n_faces: int) -> TriMesh:
    """Quadric edge-collapse decimation (pymeshlab) to about ``n_faces`` faces (deterministic).

    The one decimation of the project (re-sampling here, the coarse levels of the elastic
    matching): the boundary is kept (weight 2 on its quadrics, so an LAA's ostium rim keeps
    its shape), topology and face orientation are preserved, unreferenced vertices removed.
    Triangles are not equilateral (follow with :func:`remesh_isotropic` for good quality).
    """
    ms = _to_meshset(mesh)
    _run_filter(ms, "meshing_decimation_quadric_edge_collapse", targetfacenum=int(n_faces),
                preserveboundary=True, boundaryweight=2.0, preservetopology=True, preservenormal=True,
                qualitythr=0.5)
    _run_filter(ms, "meshing_remove_unreferenced_vertices")
    return _from_meshset(ms, mesh.meta)


def resample_mesh(mesh: TriMesh, n_verts: int, tol: float = 0.03) -> TriMesh:
    """Re-mesh to about ``n_verts`` vertices (within ``tol``, relative, in most cases).

    Isotropic re-meshing (pymeshlab) with an edge length computed from the area,
    corrected up to three times from the count obtained; open surfaces keep
    their boundary. A mesh with more than 4x the wanted count is first reduced
    by quadric decimation (fast). Returns good-quality, nearly equilateral
    triangles.
    """
    n_verts = int(n_verts)
    if n_verts < 4:
        raise MeshError(f"a mesh needs at least 4 vertices, asked for {n_verts}")
    area = mesh.area
    if not np.isfinite(area) or area <= 0:
        raise MeshError("the mesh has zero or undefined area; it cannot be re-sampled")
    if mesh.n_verts > 4 * n_verts:
        mesh = decimate(mesh, 6 * n_verts)
    edge = 0.98 * _edge_for_count(area, n_verts)  # re-meshing ends a few % short of the ideal count
    best = None
    for _ in range(4):
        out = remesh_isotropic(mesh, edge)
        err = out.n_verts / n_verts - 1.0
        if best is None or abs(err) < abs(best[0]):
            best = (err, out)
        if abs(err) <= tol:
            break
        edge *= np.sqrt(out.n_verts / n_verts)
    return best[1]


# ----------------------------------------------------------------------------- check
@dataclass
class MeshReport:
    """What :func:`check_mesh` found and did. ``area`` in mm^2."""

    n_verts: int = 0
    n_faces: int = 0
    area: float = 0.0
    n_boundary_loops: int = 0
    n_components: int = 0
    problems: list = field(default_factory=list)
    repairs: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when nothing had to be repaired or reported."""
        return not self.problems

    def to_dict(self) -> dict:
        return {"n_verts": self.n_verts, "n_faces": self.n_faces, "area": self.area,
                "n_boundary_loops": self.n_boundary_loops, "n_components": self.n_components,
                "problems": list(self.problems), "repairs": list(self.repairs)}


def check_mesh(mesh: TriMesh, repair: bool = True, name: str | None = None) -> tuple[TriMesh, MeshReport]:
    """Check a surface and (with ``repair=True``) fix what can be fixed.

    Returns ``(mesh, report)``: the repaired mesh (the input itself when
    nothing changed) and a :class:`MeshReport`. With ``repair=False`` the
    problems are only listed and the mesh is returned unchanged. Raises
    ``MeshError`` for problems that cannot be repaired (see the module
    docstring). ``name`` (a file or patient ID) starts each error message.
    """
    pre = f"{name}: " if name else ""

    def fail(msg):
        raise MeshError(pre + msg)

    verts = np.asarray(mesh.verts)
    faces = np.asarray(mesh.faces)
    report = MeshReport()
    if faces.ndim != 2 or faces.shape[1] != 3:
        fail(f"faces must be triangles (an (f, 3) array), got shape {faces.shape}; triangulate the mesh")
    if verts.ndim != 2 or verts.shape[1] != 3:
        fail(f"vertices must be an (n, 3) array, got shape {verts.shape}")
    if not np.all(np.isfinite(verts)):
        fail(f"{int((~np.isfinite(verts)).any(axis=1).sum())} vertices have NaN or infinite "
             "coordinates; the file is corrupt — export the mesh again")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        fail("faces refer to vertices that do not exist; the file is corrupt — export the mesh again")
    if len(faces) < 4:
        fail(f"the mesh has only {len(faces)} faces; it needs at least 4")

    m = TriMesh(verts, faces, dict(mesh.meta))
    changed = False

    def note(problem, repair_text, apply):
        # the working copy is always repaired, so that later checks see a clean mesh
        nonlocal m, changed
        report.problems.append(problem)
        m = apply(m)
        changed = True
        if repair:
            report.repairs.append(repair_text)

    # duplicate vertices (identical coordinates)
    uv, vinv = np.unique(m.verts, axis=0, return_inverse=True)
    if len(uv) < m.n_verts:
        k = m.n_verts - len(uv)
        note(f"{k} duplicate vertices", f"merged {k} duplicate vertices",
             lambda x: TriMesh(uv, vinv.ravel()[x.faces], x.meta))
    # degenerate faces: repeated index or (near) zero area
    f = m.faces
    rep = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    scale = max(float(np.ptp(m.verts, axis=0).max()) if m.n_verts else 1.0, 1e-12)
    tiny = m.face_areas() <= 1e-12 * scale * scale
    bad = rep | tiny
    if bad.any():
        k = int(bad.sum())
        note(f"{k} degenerate faces (repeated vertex or zero area)", f"removed {k} degenerate faces",
             lambda x: TriMesh(x.verts, x.faces[~bad], x.meta))
    # duplicate faces (same vertex set)
    sf = np.sort(m.faces, axis=1)
    _, first = np.unique(sf, axis=0, return_index=True)
    if len(first) < m.n_faces:
        k = m.n_faces - len(first)
        keep = np.sort(first)
        note(f"{k} duplicate faces", f"removed {k} duplicate faces",
             lambda x: TriMesh(x.verts, x.faces[keep], x.meta))
    # unreferenced vertices
    used = np.unique(m.faces.ravel())
    if len(used) < m.n_verts:
        k = m.n_verts - len(used)
        note(f"{k} unreferenced vertices", f"removed {k} unreferenced vertices",
             lambda x: _submesh(x, np.arange(x.n_faces)))
    if m.n_faces < 4:
        fail(f"only {m.n_faces} faces are left after removing degenerate and duplicate faces; "
             "the mesh is unusable")
    # non-manifold edges: not repairable here
    _, _, counts = _undirected_edge_counts(m.faces)
    nonman = int(np.sum(counts > 2))
    if nonman:
        fail(f"the mesh has {nonman} non-manifold edges (shared by more than two faces); "
             "re-mesh it (e.g. from the segmentation) or repair it in a mesh editor")
    # non-manifold vertices (the surface touches itself at a vertex): split into one copy per fan
    split, n_split = _split_nonmanifold_vertices(m)
    if n_split:
        note(f"{n_split} non-manifold vertices (the surface touches itself there)",
             f"split {n_split} non-manifold vertices into one copy per fan", lambda x: split)
    # components
    comps = connected_components(m)
    if len(comps) > 1:
        areas = m.face_areas()
        small = sum(float(areas[c].sum()) for c in comps[1:])
        note(f"{len(comps)} connected components", f"kept the largest of {len(comps)} components "
             f"(removed {small:.3g} mm^2 in {len(comps) - 1} smaller ones)",
             lambda x: _submesh(x, comps[0]))
    # orientation: consistent, then outward (positive volume, open boundaries capped)
    try:
        faces2, flipped = _orient_consistently(m)
    except MeshError as exc:
        fail(str(exc))
    # a (nearly) flat open surface has no inside: its orientation is left as it is
    flat = 1e-4 * m.area ** 1.5
    if flipped:
        if signed_volume(TriMesh(m.verts, faces2)) < -flat:
            faces2 = faces2[:, ::-1]
        note("inconsistent face orientation", "re-oriented faces consistently, normals outwards",
             lambda x: TriMesh(x.verts, faces2, x.meta))
    elif signed_volume(m) < -flat:
        note("normals point inwards", "flipped all faces so that normals point outwards",
             lambda x: TriMesh(x.verts, x.faces[:, ::-1], x.meta))
    try:
        boundary_loops(m)
    except MeshError as exc:
        fail(str(exc))
    out = m if (repair and changed) else mesh
    report.n_verts, report.n_faces = out.n_verts, out.n_faces
    report.area = out.area
    report.n_boundary_loops = count_boundary_loops(out)
    report.n_components = len(comps) if out is mesh else 1
    return out, report


# ----------------------------------------------------------------------------- size budget
#: Most faces an LAA mesh may have for the elastic engine. The laa preset's last stage runs at the
#: source's full resolution: past ~10k faces a pair costs minutes and adds no detail at its
#: kernel width (5 % of the diameter); an LAA clipped from a CT at 1 mm has 2k-6k faces.
LAA_FACE_BUDGET = 10_000


def fit_face_budget(mesh: TriMesh, max_faces: int | None = None) -> tuple[TriMesh, str | None]:
    """``(mesh, note)``: ``mesh`` decimated (quadric edge collapse, boundary kept) to at most
    ``max_faces`` faces (default :data:`LAA_FACE_BUDGET`), with a sentence saying so; unchanged
    with ``note`` None when it fits."""
    max_faces = LAA_FACE_BUDGET if max_faces is None else int(max_faces)
    if mesh.n_faces <= max_faces:
        return mesh, None
    out = decimate(mesh, int(0.95 * max_faces))
    if out.n_faces > max_faces:
        raise MeshError(f"the mesh has {mesh.n_faces} faces and could not be reduced to the elastic engine's "
                        f"budget of {max_faces}; re-mesh it coarser (about 1 mm edges) first")
    return out, (f"decimated from {mesh.n_faces} to {out.n_faces} faces (the elastic engine's budget is "
                 f"{max_faces} faces)")
