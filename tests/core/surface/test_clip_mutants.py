"""clip_laa promises that mutation testing found untested (benchmarks/mutation_score.py, issue 17).

On the analytic capsule of test_clip_measure (radius 8 mm, 60 mm long): the default re-meshing
edge, the range of a given edge, what ``meta`` records, the plane given as a dict or a pair,
an origin beside the neck (the nearest contour, up to 15 mm away), and an open atrium whose
opening lies beyond the plane.
"""
import numpy as np
import pytest

from laa_core.io.mesh import TriMesh
from laa_core.io.mesh_check import boundary_loops
from laa_core.surface import ClipError, Plane, clip_laa, measure_laa
from laa_core.surface.clip import default_edge_length
from laa_core.surface.topology import edge_counts
from tests.core.surface.surface_shapes import capsule

R, L = 8.0, 60.0


@pytest.fixture(scope="module")
def tube():
    return capsule(R, L, n_theta=64)


def _mean_edge(mesh):
    e, _ = edge_counts(mesh.faces)
    return float(np.linalg.norm(mesh.verts[e[:, 0]] - mesh.verts[e[:, 1]], axis=1).mean())


def test_default_edge_is_0_018_sqrt_area_within_half_a_millimetre_and_1_2():
    """~1 mm for a typical LAA (2,000-4,000 mm^2), never finer than 0.5 mm nor coarser than 1.2 mm."""
    assert default_edge_length(2500.0) == pytest.approx(0.9)
    assert default_edge_length(3600.0) == pytest.approx(1.08)
    assert default_edge_length(100.0) == 0.5 and default_edge_length(0.0) == 0.5
    assert default_edge_length(1e6) == 1.2


def test_what_the_clip_records_and_a_given_edge(tube):
    plane = Plane([0, 0, 40.0], [0, 0, 1])
    raw = clip_laa(tube, plane, remesh=False)
    assert raw.meta["source"] == "clip_laa" and raw.meta["warnings"] == []
    assert raw.meta["target_edge_mm"] is None and raw.meta["plane"] == plane.to_dict()
    coarse = clip_laa(tube, plane, target_edge_mm=2.0)
    assert coarse.meta["target_edge_mm"] == 2.0
    assert 1.4 < _mean_edge(coarse) < 2.6                    # isotropic re-meshing to about 2 mm
    assert len(boundary_loops(coarse)) == 1
    auto = clip_laa(tube, plane)
    assert auto.meta["target_edge_mm"] == pytest.approx(default_edge_length(raw.area))
    for bad in (0.01, 25.0):
        with pytest.raises(ClipError, match="out of range"):
            clip_laa(tube, plane, target_edge_mm=bad)


def test_the_plane_may_come_as_a_dict_or_an_origin_normal_pair(tube):
    plane = Plane([0, 0, 40.0], [0, 0, 1])
    ref = clip_laa(tube, plane, remesh=False)
    for given in (plane.to_dict(), ([0, 0, 40.0], [0, 0, 1])):
        got = clip_laa(tube, given, remesh=False)
        np.testing.assert_array_equal(got.verts, ref.verts)


def test_an_origin_beside_the_neck_uses_the_nearest_contour_up_to_15_mm(tube):
    """The origin 4 mm outside the 8 mm tube still cuts the tube there; 16 mm away is refused."""
    near = clip_laa(tube, Plane([R + 4.0, 0, 40.0], [0, 0, 1]), remesh=False)
    m = measure_laa(near, Plane([0, 0, 40.0], [0, 0, 1]))
    assert m["ostium_area_mm2"] == pytest.approx(np.pi * R ** 2, rel=0.02)
    with pytest.raises(ClipError, match="16 mm from the nearest cut contour"):
        clip_laa(tube, Plane([R + 16.0, 0, 40.0], [0, 0, 1]), remesh=False)


def test_an_opening_of_the_atrium_beyond_the_plane_is_refused(tube):
    """Cut the capsule's far cap open (a vein): the part beyond the plane would hold it."""
    centres = tube.verts[tube.faces].mean(axis=1)
    open_tube = TriMesh(tube.verts, tube.faces[centres[:, 2] < L + 0.5 * R])
    assert len(boundary_loops(open_tube)) == 1
    with pytest.raises(ClipError, match="contains an opening of the atrium"):
        clip_laa(open_tube, Plane([0, 0, 40.0], [0, 0, 1]), remesh=False)
    # the same open surface cut with the opening behind the plane is fine
    laa = clip_laa(open_tube, Plane([0, 0, 20.0], [0, 0, -1]), remesh=False)
    assert len(boundary_loops(laa)) == 1 and laa.verts[:, 2].max() <= 20.0 + 1e-6


def test_too_few_faces_is_a_clear_error():
    tri = TriMesh(np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(ClipError, match="fewer than 4 faces"):
        clip_laa(tri, Plane([0, 0, 0.0], [0, 0, 1]))


@pytest.fixture(scope="module")
def raw_cut(tube):
    plane = Plane([0, 0, 40.0], [0, 0, 1])
    return clip_laa(tube, plane, remesh=False), plane


def test_remesh_puts_the_border_on_the_given_plane_and_leaves_it_without_one(raw_cut):
    from laa_core.surface.clip import remesh_open

    raw, plane = raw_cut
    free = remesh_open(raw, 1.5)
    [b] = boundary_loops(free)
    assert np.abs(free.verts[b, 2] - 40.0).max() < 1e-6     # no plane: the border stays where it was
    lifted = Plane([0, 0, 40.3], [0, 0, 1])                  # a plane 0.3 mm beyond the cut
    out = remesh_open(raw, 1.5, lifted)
    [b] = boundary_loops(out)
    assert np.abs(out.verts[b, 2] - 40.3).max() < 1e-9      # projected onto it, not pushed away


def test_remesh_falls_back_to_pymeshlab_and_keeps_the_cut_when_the_border_breaks(raw_cut, monkeypatch):
    from laa_core.io.mesh import MeshError
    from laa_core.surface import clip as clip_mod

    raw, plane = raw_cut

    def fails(mesh, h):
        raise MeshError("remeshing failed")

    monkeypatch.setattr(clip_mod, "remesh_isotropic", fails)
    out = clip_mod.remesh_open(raw, 2.0, plane)             # the direct pymeshlab call
    assert len(boundary_loops(out)) == 1 and 1.4 < _mean_edge(out) < 2.6
    assert out.n_faces < raw.n_faces / 2                    # it really re-meshed the 0.7 mm cut

    def two_openings(mesh, h):                              # a re-mesh that tore a hole
        return TriMesh(mesh.verts, mesh.faces[np.arange(mesh.n_faces) != mesh.n_faces // 2])

    monkeypatch.setattr(clip_mod, "remesh_isotropic", two_openings)
    kept = clip_mod.remesh_open(raw, 2.0, plane)
    np.testing.assert_array_equal(kept.faces, raw.faces)    # the un-remeshed cut is kept
    assert len(boundary_loops(kept)) == 1
