"""Ostium plane proposal on real atria (shared data): kit with and without its apex landmark,
asc2018 and shape-model atria fully automatic, against the reader's planes of
benchmarks/ostium_reference.json. Renders for a person are made by benchmarks/bench_ostium.py."""
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from laa_core.io.mesh import load_mesh
from laa_core.surface import clip_laa, measure_laa, propose_plane
from laa_core.io.mesh_check import boundary_loops


def _points(path):
    out = {}
    for line in path.read_text().splitlines()[1:]:
        name, *xyz = line.split(",")
        out[name] = np.array([float(x) for x in xyz])
    return out


@pytest.fixture(scope="module")
def kit(shared_data):
    d = shared_data / "la_meshes"
    return (load_mesh(d / "kit_la_mri.vtp"), _points(d / "kit_la_mri_laa_apex.csv")["LAA"],
            _points(d / "kit_la_mri_orifices.csv"))


REFERENCE = json.loads((Path(__file__).resolve().parents[3] / "benchmarks" / "ostium_reference.json").read_text())


def _assert_near_reader(plane, case, mm=6.0, deg=30.0):
    """The proposal's origin within ``mm`` and its normal within ``deg`` of the reader's plane."""
    ref = next(c for c in REFERENCE["cases"] if c["case"] == case)
    err = float(np.linalg.norm(plane.origin - np.asarray(ref["origin"])))
    ang = float(np.degrees(np.arccos(np.clip(plane.normal @ np.asarray(ref["normal"]), -1, 1))))
    assert err < mm and ang < deg, f"{case}: origin {err:.1f} mm, normal {ang:.0f} deg from the reader's plane"


def _check_laa(atrium, plane, apex=None, seeds=None):
    laa = clip_laa(atrium, plane)
    assert len(boundary_loops(laa)) == 1
    from laa_core.io.mesh_check import check_mesh

    _, report = check_mesh(laa, repair=False)
    assert report.ok and report.n_components == 1, report.problems
    m = measure_laa(laa, plane)
    tree = cKDTree(laa.verts)
    if apex is not None:
        assert tree.query(apex)[0] < 2.0, "the clipped LAA does not contain the apex"
        assert plane.signed_distance(apex[None])[0] > 5.0
    for name, p in (seeds or {}).items():
        assert tree.query(p)[0] > 5.0, f"the clipped LAA contains the {name} seed"
    assert 10.0 <= m["ostium_dmin_mm"] <= m["ostium_dmax_mm"] <= 40.0
    assert 10.0 <= m["depth_mm"] <= 60.0
    assert 1.0 <= m["volume_ml"] <= 30.0
    assert laa.area < 0.3 * atrium.area
    return laa, m


def test_kit_with_apex_landmark(kit):
    atrium, apex, seeds = kit
    plane = propose_plane(atrium, apex=apex)
    assert plane.meta["apex_source"] == "given" and plane.meta["jump_found"]
    # The normal points into the LAA (toward the apex).
    assert (apex - plane.origin) @ plane.normal > 0
    _check_laa(atrium, plane, apex, seeds)


def test_kit_automatic_finds_the_same_appendage(kit):
    atrium, apex, seeds = kit
    plane = propose_plane(atrium)
    assert plane.meta["apex_source"] == "auto"
    assert len(plane.meta["candidates"]) >= 3  # veins are candidates too, and lose
    scores = sorted(c["score"] for c in plane.meta["candidates"])
    assert scores[-1] > 1.5 * scores[-2]
    assert np.linalg.norm(np.asarray(plane.meta["apex"]) - apex) < 10.0
    _check_laa(atrium, plane, apex, seeds)
    _assert_near_reader(plane, "kit_la_mri")
    assert "stands out" in plane.meta["reason"]


def test_asc2018_automatic(shared_data):
    atrium = load_mesh(shared_data / "la_meshes" / "asc2018_06SR5_la.vtk")
    plane = propose_plane(atrium)
    scores = sorted(c["score"] for c in plane.meta["candidates"])
    assert scores[-1] > 1.5 * scores[-2], "the appendage should stand out from the veins"
    laa, m = _check_laa(atrium, plane, apex=np.asarray(plane.meta["apex"]))
    # The curled appendage (its distal lobe bends back at ~28 mm) is cut at its junction with
    # the body, ~44 mm from the tip, not at the bend.
    _assert_near_reader(plane, "asc2018_06SR5_la")
    assert m["depth_mm"] > 25.0 and m["volume_ml"] > 5.0
    assert plane.meta["rule"] == "notch" and plane.meta["confidence"] >= 0.7


def test_finger_on_a_ball_neck_is_found():
    """A cylinder (r 8 mm) on a ball (r 25 mm): the plane sits at the junction, along the axis."""
    from tests.core.surface.surface_shapes import ball_with_finger

    from laa_core.surface import mask_to_mesh

    img, tip, axis = ball_with_finger(spacing=1.5)
    atrium = mask_to_mesh(img)
    for apex in (tip, None):
        plane = propose_plane(atrium, apex=apex)
        assert abs(plane.normal @ axis) > np.cos(np.radians(12))
        assert plane.normal @ axis > 0  # into the finger
        along = plane.origin @ axis
        assert 25.0 <= along <= 25.0 + 12.0  # at the junction, not down the finger
        m = measure_laa(clip_laa(atrium, plane), plane)
        assert 14.0 <= m["ostium_dmin_mm"] <= m["ostium_dmax_mm"] <= 20.0


def test_open_atrium_from_the_shape_model(shared_data):
    """kit_ssm_la_03 has its veins and mitral valve open (6 holes): they are capped for the
    search, open veins are never candidates, and the clipped LAA holds no hole."""
    atrium = load_mesh(shared_data / "la_meshes" / "kit_ssm_la_03.vtk")
    holes = boundary_loops(atrium)
    assert len(holes) >= 5
    plane = propose_plane(atrium)
    laa = clip_laa(atrium, plane)
    assert len(boundary_loops(laa)) == 1
    hole_pts = atrium.verts[np.concatenate(holes)]
    assert cKDTree(laa.verts).query(hole_pts)[0].min() > 3.0
    m = measure_laa(laa, plane)
    assert 10.0 <= m["ostium_dmin_mm"] <= m["ostium_dmax_mm"] <= 40.0


def test_cone_shaped_appendage_of_the_shape_model(shared_data):
    """kit_ssm_la_05: a cone-shaped appendage with no waist (refused before) is cut at its
    junction with the body, where the sections first show the fold at the ridge."""
    atrium = load_mesh(shared_data / "la_meshes" / "kit_ssm_la_05.vtk")
    plane = propose_plane(atrium)
    assert plane.meta["rule"] == "notch"
    _assert_near_reader(plane, "kit_ssm_la_05")
    m = measure_laa(clip_laa(atrium, plane), plane)
    assert 2.0 <= m["volume_ml"] <= 15.0 and 15.0 <= m["ostium_dmax_mm"] <= 35.0


def _reader(case, scale=1.0):
    ref = next(c for c in REFERENCE["cases"] if c["case"] == case)
    return scale * np.asarray(ref["origin"]), np.asarray(ref["normal"])


def _judge(atrium, origin, normal):
    """The import's path (checks, closed holes, proposal, cut, verdict); the verdict and the
    plane's origin error (mm) and normal angle (deg) against the reader's plane."""
    from laa_core.surface.ostium import assess_cut
    from laa_core.surface.plausibility import prepare_atrium

    atrium, _ = prepare_atrium(atrium)
    plane = propose_plane(atrium)
    verdict = assess_cut(plane, measure_laa(clip_laa(atrium, plane), plane))
    ang = float(np.degrees(np.arccos(np.clip(plane.normal @ normal, -1, 1))))
    return verdict, float(np.linalg.norm(plane.origin - origin)), ang


def test_a_hole_near_the_tip_of_a_shape_model_atrium_is_not_a_vein(shared_data):
    """kit_ssm_la_06 with a 5 mm hole 6 mm from its appendage's tip (on the side wall): the
    hole is closed, not read as a cut vein (which made the appendage a vein and the atrium
    refused), and the cut is the reader's (within the 6 mm / 30 deg of the done-criterion)."""
    from laa_core.io.mesh import TriMesh
    from laa_core.surface.plausibility import classify_openings
    from laa_core.surface.topology import compact

    atrium = load_mesh(shared_data / "la_meshes" / "kit_ssm_la_06.vtk")
    o, n = _reader("kit_ssm_la_06")
    d = (atrium.verts - o) @ n
    off = np.linalg.norm(np.cross(atrium.verts - o, n), axis=1)
    tip = atrium.verts[np.argmax(np.where(off < 25.0, d, -np.inf))]
    p = atrium.verts[np.argmin(np.linalg.norm(atrium.verts - (tip - 6.0 * n), axis=1))]
    c = atrium.verts[atrium.faces].mean(axis=1)
    holed = compact(TriMesh(atrium.verts, atrium.faces[np.linalg.norm(c - p, axis=1) > 5.0]))
    kinds = [k.kind for k in classify_openings(holed)]
    assert kinds.count("hole") == 1 and kinds.count("vein") == len(boundary_loops(atrium)) - 1
    verdict, err, ang = _judge(holed, o, n)
    assert not verdict["refused"], verdict["reason"]
    assert err < 6.0 and ang < 30.0, (err, ang)


@pytest.mark.parametrize("case", ["kit_ssm_la_07", "kit_ssm_la_06"])
def test_a_scaled_atrium_is_not_refused_for_its_size(shared_data, case):
    """Shape-model atria scaled by 1.2 (dilated atria). kit_ssm_la_07: its 39 mm ostium is
    typical for its size; it was refused (0.44: a 39 mm ostium, the neck signs 23 mm apart,
    both over the absolute limits). kit_ssm_la_06: a cone-shaped appendage whose narrowest
    section before the opening lay in the body (42 mm from the tip, 43 mm across): the
    appendage scored 0 ("no protrusion"); its junction bounds it now. Both cut within 6 mm /
    30 deg of the scaled reader's plane."""
    from laa_core.io.mesh import TriMesh

    atrium = load_mesh(shared_data / "la_meshes" / f"{case}.vtk")
    o, n = _reader(case, 1.2)
    verdict, err, ang = _judge(TriMesh(1.2 * atrium.verts, atrium.faces), o, n)
    assert not verdict["refused"], verdict["reason"]
    assert err < 6.0 and ang < 30.0, (err, ang)


def test_the_origin_is_the_neck_centreline_point(shared_data):
    """The plane's origin is the appendage's centreline point at the neck (the centre a reader
    takes), not the section contour's vertex mean, which a wide or oblique neck section pulls
    toward the body (issue 12, session 6). kit_ssm_la_02 scaled by 1.2: the cut was at the
    reader's neck (plane 2.1 mm / 9 deg from it) but its origin 7.8 mm away, a wrong cut by the
    done-criterion's 6 mm; now within the reader's own uncertainty (+-3 mm along the axis).
    The origin lies on the plane, inside the ostium the cut leaves."""
    from laa_core.io.mesh import TriMesh

    from laa_core.surface.ostium import assess_cut
    from laa_core.surface.plausibility import prepare_atrium

    atrium = load_mesh(shared_data / "la_meshes" / "kit_ssm_la_02.vtk")
    atrium, _ = prepare_atrium(TriMesh(1.2 * atrium.verts, atrium.faces))
    o, n = _reader("kit_ssm_la_02", 1.2)
    plane = propose_plane(atrium)
    verdict = assess_cut(plane, measure_laa(clip_laa(atrium, plane), plane))
    assert not verdict["refused"], verdict["reason"]
    err = float(np.linalg.norm(plane.origin - o))
    ang = float(np.degrees(np.arccos(np.clip(plane.normal @ n, -1, 1))))
    assert err < 3.0 and ang < 30.0, (err, ang)
    assert np.allclose(plane.origin, plane.meta["neck_point"])
    assert abs(plane.signed_distance(plane.origin[None])[0]) < 1e-9


def test_a_plane_that_must_lean_far_off_the_long_axis_is_refused(monkeypatch):
    """When only the larger lean (15 deg) of the plane gives a clean outline, the junction is
    oblique or unclear where the readers' plane (orthogonal to the long axis) meets it: the
    proposal's confidence is x 0.55 and says so, and the automatic cut is refused (on the dev
    sets 2 of the 3 such cuts were wrong). The finger on a ball needs no lean (its neck is a
    clean circle); the lean is forced here to test the rule."""
    from tests.core.surface.surface_shapes import ball_with_finger

    from laa_core.surface import mask_to_mesh
    from laa_core.surface import ostium as O
    from laa_core.surface.plane import Plane

    img, _, axis = ball_with_finger(spacing=1.5)
    atrium = mask_to_mesh(img)
    real = O.plane_at_neck

    def leaning(mesh, profile, neck, max_tilt_deg=15.0):
        p = real(mesh, profile, neck, max_tilt_deg)
        side = np.cross(p.normal, [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        t = np.radians(max_tilt_deg)
        out = Plane(p.origin, np.cos(t) * p.normal + np.sin(t) * side, "auto")
        out.meta = dict(p.meta)
        return out

    straight = propose_plane(atrium)
    assert straight.meta["tilt_deg"] < 1.0 and "lean" not in straight.meta["reason"]
    monkeypatch.setattr(O, "plane_at_neck", leaning)
    plane = propose_plane(atrium)
    assert abs(plane.meta["tilt_deg"] - 15.0) < 0.5
    assert plane.meta["confidence"] == pytest.approx(straight.meta["confidence"] * O.TILT_FACTOR, abs=2e-3)
    assert "lean 15 deg off the appendage's long axis" in plane.meta["reason"]
    from laa_core.surface.ostium import assess_cut

    assert not assess_cut(straight, measure_laa(clip_laa(atrium, straight), straight))["refused"]
    assert assess_cut(plane, measure_laa(clip_laa(atrium, plane), plane))["refused"]
