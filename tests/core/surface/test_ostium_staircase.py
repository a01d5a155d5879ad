"""The ostium proposal on a staircase surface (issue 12, session 9): a binary mask meshed without
smoothing on a thick-slice grid is detected, its terrace step measured, and its sections count as
notched only where a fold is deeper than a fraction of that step."""
import numpy as np
import pytest

import laa_core.surface.ostium as ostium
from laa_core.io.mesh import TriMesh
from laa_core.surface import clip_laa, mask_to_mesh, measure_laa, propose_plane
from laa_core.surface.meshing import binary_isosurface
from laa_core.surface.ostium import (STAIR_FOLD_FACTOR, STAIR_MIN_FRACTION, SOLID_MIN, analysis_surface, assess_cut,
                                     branch_profile, fold_depth, staircase, terrace_step)
from tests.core.surface.surface_shapes import ball_with_finger

AXIS = (0.6, -0.8, 0.0)  # the finger runs across the slices: its sections cut the terraces


def _staircase_mesh(img) -> TriMesh:
    """The unsmoothed iso-surface of a label image (its voxels' terraces), in mm."""
    import SimpleITK as sitk

    surf = binary_isosurface(sitk.GetArrayFromImage(img) > 0).triangulate().clean()
    verts = np.asarray(surf.points) * np.asarray(img.GetSpacing()) + np.asarray(img.GetOrigin())
    return TriMesh(verts, surf.faces.reshape(-1, 4)[:, 1:].astype(np.int64))


@pytest.fixture(scope="module")
def thick_finger():
    """A ball with a finger segmented on 0.7 x 0.7 x 2.5 mm voxels (slices 2.5 mm apart along z)."""
    img, tip, axis = ball_with_finger(spacing=(0.7, 0.7, 2.5), axis=AXIS)
    return _staircase_mesh(img), axis


def test_fold_depth_is_the_notch_depth_in_mm():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    assert fold_depth(square, square) == pytest.approx(0.0)
    notched = np.array([[0, 0], [10, 0], [10, 10], [5, 7.5], [0, 10]], float)  # a V 2.5 mm deep
    assert fold_depth(notched, square) == pytest.approx(2.5)


@pytest.mark.parametrize("slice_mm", [2.5, 3.0])
def test_a_thick_slice_staircase_is_detected_and_its_step_measured(slice_mm):
    img, _, _ = ball_with_finger(spacing=(0.7, 0.7, slice_mm), axis=AXIS)
    mesh = _staircase_mesh(img)
    fraction, axis = staircase(mesh)
    assert fraction >= STAIR_MIN_FRACTION + 0.1  # terraces: 0.3 of the area faces one way
    assert abs(axis[2]) > 0.999  # ... the slice direction
    assert terrace_step(mesh, axis) == pytest.approx(slice_mm, rel=0.03)
    # The same terraces seen along an in-plane axis are one in-plane voxel (0.7 mm) apart.
    assert terrace_step(mesh, np.array([1.0, 0.0, 0.0])) == pytest.approx(0.7, rel=0.05)


def test_the_terraces_no_longer_notch_the_appendage(thick_finger):
    """After the analysis smoothing the terraces still dent every section of the finger's tube
    (solidity 0.97-0.985, below the notch threshold); with the fold depth counted in mm
    (at least 0.6 x the 2.5 mm step) the tube is convex again."""
    mesh, axis = thick_finger
    copy = analysis_surface(mesh)
    assert copy.meta["terrace_step_mm"] == pytest.approx(2.5, rel=0.03)
    assert copy.meta["min_fold_mm"] == pytest.approx(STAIR_FOLD_FACTOR * 2.5, rel=0.03)
    tip = int(np.argmax(mesh.verts @ axis))
    tube = slice(8, 35)  # mm from the tip: the finger, before its junction (~40 mm)
    with_depth = branch_profile(copy, tip, stop_early=False, max_len=45)["solidity"][tube]
    copy.meta["min_fold_mm"] = None
    area_ratio = branch_profile(copy, tip, stop_early=False, max_len=45)["solidity"][tube]
    assert np.sum(area_ratio < SOLID_MIN) >= 10
    assert np.all(with_depth >= SOLID_MIN)


def test_the_plane_on_a_thick_slice_staircase_is_at_the_junction(thick_finger):
    mesh, axis = thick_finger
    plane = propose_plane(mesh)
    assert plane.meta["min_fold_mm"] == pytest.approx(1.5, rel=0.03)
    assert "staircase" in plane.meta["reason"]
    assert abs(plane.normal @ axis) > np.cos(np.radians(15))
    assert 22.0 <= plane.origin @ axis <= 37.0  # the ball's surface is at 23.7-25 mm along the axis
    verdict = assess_cut(plane, measure_laa(clip_laa(mesh, plane), plane))
    assert not verdict["refused"], verdict["reason"]


def test_on_a_cone_shaped_staircase_appendage_the_terraces_no_longer_set_the_neck(monkeypatch):
    """A cone (radius 5 mm at the tip, 12 mm at the ball, 25 mm long) on 3 mm slices: without the
    fold depth the terraces' notches are taken for the junction's fold and the plane goes 8-11 mm
    up the appendage (a wrong cut); with it the neck is where the cone meets the ball (its
    surface reaches the cone's 12 mm radius 21.9 mm along the axis)."""
    img, _, axis = ball_with_finger(r_finger=5.0, r_base=12.0, length=25.0, spacing=(0.7, 0.7, 3.0), axis=AXIS)
    mesh = _staircase_mesh(img)
    plane = propose_plane(mesh)
    assert plane.meta["min_fold_mm"] == pytest.approx(STAIR_FOLD_FACTOR * 3.0, rel=0.03)
    assert abs(plane.normal @ axis) > np.cos(np.radians(15))
    assert 20.0 <= plane.origin @ axis <= 27.0
    assert not assess_cut(plane, measure_laa(clip_laa(mesh, plane), plane))["refused"]
    monkeypatch.setattr(ostium, "STAIR_MIN_FRACTION", 2.0)  # the detector off: the method before it
    before = propose_plane(mesh)
    assert before.meta["rule"] == "notch" and before.origin @ axis >= 29.0


def test_a_smooth_surface_is_not_a_staircase_and_its_proposal_is_unchanged(monkeypatch):
    img, _, axis = ball_with_finger(spacing=1.0, axis=AXIS)
    mesh = mask_to_mesh(img)
    fraction, _ = staircase(mesh)
    assert fraction < STAIR_MIN_FRACTION
    plane = propose_plane(mesh)
    assert plane.meta["min_fold_mm"] is None and "staircase" not in plane.meta["reason"]
    monkeypatch.setattr(ostium, "STAIR_MIN_FRACTION", 2.0)  # the detector off: the method before it
    before = propose_plane(mesh)
    assert np.array_equal(plane.origin, before.origin) and np.array_equal(plane.normal, before.normal)
    assert plane.meta["reason"] == before.meta["reason"] and plane.meta["confidence"] == before.meta["confidence"]


def _oblique_grid_atrium(name):
    """Atrium ``name`` on the MRI-like oblique grid of set 8 (``benchmarks/bench_ostium_heldout8.py``,
    development data since session 12; 1.0-1.4 mm pixels, 1.8-2.6 mm slices, 30-50 deg to the
    appendage's axis), as that set makes it: ``(mesh, reader's origin, normal)``."""
    from benchmarks import bench_ostium_heldout8 as H8

    base, mesh, ref = next(c for c in H8.H2.bases() if c[0] == name)
    o, n = np.asarray(ref["origin"], float), np.asarray(ref["normal"], float)
    w, out, _ = H8.with_appendage(mesh, o, n, "A", H8._rng(name + "A"))
    r = H8.H7._ref(w, o, n)
    return out, np.asarray(r["origin"]), np.asarray(r["normal"])


@pytest.mark.parametrize("name", ["kit_ssm_la_07", "kit_ssm_la_04"])
def test_on_an_oblique_anisotropic_grid_the_terraces_step_is_the_slices(shared_data, name):
    """The largest family of flat faces of a 1.3 x 1.3 x 2.0 mm grid's marching cubes is a diagonal
    facet, its terraces 0.8 mm apart; the slices' terraces (2.0 mm) dent the sections deepest.
    With the facet's step a section counted as notched where a terrace dented it 0.5 mm: the neck
    was found 6-8 mm toward the tip (kit_ssm_la_07: a wrong cut kept at 0.9, 7.9 mm off;
    kit_ssm_la_04: refused, 6.0 mm off). With the slices' step the plane is at the neck."""
    from laa_core.surface import clip_laa, measure_laa, propose_plane
    from laa_core.surface.plausibility import prepare_atrium
    from laa_core.surface.topology import cap_holes

    mesh, o, n = _oblique_grid_atrium(name)
    atrium, _ = prepare_atrium(mesh)
    capped, cap = cap_holes(atrium)
    wall = ~np.asarray(cap, bool)
    _, axis = staircase(capped, wall)
    assert terrace_step(capped, axis, wall) < 1.0  # the largest family: a facet's
    assert ostium.grid_terrace_step(capped, wall) == pytest.approx(2.0, abs=0.15)  # the slices'
    plane = propose_plane(atrium)
    verdict = assess_cut(plane, measure_laa(clip_laa(atrium, plane), plane))
    assert not verdict["refused"]
    assert np.linalg.norm(plane.origin - o) <= 6.0
    assert np.degrees(np.arccos(min(1.0, abs(float(plane.normal @ n))))) <= 30.0
