"""Property-based checks of the mesh checks (hypothesis): topology counts do not depend on where the
mesh is, how big it is, or how its vertices and faces are numbered; volumes scale as they must;
a hole cut in a closed surface is found."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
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
