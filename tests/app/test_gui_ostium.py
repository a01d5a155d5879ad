"""The Ostium tab on the CT: oblique slices that follow the plane, plane undo/redo, the state
line, handles-only plane moves, typed values, and a new proposal from one click on the tip."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6 import QtCore

from tests.app.gui_helpers import hue_fraction, open_ostium_tab, save_shot, wait_for

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def phantom_project_parts():
    from laa_core.segmentation.phantoms import make_phantom
    from laa_core.surface import mask_to_mesh, propose_plane

    image, label, truth = make_phantom(3, spacing=1.5, source="synthetic", with_mesh=True)
    atrium = mask_to_mesh(label)
    plane = propose_plane(atrium)
    return image, atrium, plane


def _grab(widget) -> np.ndarray:
    img = widget.grab().toImage().convertToFormat(widget.grab().toImage().Format.Format_RGB888)
    w, h = img.width(), img.height()
    return np.frombuffer(img.constBits(), np.uint8, count=img.bytesPerLine() * h).reshape(h, -1)[:, :3 * w] \
        .reshape(h, w, 3).copy()


def test_ostium_tab_slices_undo_state_and_click(make_window, phantom_project_parts, tmp_path, artifacts, qtbot):
    import vtk

    from laa_core.cohort.store import Project

    image, atrium, plane = phantom_project_parts
    pr = Project.create(tmp_path / "p")
    pid = pr.add_patient(patient_id="PH3")
    pr.set_scan(pid, image)
    pr.set_mesh(pid, "atrium", atrium)
    pr.set_plane(pid, plane.origin, plane.normal, source="auto")
    pr.set_measurements(pid, {"plane_confidence": plane.meta["confidence"], "plane_reason": plane.meta["reason"]})
    pr.close()
    win, panel = open_ostium_tab(make_window, tmp_path / "p", pid, qtbot)
    o0, n0 = plane.origin, plane.normal
    assert panel.state_label.text().startswith("Plane: stored (automatic), confidence")
    # The three oblique slices show the CT at the plane, the atrium's contour and the trace.
    views = panel.slice_views
    assert [v.slice["name"] for v in views] == ["in the plane", "along the axis (1)", "along the axis (2)"]
    for v in views:
        assert v.slice["image"] is not None and v.slice["contours"]
        assert np.allclose(v.slice["centre"], o0)
        # bright blood pool inside the atrium's contour at the plane's centre
        c = v.slice["image"].shape[0] // 2
        assert v.slice["image"][c, c] > 150.0
    QtCore.QCoreApplication.processEvents()
    shots = [_grab(v) for v in views]
    for k, img in enumerate(shots):
        assert hue_fraction(img, "#ffd700") > 0.002, f"slice {k}: no atrium contour drawn"
    for img in shots[1:]:
        assert hue_fraction(img, "#28d2ff") > 0.002, "no plane trace drawn on the slices along the axis"
    save_shot(win, artifacts, "gui_ostium_ct_slices")
    # Only the handles move the plane: the widget draws no grabbable face; our disc can't be picked.
    w = panel.widget
    assert not w.GetDrawPlane() and not panel._plane_actor.GetPickable()
    # Drag the origin handle 4 mm along the normal: edited, the slices follow.
    w.SetOrigin(*(o0 + 4.0 * n0))
    w.InvokeEvent(vtk.vtkCommand.EndInteractionEvent)
    assert panel.state_label.text().startswith("Plane: edited")
    wait_for(qtbot, lambda: np.allclose(views[0].slice["centre"], o0 + 4.0 * n0, atol=1e-6), 10, "slices")
    # Undo: back to the stored plane and its state; redo: the edit again.
    qtbot.mouseClick(panel.undo_button, QtCore.Qt.LeftButton)
    assert np.allclose(panel.plane[0], o0) and np.allclose(w.GetOrigin(), o0, atol=1e-6)
    assert panel.state_label.text().startswith("Plane: stored (automatic)")
    assert not panel.undo_button.isEnabled() and panel.redo_button.isEnabled()
    qtbot.mouseClick(panel.redo_button, QtCore.Qt.LeftButton)
    assert np.allclose(panel.plane[0], o0 + 4.0 * n0)
    assert panel.state_label.text().startswith("Plane: edited")
    # A typed origin outside the widget's first box is drawn there; one far outside the atrium is refused.
    target = o0 + np.array([0.0, 0.0, 38.0])
    for f, x in zip(panel.origin_fields, target):
        f.setValue(float(x))
    assert np.allclose(w.GetOrigin(), target, atol=0.06)
    before = panel.plane[0].copy()
    panel.origin_fields[0].setValue(float(before[0] + 500.0))
    assert np.allclose(panel.plane[0], before) and "refused" in panel.preview_status.text()
    assert panel.origin_fields[0].value() == pytest.approx(before[0], abs=0.06)
    # One click on the LAA tip proposes again from there.
    tip = np.asarray(plane.meta["apex"])
    panel.propose_from_tip(tip)
    wait_for(qtbot, lambda: panel.state_label.text().startswith("Plane: automatic (from your click"), 60,
             "the proposal from the tip")
    assert np.allclose(panel.plane[0], o0, atol=1.0)


def test_ostium_tab_on_the_real_ct(make_window, shared_data, tmp_path, artifacts, qtbot):
    """The shared CT through the CNN (import_ct): the tab shows the plane on the CT slices."""
    from laa_core.pipeline import import_ct

    res = import_ct(tmp_path / "p", shared_data / "ct" / "cta_heart_crop.nii.gz", "CT1")
    win = make_window(project=tmp_path / "p")
    win.select_patient("CT1")
    win.show_tab("Ostium")
    panel = win.panels["Ostium"]
    wait_for(qtbot, lambda: panel.measurements is not None, 60, "the LAA preview")
    assert np.allclose(panel.plane[0], res["plane"]["origin"], atol=0.06)
    for v in panel.slice_views:
        assert v.slice["image"] is not None and v.slice["contours"]
        assert float(np.std(v.slice["image"])) > 50.0  # real CT structure, not a flat fill
    save_shot(win, artifacts, "gui_ostium_real_ct")


def test_ostium_preview_measures_what_accept_stores(make_window, phantom_project_parts, tmp_path, qtbot):
    """The preview's numbers are the stored ones, also on a rough wall (where re-meshing
    changes the wall's area by a few per cent: the preview used to measure the raw cut)."""
    from laa_core.cohort.store import Project
    from laa_core.io.mesh import TriMesh
    from laa_core.pipeline import import_atrium
    from laa_core.surface.topology import vertex_normals

    _, atrium, _ = phantom_project_parts
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 0.35, size=(atrium.n_verts, 1)) * vertex_normals(atrium)
    rough = TriMesh(atrium.verts + noise, atrium.faces)
    res = import_atrium(tmp_path / "p", "R1", rough)
    stored = res["measurements"]
    win, panel = open_ostium_tab(make_window, tmp_path / "p", "R1", qtbot)
    for key in ("surface_area_mm2", "volume_ml", "ostium_dmax_mm", "ostium_solidity", "depth_mm", "n_verts"):
        assert panel.measurements[key] == pytest.approx(stored[key], rel=1e-9), key
    with Project.open(tmp_path / "p") as pr:
        assert pr.get_mesh("R1", "laa").n_verts == panel.laa.n_verts


@pytest.mark.parametrize("refuse", [False, True])
def test_ostium_tab_judges_the_proposal_as_the_import_does(make_window, phantom_project_parts, tmp_path, qtbot,
                                                          monkeypatch, refuse):
    """A proposal made in the tab is judged on its measured cut as ``import-atrium`` judges it
    (``assess_cut``): the same confidence, and a refusal says so and why (the tab used to show a
    refused proposal as "automatic, confidence 0.42" with the import's reasons left out)."""
    import laa_core.surface.ostium as ostium
    from laa_core.cohort.store import Project
    from laa_core.pipeline import import_atrium

    _, atrium, _ = phantom_project_parts
    if refuse:  # every automatic cut of this phantom then has too wide an ostium for the import
        monkeypatch.setattr(ostium, "AUTO_MAX_DMAX_MM", 5.0)
    with Project.create(tmp_path / "p") as pr:
        pid = pr.add_patient(patient_id="PH3")
        pr.set_mesh(pid, "atrium", atrium)
    win, panel = open_ostium_tab(make_window, tmp_path / "p", pid, qtbot)
    wait_for(qtbot, lambda: "judging" not in panel.state_label.text(), 30, "the proposal's verdict")
    state, said = panel.state_label.text(), panel.source_label.text()
    if refuse:
        with pytest.raises(ostium.SurfaceError, match="refused"):
            import_atrium(tmp_path / "q", "PH3", atrium)
        assert state == "Plane: automatic proposal refused: give the LAA tip or move the plane"
        assert said.startswith("The automatic proposal is refused:") and "its ostium would be" in said
    else:
        res = import_atrium(tmp_path / "q", "PH3", atrium)
        assert state == f"Plane: automatic (automatic, confidence {res['confidence']:.2f})"
        assert res["reason"] in said


def _ostium_on_phantom(make_window, phantom_project_parts, tmp_path, qtbot):
    from laa_core.cohort.store import Project

    image, atrium, plane = phantom_project_parts
    with Project.create(tmp_path / "p") as pr:
        pid = pr.add_patient(patient_id="PH3")
        pr.set_scan(pid, image)
        pr.set_mesh(pid, "atrium", atrium)
        pr.set_plane(pid, plane.origin, plane.normal, source="auto")
    return open_ostium_tab(make_window, tmp_path / "p", pid, qtbot)


def test_a_mouse_drag_on_the_plane_turns_the_camera_and_only_its_handles_move_it(
        make_window, phantom_project_parts, tmp_path, qtbot):
    """Real mouse drags in the 3-D view (Qt events, as a user's): one that starts on the plane's
    face, away from its handles, turns the camera and leaves the plane; one on the origin's
    sphere moves the plane (an edit, one undo step). The face was still picked by the widget
    when it was not drawn: a drag on it pushed the plane 17 mm along its normal on the CT."""
    from tests.app.gui_helpers import mouse_drag, view_pixel

    win, panel = _ostium_on_phantom(make_window, phantom_project_parts, tmp_path, qtbot)
    viewer, plot = panel.viewer, panel.viewer.plotter
    o0, n0 = (x.copy() for x in panel.plane)
    centre = np.array(view_pixel(viewer, o0))
    # a point of the face 20 mm from the origin, the in-plane direction that lies farthest on screen
    a = np.cross(n0, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(n0, a)
    on_face = max((o0 + 20.0 * d for d in (a, -a, b, -b)),
                  key=lambda p: np.linalg.norm(np.array(view_pixel(viewer, p)) - centre))
    start = view_pixel(viewer, on_face)
    assert np.linalg.norm(np.array(start) - centre) > 25, "the face point is too near the origin's handle"
    cam0, n_edits = viewer.camera(), len(panel.history)
    mouse_drag(plot, start, (start[0] + 60, start[1] + 30))
    assert np.allclose(panel.plane[0], o0) and np.allclose(panel.plane[1], n0), "a drag on the face moved the plane"
    assert len(panel.history) == n_edits and panel.state_label.text().startswith("Plane: stored")
    assert not np.allclose(viewer.camera()[0], cam0[0]), "the drag did not turn the camera"
    # the origin's sphere is a handle: dragging it moves the plane (on the turned view)
    o_px = view_pixel(viewer, o0)
    mouse_drag(plot, o_px, (o_px[0] + 30, o_px[1] + 10))
    assert not np.allclose(panel.plane[0], o0), "a drag on the origin's handle did not move the plane"
    assert panel.state_label.text().startswith("Plane: edited") and len(panel.history) == n_edits + 1


def test_one_click_on_the_tip_in_the_3d_view_or_on_a_ct_slice_proposes_again(
        make_window, phantom_project_parts, tmp_path, qtbot, monkeypatch):
    """'Propose from the LAA tip…', then one real click: on the appendage in the 3-D view where
    the plane's normal arrow lies over it (the arrow took the click, and nothing happened), or
    on the appendage in a CT slice along its axis (clicks on the slices did nothing)."""
    import laa_core.surface as surface
    from tests.app.gui_helpers import mouse_click, view_pixel

    win, panel = _ostium_on_phantom(make_window, phantom_project_parts, tmp_path, qtbot)
    asked = []
    real = surface.propose_plane
    monkeypatch.setattr(surface, "propose_plane", lambda atrium, apex=None, **kw:
                        asked.append(None if apex is None else np.asarray(apex, float)) or real(atrium, apex=apex, **kw))
    o0, n0 = (x.copy() for x in panel.plane)
    depth = panel.measurements["depth_mm"]
    # in the 3-D view: the screen point of the arrow's shaft, half-way down the appendage
    qtbot.mouseClick(panel.pick_button, QtCore.Qt.LeftButton)
    assert panel.picking
    mouse_click(panel.viewer.plotter, view_pixel(panel.viewer, o0 + 0.5 * depth * n0))
    wait_for(qtbot, lambda: len(asked) == 1, 10, "a proposal from the click in the 3-D view")
    assert asked[0] is not None and np.linalg.norm(asked[0] - o0) < 2.0 * depth
    wait_for(qtbot, lambda: panel.state_label.text().startswith("Plane: automatic (from your click"), 60,
             "the proposal from the 3-D click")
    assert not panel.picking and panel.widget.GetEnabled(), "the plane's handles stay off after the click"
    # on a CT slice along the axis: the point in the appendage's lumen, 0.6 depth from the plane
    view = panel.slice_views[1]
    sl = view.slice
    target = sl["centre"] + 0.6 * depth * np.asarray(n0)
    d = target - sl["centre"]
    pos = view.to_widget((float(d @ sl["u"]), float(d @ sl["v"])))
    qtbot.mouseClick(view, QtCore.Qt.LeftButton, pos=pos.toPoint())   # not in pick mode: nothing
    assert len(asked) == 1
    qtbot.mouseClick(panel.pick_button, QtCore.Qt.LeftButton)
    qtbot.mouseClick(view, QtCore.Qt.LeftButton, pos=pos.toPoint())
    wait_for(qtbot, lambda: len(asked) == 2, 10, "a proposal from the click on the CT slice")
    assert np.linalg.norm(asked[1] - target) < 1.0   # the clicked point, within a pixel or two
    wait_for(qtbot, lambda: panel.state_label.text().startswith("Plane: automatic (from your click"), 60,
             "the proposal from the slice click")


def test_closing_the_window_waits_for_the_preview_being_clipped(
        make_window, phantom_project_parts, tmp_path, qtbot, monkeypatch):
    """The preview's clip runs in a thread the panel starts itself (no Jobs-dock job): closing the
    window then left it running, and the exit aborted ('terminate called without an active
    exception', exit code 134, on the CT patient)."""
    import time

    import laa_core.surface as surface

    win, panel = _ostium_on_phantom(make_window, phantom_project_parts, tmp_path, qtbot)
    real = surface.clip_laa
    monkeypatch.setattr(surface, "clip_laa", lambda *a, **kw: time.sleep(1.5) or real(*a, **kw))
    o, n = panel.plane
    panel.set_plane(o + 2.0 * n, n, preview=False)
    job = panel.update_preview()
    assert job.active and job not in win.jobs.jobs
    win.close()
    assert not job._thread.is_alive(), "the preview's thread outlived the window"


def test_ctrl_z_in_a_plane_field_undoes_the_plane(make_window, phantom_project_parts, tmp_path, qtbot):
    """After typing a value into a plane field (Enter), Ctrl+Z there went to the field's own text
    undo and the plane stayed; it now undoes the plane, and Ctrl+Shift+Z redoes it."""
    from PySide6 import QtWidgets

    win, panel = _ostium_on_phantom(make_window, phantom_project_parts, tmp_path, qtbot)
    win.activateWindow()
    qtbot.waitUntil(lambda: QtWidgets.QApplication.activeWindow() is win, timeout=5000)
    o0 = panel.plane[0].copy()
    field = panel.origin_fields[2]
    field.setFocus()
    field.lineEdit().selectAll()
    qtbot.keyClicks(field.lineEdit(), f"{o0[2] + 3.0:.1f}")
    qtbot.keyClick(field.lineEdit(), QtCore.Qt.Key_Return)
    assert panel.plane[0][2] == pytest.approx(o0[2] + 3.0, abs=0.06)
    assert QtWidgets.QApplication.focusWidget() in (field, field.lineEdit())
    qtbot.keyClick(QtWidgets.QApplication.focusWidget(), QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier)
    assert np.allclose(panel.plane[0], o0) and panel.state_label.text().startswith("Plane: stored")
    assert field.value() == pytest.approx(o0[2], abs=0.06)
    qtbot.keyClick(QtWidgets.QApplication.focusWidget(), QtCore.Qt.Key_Z,
                   QtCore.Qt.ControlModifier | QtCore.Qt.ShiftModifier)
    assert panel.plane[0][2] == pytest.approx(o0[2] + 3.0, abs=0.06)


def test_the_slices_along_the_axis_say_which_side_is_the_appendage(make_window, phantom_project_parts,
                                                                    tmp_path, qtbot):
    """The two slices along the LAA's axis showed the trace with no word on which side is the LAA."""
    win, panel = _ostium_on_phantom(make_window, phantom_project_parts, tmp_path, qtbot)
    views = panel.slice_views
    assert views[0].side_labels() is None
    for v in views[1:]:
        assert v.side_labels() == ("LAA side ↑", "atrial body ↓")
        # the plane's normal (into the LAA) is the slice's up direction
        assert np.allclose(v.slice["v"], panel.plane[1])
    QtCore.QCoreApplication.processEvents()
    for v, want in zip(views, (False, True, True)):
        r = v._square()
        img = _grab(v)
        top = img[int(r.top()) + 4: int(r.top()) + 18, int(r.left()) + 6: int(r.left()) + 70]
        bottom = img[int(r.bottom()) - 18: int(r.bottom()) - 4, int(r.left()) + 6: int(r.left()) + 70]
        for box in (top, bottom):
            assert (hue_fraction(box, "#28d2ff") > 0.02) == want, v.slice["name"]


def test_accept_laa_is_off_while_the_plane_cuts_no_laa(make_window, phantom_project_parts, tmp_path, qtbot,
                                                      artifacts):
    """A plane beside the atrium (its normal pointing away) cuts no LAA: Accept LAA stayed enabled
    (the accept was refused only after a click). It is disabled, its tooltip and the preview line
    say why, and it is on again once the plane cuts the appendage."""
    from laa_core.cohort.store import Project

    image, atrium, plane = phantom_project_parts
    with Project.create(tmp_path / "p") as pr:
        pid = pr.add_patient(patient_id="PH3")
        pr.set_scan(pid, image)
        pr.set_mesh(pid, "atrium", atrium)
        pr.set_plane(pid, plane.origin, plane.normal)
    win, panel = open_ostium_tab(make_window, tmp_path / "p", pid, qtbot)
    assert panel.accept_button.isEnabled()
    good = (np.array(panel.plane[0]), np.array(panel.plane[1]))
    beside = atrium.verts.max(axis=0) + np.array([2.0, 0.0, 0.0])
    beside[1:] = atrium.verts[:, 1:].mean(axis=0)
    panel.set_plane(beside, [1.0, 0.0, 0.0])
    wait_for(qtbot, lambda: panel.preview_status.text().startswith("This plane does not cut an LAA"), 30,
             "the failed preview")
    assert not panel.accept_button.isEnabled()
    tip = panel.accept_button.toolTip()
    assert tip.startswith("Disabled: this plane does not cut an LAA") and panel.no_laa_reason in tip, tip
    said = panel.preview_status.text()
    assert said.startswith("This plane does not cut an LAA") and "Accept LAA is off" in said, said
    save_shot(win, artifacts, "gui_ostium_accept_off_no_laa")
    panel.set_plane(*good)
    wait_for(qtbot, lambda: panel.preview_status.text().startswith("LAA preview"), 30, "the LAA again")
    assert panel.accept_button.isEnabled() and "Disabled" not in panel.accept_button.toolTip()
