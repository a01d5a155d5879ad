"""Import checks (units, holes, a closed surface or a whole atrium as an LAA) and the
one-click apex path, on analytic shapes: a finger (the appendage) on a ball (the body)."""
import numpy as np
import pytest

from laa_core.cli import main
from laa_core.io.mesh import TriMesh, save_mesh
from laa_core.surface import clip_laa, propose_plane
from laa_core.surface.plausibility import (ImportCheckError, check_atrium, check_laa, classify_openings,
                                           enforce, prepare_atrium)
from laa_core.surface.topology import boundary_loops, compact


@pytest.fixture(scope="module")
def finger():
    """(atrium surface, tip (3,), axis (3,)): a finger r 8 mm, 35 mm out of a ball r 25 mm."""
    from tests.core.surface.surface_shapes import ball_with_finger

    from laa_core.surface import mask_to_mesh

    img, tip, axis = ball_with_finger(spacing=1.5)
    return mask_to_mesh(img), tip, axis


def _punch(mesh, point, radius):
    c = mesh.verts[mesh.faces].mean(axis=1)
    return compact(TriMesh(mesh.verts, mesh.faces[np.linalg.norm(c - point, axis=1) > radius]))


def test_hole_near_the_tip_is_named_closed_and_the_appendage_still_found(finger, tmp_path, capsys):
    atrium, tip, axis = finger
    on_tip = atrium.verts[np.argmin(np.linalg.norm(atrium.verts - tip, axis=1))]
    holed = _punch(atrium, on_tip, 4.0)
    assert [o.kind for o in classify_openings(holed)] == ["hole"]
    warn = check_atrium(holed)
    assert warn and warn[0].level == "warn" and "hole" in warn[0].message
    fixed, notes = prepare_atrium(holed)
    assert not boundary_loops(fixed) and any("closed 1 hole" in n for n in notes)
    # The import cuts the appendage where it would without the hole, and says why it warns.
    save_mesh(holed, tmp_path / "holed.vtp")
    rc = main(["import-atrium", str(tmp_path / "p"), str(tmp_path / "holed.vtp"), "--id", "H1"])
    out = capsys.readouterr().out
    assert rc == 0 and "hole" in out
    ref = propose_plane(atrium)
    from laa_core.cohort.store import Project

    with Project.open(tmp_path / "p") as p:
        plane = p.get_plane("H1")
        meas = p.get_measurements("H1")
    assert np.linalg.norm(np.asarray(plane["origin"]) - ref.origin) < 3.0
    assert meas["plane_confidence"] >= 0.6 and meas["apex_source"] == "auto"


def test_open_tube_end_is_a_vein_not_a_hole(finger):
    """The finger cut flat across near its tip is a cut vein: not warned about, and then
    not an appendage (a vein ends in a cut loop; an LAA is blind)."""
    atrium, tip, axis = finger
    c = atrium.verts[atrium.faces].mean(axis=1)
    cut = compact(TriMesh(atrium.verts, atrium.faces[(c - tip) @ axis < -12.0]))
    assert [o.kind for o in classify_openings(cut)] == ["vein"]
    assert check_atrium(cut) == []
    with pytest.raises(ValueError, match="no protrusion"):
        propose_plane(cut)


def test_closed_surface_or_whole_atrium_as_an_laa_is_refused(finger, tmp_path, capsys):
    from laa_core.cohort.store import Project

    atrium, tip, _ = finger
    [f] = check_laa(atrium)
    assert f.level == "refuse" and "closed surface" in f.message and "whole atrium" in f.message
    # Open but atrium-sized (a hole cut in the ball, away from the finger): refused too.
    opened = _punch(atrium, atrium.verts[np.argmin(atrium.verts[:, 2])], 6.0)
    assert any(f.level == "refuse" and "whole atrium" in f.message for f in check_laa(opened))
    # A real clipped LAA passes.
    laa = clip_laa(atrium, propose_plane(atrium))
    assert check_laa(laa) == []
    # `project add` refuses before anything enters the cohort, and adds the good one.
    for name, m in (("closed.vtp", atrium), ("opened.vtp", opened), ("laa.vtp", laa)):
        save_mesh(m, tmp_path / name)
    main(["project", "create", str(tmp_path / "p")])
    rc = main(["project", "add", str(tmp_path / "p"), *(str(tmp_path / n) for n in ("closed.vtp", "opened.vtp", "laa.vtp"))])
    err = capsys.readouterr().err
    assert rc == 2 and "closed surface" in err and "whole atrium" in err
    with Project.open(tmp_path / "p") as p:
        assert len(p.patient_ids()) == 1


def test_meshes_in_the_wrong_units_are_refused(finger, tmp_path):
    atrium, _, _ = finger
    laa = clip_laa(atrium, propose_plane(atrium))
    with pytest.raises(ImportCheckError, match="micrometres or scaled x1000"):
        enforce(check_laa(TriMesh(laa.verts * 1000.0, laa.faces)), "laa.stl")
    with pytest.raises(ImportCheckError, match="metres"):
        enforce(check_laa(TriMesh(laa.verts / 1000.0, laa.faces)))
    save_mesh(TriMesh(atrium.verts * 1000.0, atrium.faces), tmp_path / "um.vtp")
    from laa_core.pipeline import import_atrium

    with pytest.raises(ImportCheckError, match="um.vtp: the atrium surface is"):
        import_atrium(tmp_path / "p", "U1", tmp_path / "um.vtp")
    assert not (tmp_path / "p" / "project.sqlite").exists()  # refused before anything was stored


def test_one_click_on_the_appendage_gives_the_automatic_plane(finger, tmp_path, capsys):
    """A click on the finger 10 mm from its tip (not on the tip) starts at the tip, and the
    CLI's --apex goes the same way."""
    atrium, tip, axis = finger
    auto = propose_plane(atrium)
    click = atrium.verts[np.argmin(np.linalg.norm(atrium.verts - (tip - 10.0 * axis + 8.0 * np.cross(axis, [0, 0, 1])), axis=1))]
    plane = propose_plane(atrium, apex=click)
    assert plane.meta["apex_source"] == "given"
    assert np.linalg.norm(np.asarray(plane.meta["apex"]) - tip) < 3.0  # snapped to the tip
    assert np.linalg.norm(plane.origin - auto.origin) < 1.0 and plane.normal @ auto.normal > 0.99
    save_mesh(atrium, tmp_path / "a.vtp")
    assert main(["import-atrium", str(tmp_path / "p"), str(tmp_path / "a.vtp"), "--id", "C1", "--json",
                 "--apex", *map(str, click)]) == 0
    import json

    res = json.loads(capsys.readouterr().out)
    assert res["apex_source"] == "given"
    assert np.allclose(res["plane"]["origin"], plane.origin, atol=1e-6)


def test_hole_in_the_side_of_the_appendage_is_a_hole_and_the_cut_is_unchanged(finger):
    """A 4 mm hole punched in the finger's side wall 8 mm from its tip (as a segmentation
    leaves one): its rim faces along the loop's axis, so it is a hole, not a cut vein (a cut
    vein's wall runs along its loop's axis) - it is closed and the appendage is cut where it is
    without the hole (read as a vein, the branch was dropped: "no protrusion")."""
    from laa_core.surface.plausibility import MAX_RIM_ALIGNMENT, rim_alignment
    from laa_core.surface.plausibility import _loop_frame

    atrium, tip, axis = finger
    side = np.cross(axis, [0.0, 0.0, 1.0])
    p = tip - 8.0 * axis + 8.0 * side / np.linalg.norm(side)
    holed = _punch(atrium, atrium.verts[np.argmin(np.linalg.norm(atrium.verts - p, axis=1))], 4.0)
    (loop,) = boundary_loops(holed)
    assert rim_alignment(holed, loop, _loop_frame(holed, loop)[1]) > MAX_RIM_ALIGNMENT
    assert [o.kind for o in classify_openings(holed)] == ["hole"]
    fixed, _ = prepare_atrium(holed)
    ref, plane = propose_plane(atrium), propose_plane(fixed)
    assert np.linalg.norm(plane.origin - ref.origin) < 3.0 and abs(plane.normal @ ref.normal) > np.cos(np.radians(10))


def test_a_cut_tube_has_its_wall_along_the_loop_axis(finger):
    """The finger cut across (a vein's end) has its rim along the loop's axis: well under the
    limit that tells a hole in a wall, whose rim faces along it."""
    from laa_core.surface.plausibility import MAX_RIM_ALIGNMENT, _loop_frame, rim_alignment

    atrium, tip, axis = finger
    c = atrium.verts[atrium.faces].mean(axis=1)
    cut = compact(TriMesh(atrium.verts, atrium.faces[(c - tip) @ axis < -12.0]))
    (loop,) = boundary_loops(cut)
    n = _loop_frame(cut, loop)[1]
    assert abs(n @ axis) > 0.95
    assert rim_alignment(cut, loop, n) < 0.5 * MAX_RIM_ALIGNMENT


def test_a_torn_atrium_with_many_holes_is_refused(finger):
    """Twelve small holes punched over the ball (a torn surface): refused at import, naming
    the count; two are only warned about and closed."""
    from laa_core.surface.plausibility import MAX_HOLES

    atrium, tip, axis = finger
    k = np.arange(40) + 0.5  # a Fibonacci lattice: holes ~15 mm apart on the ball
    z = 1 - 2 * k / 40
    dirs = np.stack([np.sqrt(1 - z * z) * np.cos(np.pi * (3 - np.sqrt(5)) * k),
                     np.sqrt(1 - z * z) * np.sin(np.pi * (3 - np.sqrt(5)) * k), z], axis=1)
    dirs = dirs[dirs @ axis < -0.2][:12]
    many = atrium
    for d in dirs:
        many = _punch(many, many.verts[np.argmax(many.verts @ d)], 2.5)
    assert len(boundary_loops(many)) >= MAX_HOLES
    with pytest.raises(ImportCheckError, match="holes .* broken"):
        prepare_atrium(many)
    two = atrium
    for d in dirs[:2]:
        two = _punch(two, two.verts[np.argmax(two.verts @ d)], 2.5)
    fixed, notes = prepare_atrium(two)
    assert not boundary_loops(fixed) and any("closed 2 hole" in n for n in notes)
