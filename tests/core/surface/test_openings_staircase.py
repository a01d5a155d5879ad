"""Cut veins and holes on a staircase surface (issue 12, session 11).

A thick-slice segmentation meshed by marching cubes without smoothing has terraces 2-3 mm
apart. Where a vein's wall is tilted to the slices, the terraces face along the vein's axis
and inflate the rim test of :func:`laa_core.surface.plausibility.classify_openings` (RMS |cos|
of the rim's face normals, limit 0.42): cut veins were filed as holes and closed, so they lost
the "reaches a cut loop => vein" exclusion and could outscore the appendage. On a staircase a
loop that passes the flatness, collar and tube tests is judged on the wall the terraces
approximate (normals averaged over one terrace step). A hole punched in the appendage (tip,
half-way, neck; 3-7 mm, and one that takes the tip off) must stay a hole.

The atrium is the shape-model atrium kit_ssm_la_02 (its thick-slice copies were a vein cut in
sets 6 and 7), moved and put on a 0.7 x 0.7 x 2.9 mm grid by the generator of set 6
(``benchmarks/bench_ostium_heldout6.py``) with this module's own seed."""

import numpy as np
import pytest


def _benchmarks():
    """Set 6's generator and the modules it imports (it puts benchmarks/ on the path itself)."""
    from benchmarks import bench_ostium_heldout6 as H6

    return H6.B, H6.H2, H6


@pytest.fixture(scope="module")
def thick_atrium(shared_data):
    """kit_ssm_la_02 as a thick-slice staircase (in-plane 0.7 mm, slices 2.9 mm) with its cut
    veins and mitral opening re-cut: ``(mesh, reader's origin, normal, tip)``."""
    B, H2, H6 = _benchmarks()
    name, mesh, ref = next(c for c in H2.bases() if c[0] == "kit_ssm_la_02")
    rng = H2.seeded_rng("s11holes", name + "world")
    w, m = H6._moved(mesh, rng)
    sp = H6._thick(rng)
    o, n = w.plane(np.asarray(ref["origin"], float), np.asarray(ref["normal"], float))
    st = H6.isosurface(H6.voxelise(m, sp))
    st = H6.recut(st, H6.openings(m), [0.0] * len(H6.openings(m)), H6.appendage_points(m, o, n))
    return st, o, n, B._tip_of(st, {"origin": o, "normal": n})


def _loops_near(mesh, point):
    """The :class:`Opening` of ``mesh`` nearest ``point`` and all of them."""
    from laa_core.surface.plausibility import classify_openings

    kinds = classify_openings(mesh)
    return min(kinds, key=lambda o: np.linalg.norm(o.center - point)), kinds


def _punched(mesh, point, dia):
    """``mesh`` with a hole ``dia`` mm across punched in its wall at ``point``: the faces within
    ``dia / 2`` (by centroid, else by any vertex) that are joined by edges to the face nearest
    ``point`` removed (not a second wall that comes that close); None when that does not give
    exactly one new boundary loop (a marching-cubes wall can pinch at a vertex)."""
    from laa_core.io.mesh import MeshError, TriMesh
    from laa_core.surface.topology import boundary_loops, compact, edge_face_components

    n0 = len(boundary_loops(mesh))
    cen = mesh.verts[mesh.faces].mean(axis=1)
    first = int(np.argmin(np.linalg.norm(cen - point, axis=1)))
    near = np.linalg.norm(mesh.verts - point, axis=1) <= dia / 2
    for ball in (np.linalg.norm(cen - point, axis=1) <= dia / 2, near[mesh.faces].any(axis=1)):
        ball[first] = True
        _, lab = edge_face_components(mesh.faces, ball)
        out = compact(TriMesh(mesh.verts, mesh.faces[lab != lab[first]]))
        try:
            if len(boundary_loops(out)) == n0 + 1:
                return out
        except MeshError:
            continue
    return None


def _hole_sites(mesh, o, n, where, dia):
    """Candidate hole centres on the appendage's wall: its tip, or side-wall vertices half-way
    along it or 4 mm beyond the reader's plane (the neck), not within 2 mm of a boundary loop,
    farthest from its axis first."""
    q = mesh.verts - o
    d = q @ n
    off = np.linalg.norm(q - d[:, None] * n, axis=1)
    app = (d > 0) & (off < 25.0)
    if where == "tip":
        return [mesh.verts[np.flatnonzero(app)[np.argmax(d[app])]]]
    t = 0.5 * float(d[app].max()) if where == "half" else 4.0
    band = np.flatnonzero(app & (np.abs(d - t) < 1.0))
    from scipy.spatial import cKDTree

    from laa_core.surface.topology import boundary_loops

    rim = cKDTree(mesh.verts[np.concatenate(boundary_loops(mesh))])
    side = band[rim.query(mesh.verts[band])[0] > dia / 2 + 2.0]  # not into a cut vein's loop
    side = side[np.argsort(-off[side])]
    return list(mesh.verts[side[:: max(1, len(side) // 20)]])


def _judge(mesh, o, n):
    """``(refused, origin error mm, normal error deg)`` of the import's path on ``mesh``."""
    from laa_core.surface import clip_laa, measure_laa, propose_plane
    from laa_core.surface.errors import SurfaceError
    from laa_core.surface.ostium import assess_cut
    from laa_core.surface.plausibility import prepare_atrium

    try:
        atrium, _ = prepare_atrium(mesh)
        plane = propose_plane(atrium)
        verdict = assess_cut(plane, measure_laa(clip_laa(atrium, plane), plane))
    except SurfaceError:
        return True, np.inf, np.inf
    ang = float(np.degrees(np.arccos(np.clip(abs(plane.normal @ n), 0, 1))))
    return verdict["refused"], float(np.linalg.norm(plane.origin - o)), ang


def test_the_cut_veins_of_a_thick_slice_staircase_are_veins(thick_atrium):
    """Every cut vein of the staircase is a vein (two of its four rims read 0.44 and 0.48 on the
    terraces, above the 0.42 limit: closed as holes before), none is closed, and the appendage
    is cut at the reader's plane. Fails on the old rim test (two veins closed) and with the
    averaging radius at 0 (a break of the terrace patch)."""
    from laa_core.surface.plausibility import close_holes, rim_alignment
    from laa_core.surface.topology import boundary_loops

    mesh, o, n, _ = thick_atrium
    _, kinds = _loops_near(mesh, o)
    assert [k.kind for k in kinds] == ["mitral"] + ["vein"] * (len(kinds) - 1)
    assert len(kinds) == 5
    # The terraces are what the old test saw: at least two rims above the limit face by face.
    from laa_core.surface.plausibility import MAX_RIM_ALIGNMENT, _loop_frame

    raw = [rim_alignment(mesh, lp, _loop_frame(mesh, lp)[1]) for lp in boundary_loops(mesh)[1:]]
    assert sum(r >= MAX_RIM_ALIGNMENT for r in raw) >= 2, raw
    assert close_holes(mesh)[1] == 0
    refused, err, ang = _judge(mesh, o, n)
    assert not refused and err < 6.0 and ang < 30.0, (refused, err, ang)


@pytest.mark.parametrize("where", ["tip", "half", "neck"])
@pytest.mark.parametrize("dia", [3.0, 5.0, 7.0])
def test_a_hole_in_a_staircase_appendage_stays_a_hole(thick_atrium, where, dia):
    """A 3-7 mm hole punched in the staircase appendage (its tip, half-way, 4 mm beyond the
    reader's plane) is a hole (closed before the search), the cut veins stay veins, and the
    appendage is cut at the reader's plane or refused - never the hole taken for a vein."""
    mesh, o, n, _ = thick_atrium
    for p in _hole_sites(mesh, o, n, where, dia):
        holed = _punched(mesh, p, dia)
        if holed is not None:
            break
    else:
        pytest.fail(f"no {dia} mm hole could be punched at the {where} without pinching the surface")
    hole, kinds = _loops_near(holed, p)
    assert hole.kind == "hole", (where, dia, hole.diameter_mm)
    assert [k.kind for k in kinds].count("vein") == 4
    if where == "half" or dia < 7.0:
        return  # the import's path is checked on the largest holes (slow)
    refused, err, ang = _judge(holed, o, n)
    assert refused or (err < 6.0 and ang < 30.0), (where, dia, err, ang)


def test_a_hole_that_takes_the_tip_off_a_staircase_appendage_stays_a_hole(thick_atrium):
    """A 9 mm hole 2 mm behind the tip (the tip's dome gone: the loop is flat, has a collar and
    a tube behind it, as a cut vein's has) is told from a vein by its rim alone: the wall around
    it faces along its axis (0.48 with the normals averaged over a terrace step). Fails when the
    rim test is skipped on staircases (session 10's scratch): the hole is then a vein, the
    appendage "reaches a cut loop" and is dropped."""
    from laa_core.surface.plausibility import classify_openings

    mesh, o, n, tip = thick_atrium
    holed = _punched(mesh, tip - 2.0 * n, 9.0)
    assert holed is not None
    hole, kinds = _loops_near(holed, tip)
    assert hole.kind == "hole", hole.diameter_mm
    assert [k.kind for k in kinds].count("vein") == 4
    refused, err, ang = _judge(holed, o, n)
    assert refused or (err < 6.0 and ang < 30.0), (err, ang)


def test_a_smooth_surface_is_classified_as_before(shared_data, monkeypatch):
    """The terrace patch is used on staircases only: on a smooth atrium (kit_ssm_la_02 as
    shared, with an 11 mm hole at its appendage's tip, a loop that passes the flatness, collar
    and tube tests and fails the rim test) no rim is averaged, so the hole is classified as before
    session 11. Fails when the patch is used on every surface."""
    import laa_core.surface.plausibility as P
    seen = []
    real = P.rim_alignment

    def spy(mesh, loop, axis, radius=P.RIM_MM, patch_mm=None):
        seen.append(patch_mm)
        return real(mesh, loop, axis, radius, patch_mm)

    monkeypatch.setattr(P, "rim_alignment", spy)
    B, H2, _ = _benchmarks()
    name, mesh, ref = next(c for c in H2.bases() if c[0] == "kit_ssm_la_02")
    tip = B._tip_of(mesh, ref)
    holed = _punched(mesh, tip, 11.0)
    hole, kinds = _loops_near(holed, tip)
    assert hole.kind == "hole"
    assert [k.kind for k in kinds].count("vein") == len(kinds) - 2
    assert seen and all(p is None for p in seen)
