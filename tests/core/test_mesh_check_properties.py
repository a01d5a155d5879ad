"""Property-based checks of the mesh checks (hypothesis): topology counts do not depend on where the
mesh is, how big it is, or how its vertices and faces are numbered; volumes scale as they must;
a hole cut in a closed surface is found."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from laa_core.io.mesh import TriMesh
from laa_core.io.mesh_check import (boundary_loops, connected_components, orient_outward,
                                    signed_volume)

SETTINGS = settings(max_examples=20, deadline=None)


def _sphere(res_theta, res_phi, radius=10.0):
    import pyvista as pv

    return TriMesh.from_pyvista(pv.Sphere(radius=radius, theta_resolution=res_theta,
                                          phi_resolution=res_phi).triangulate().clean())


def _rotation(angles):
    a, b, c = angles
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


angles = st.tuples(*[st.floats(-np.pi, np.pi)] * 3)
shifts = st.tuples(*[st.floats(-1000, 1000)] * 3)


@SETTINGS
@given(rt=st.integers(6, 30), rp=st.integers(6, 30), holes=st.integers(0, 3), ang=angles, shift=shifts,
       scale=st.floats(0.1, 100), seed=st.integers(0, 2**31 - 1))
def test_loops_and_components_are_invariant(rt, rp, holes, ang, shift, scale, seed):
    sphere = _sphere(rt, rp)
    rng = np.random.default_rng(seed)
    # cut holes: remove faces far apart (each one face: a 3-edge loop)
    keep = np.ones(sphere.n_faces, bool)
    centres = sphere.verts[sphere.faces].mean(1)
    chosen = []
    for _ in range(holes):
        far = [i for i in rng.permutation(sphere.n_faces)
               if all(np.linalg.norm(centres[i] - centres[j]) > 8.0 for j in chosen)]
        if far:
            chosen.append(far[0])
    keep[chosen] = False
    cut = TriMesh(sphere.verts, sphere.faces[keep])
    loops = boundary_loops(cut)
    assert len(loops) == len(chosen) and all(len(lp) == 3 for lp in loops)
    # the same surface moved, scaled and renumbered: the same counts
    perm = rng.permutation(cut.n_verts)
    inv = np.argsort(perm)
    moved = TriMesh((cut.verts[perm] * scale) @ _rotation(ang).T + np.asarray(shift),
                    inv[cut.faces][rng.permutation(cut.n_faces)])
    assert len(boundary_loops(moved)) == len(chosen)
    assert len(connected_components(moved)) == len(connected_components(cut)) == 1


@SETTINGS
@given(rt=st.integers(8, 24), ang=angles, shift=shifts, scale=st.floats(0.2, 20), flip=st.booleans())
def test_outward_volume_is_positive_and_scales_with_the_cube(rt, ang, shift, scale, flip):
    s = _sphere(rt, rt)
    faces = s.faces[:, ::-1] if flip else s.faces              # inward-facing input when flipped
    m = TriMesh(s.verts * scale @ _rotation(ang).T + np.asarray(shift), faces)
    out = orient_outward(m)
    v0 = signed_volume(orient_outward(s))
    assert v0 > 0 and signed_volume(out) == pytest.approx(v0 * scale ** 3, rel=1e-6)
    assert signed_volume(out) < 4 / 3 * np.pi * (10 * scale) ** 3      # inscribed in the sphere


@SETTINGS
@given(rt=st.integers(8, 20), holes=st.integers(0, 2), ang=angles, shift=shifts, scale=st.floats(0.5, 20),
       n_flip=st.integers(0, 40), flip_all=st.booleans(), n_dup_verts=st.integers(0, 10),
       n_dup_faces=st.integers(0, 5), n_degenerate=st.integers(0, 5), n_loose=st.integers(0, 5),
       island=st.booleans(), seed=st.integers(0, 2**31 - 1))
@example(rt=10, holes=0, ang=(0.0, 0.0, 0.0), shift=(0.0, 0.0, 0.0), scale=1.0, n_flip=0, flip_all=True,
         n_dup_verts=0, n_dup_faces=0, n_degenerate=0, n_loose=0, island=False, seed=0)   # only inside out
@example(rt=10, holes=1, ang=(0.0, 0.0, 0.0), shift=(0.0, 0.0, 0.0), scale=1.0, n_flip=0, flip_all=False,
         n_dup_verts=0, n_dup_faces=0, n_degenerate=0, n_loose=0, island=False, seed=0)   # no damage at all
def test_check_mesh_repairs_any_mix_of_damage_back_to_the_clean_surface(rt, holes, ang, shift, scale, n_flip,
                                                                         flip_all, n_dup_verts, n_dup_faces,
                                                                         n_degenerate, n_loose, island, seed):
    """A clean surface (a sphere, maybe with holes), then damage of the kinds exporters make: faces
    flipped, vertices duplicated, faces repeated or degenerate, loose vertices, a small stray
    island. The repair must give back the same surface: the same area and enclosed volume
    (outward), one component, the same holes; and a repaired mesh needs no further repair."""
    from laa_core.io.mesh_check import check_mesh

    rng = np.random.default_rng(seed)
    s = _sphere(rt, rt)
    cut = []                                                 # faces with no shared vertex: separate holes
    for i in rng.permutation(s.n_faces):
        if len(cut) < holes and not any(set(s.faces[i]) & set(s.faces[j]) for j in cut):
            cut.append(i)
    clean = TriMesh(s.verts * scale @ _rotation(ang).T + np.asarray(shift), np.delete(s.faces, cut, axis=0))
    clean = TriMesh(clean.verts, orient_outward(clean).faces)
    assert len(boundary_loops(clean)) == holes
    verts, faces = clean.verts.copy(), clean.faces.copy()
    flip = rng.choice(len(faces), min(n_flip, len(faces)), replace=False)
    faces[flip] = faces[flip][:, ::-1]
    if flip_all:
        faces = faces[:, ::-1]
    dup = rng.choice(len(verts), n_dup_verts, replace=False)  # copies of vertices, used by some faces
    copies = len(verts) + np.arange(n_dup_verts)
    verts = np.concatenate([verts, verts[dup]])
    for v, c in zip(dup, copies):
        rows = np.flatnonzero((faces == v).any(axis=1))
        take = rows[rng.random(len(rows)) < 0.5]
        faces[take] = np.where(faces[take] == v, c, faces[take])
    extra = [faces[rng.choice(len(faces), n_dup_faces)][:, ::-1]]               # repeated (reversed) faces
    a = rng.choice(len(clean.verts), (n_degenerate, 2))
    extra.append(np.stack([a[:, 0], a[:, 0], a[:, 1]], axis=1))                 # a repeated vertex
    verts = np.concatenate([verts, rng.normal(size=(n_loose, 3)) * 5 * scale + np.asarray(shift)])  # loose
    if island:                                                                   # a tiny tetrahedron far away
        base = len(verts)
        verts = np.concatenate([verts, np.asarray(shift) + 50 * scale + np.array(
            [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]) * 0.1 * scale])
        extra.append(base + np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    faces = np.concatenate([faces, *extra]).astype(np.int64)
    damaged = TriMesh(verts, faces[rng.permutation(len(faces))])
    damage = bool(n_flip or flip_all or n_dup_verts or n_dup_faces or n_degenerate or n_loose or island)

    fixed, report = check_mesh(damaged, repair=True)
    assert bool(report.problems) == damage and len(report.repairs) == len(report.problems)
    assert fixed.area == pytest.approx(clean.area, rel=1e-9)
    assert fixed.n_verts == clean.n_verts and fixed.n_faces == clean.n_faces
    assert signed_volume(fixed) == pytest.approx(signed_volume(clean), rel=1e-9)
    assert len(connected_components(fixed)) == 1 and len(boundary_loops(fixed)) == holes
    assert report.n_boundary_loops == holes and report.n_components == 1
    again, report2 = check_mesh(fixed, repair=True)
    assert report2.ok and again is fixed
    # without repair: the same findings, the input returned as it was
    same, report3 = check_mesh(damaged, repair=False)
    assert same is damaged and report3.problems == report.problems and report3.repairs == []
