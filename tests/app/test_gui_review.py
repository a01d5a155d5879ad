"""Segmentation review and ostium placement, driven as a user would, on a synthetic contrast CT."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6 import QtCore

from tests.app.gui_helpers import job_result
from tests.app.gui_helpers import actor_by_colour, assert_view_renders, hue_match, open_ostium_tab, pixels_at, save_shot, wait_for

pytestmark = pytest.mark.gui


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    """(CT image, label image, atrium mesh file, true ostium (origin, normal), true LAA volume
    (mL)) of a synthetic LA + LAA phantom (2 mm voxels)."""
    from laa_core.io.mesh import save_mesh
    from laa_core.segmentation.phantoms import make_phantom
    from laa_core.surface import mask_to_mesh

    image, label, truth = make_phantom(1, spacing=2.0, source="synthetic", with_mesh=True)
    path = tmp_path_factory.mktemp("phantom") / "PH1_atrium.vtp"
    save_mesh(mask_to_mesh(label), path)
    ostium = (np.asarray(truth.meta["ostium_origin"], float), np.asarray(truth.meta["ostium_normal"], float))
    return image, label, path, ostium, float(truth.meta["volume_ml"])


def section_area(mesh, origin, normal, half=30.0, step=0.25) -> float:
    """Area (mm²) of the cross-section of a closed mesh with a plane, by counting points of a
    ``step`` mm grid in the plane (within ``half`` mm of ``origin``) that lie inside the mesh.
    Independent of the clipping code; its error is about perimeter x step / 4 (< 1 %% here)."""
    import pyvista as pv

    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    g = np.arange(-half, half + step / 2, step)
    a, b = np.meshgrid(g, g)
    pts = np.asarray(origin, float) + a.reshape(-1, 1) * u + b.reshape(-1, 1) * w
    sel = pv.PolyData(pts).select_interior_points(mesh.to_pyvista(), method="cell_locator",
                                                  check_surface=False)
    return float(np.asarray(sel["selected_points"]).astype(bool).sum() * step * step)


def _grey(view):
    return np.asarray(view._buf, dtype=float)


def test_segmentation_review_edit_undo_accept(make_window, phantom, tmp_path, artifacts, qtbot):
    from laa_core.cohort.store import Project

    image, label, _, _, _ = phantom
    pr = Project.create(tmp_path / "p")
    pr.add_patient(patient_id="PH1")
    pr.set_scan("PH1", image)
    pr.set_mask("PH1", "model", label)
    pr.close()
    win = make_window(project=tmp_path / "p")
    win.select_patient("PH1")
    win.show_tab("Segmentation")
    panel = win.panels["Segmentation"]
    assert panel.vol is not None and panel.mask is not None
    views = panel.views
    for v in views.values():
        assert _grey(v).std() > 5, f"{v.orientation} view is blank"
    assert (panel.mask == 1).any() and (panel.mask == 2).any()
    # crosshair: a click in the axial view moves the coronal and sagittal slices
    ax = views["axial"]
    z0 = panel.cursor[0]
    target = (z0, 20, 50)
    qtbot.mouseClick(ax, QtCore.Qt.LeftButton, pos=ax.widget_pos_of_voxel(target).toPoint())
    assert panel.cursor == target
    assert views["coronal"].slice_index() == 20 and views["sagittal"].slice_index() == 50
    qtbot.mouseClick(views["sagittal"], QtCore.Qt.LeftButton,
                     pos=views["sagittal"].widget_pos_of_voxel((30, 20, 50)).toPoint())
    assert panel.cursor[0] == 30 and views["axial"].slice_index() == 30
    # window/level presets change the picture
    before = _grey(ax).copy()
    panel.preset_box.setCurrentIndex(2)  # lung
    assert views["axial"].width_hu == 1500 and views["axial"].level_hu == -600
    assert np.abs(_grey(ax) - before).mean() > 1
    panel.preset_box.setCurrentIndex(0)
    # brush in the axial slice, undo with Ctrl+Z, redo with Ctrl+Shift+Z
    corner = (panel.cursor[0], 5, 5)
    assert panel.mask[corner] == 0
    panel.tool_box.setCurrentText("Brush")
    panel.label_box.setCurrentIndex(1)
    qtbot.mouseClick(ax, QtCore.Qt.LeftButton, pos=ax.widget_pos_of_voxel(corner).toPoint())
    assert panel.mask[corner] == 2
    assert panel.mask[corner[0] + 1, 5, 5] == 0          # a disc in the slice, not a ball
    painted = int((panel.mask == 2).sum())
    ax.setFocus()
    qtbot.keyClick(ax, QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier)
    assert panel.mask[corner] == 0
    qtbot.keyClick(ax, QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier | QtCore.Qt.ShiftModifier)
    assert panel.mask[corner] == 2 and int((panel.mask == 2).sum()) == painted
    # keep largest removes the painted island again
    qtbot.mouseClick(panel.largest_button, QtCore.Qt.LeftButton)
    assert panel.mask[corner] == 0
    save_shot(win, artifacts, "gui_segmentation")
    # accept: user mask stored in the scan's geometry, reviewed, atrium surface meshed
    qtbot.mouseClick(panel.accept_button, QtCore.Qt.LeftButton)
    wait_for(qtbot, lambda: win.project.get_mesh("PH1", "atrium") is not None, 60, "the atrium")
    import SimpleITK as sitk

    user = win.project.get_mask("PH1", "user")
    assert user.GetSize() == image.GetSize() and user.GetOrigin() == image.GetOrigin()
    assert np.array_equal(sitk.GetArrayFromImage(user), panel.mask)
    p = win.project.get_patient("PH1")
    assert p.state["reviewed"] and p.state["atrium"]
    wait_for(qtbot, lambda: panel.viewer.has_plotter and panel._marker is not None
             and actor_by_colour(panel.viewer, "#d98880") is not None, 20, "the atrium in 3-D")
    # the accepted surface and the cursor marker are drawn, each in its colour, the marker where
    # the cursor voxel is
    surface = actor_by_colour(panel.viewer, "#d98880")
    img = assert_view_renders(panel.viewer, "segmentation 3-D", {"atrium": (surface, "#d98880"),
                                                                 "cursor": (panel._marker, "#1f77b4")})
    z, y, x = panel.cursor
    at = pixels_at(panel.viewer, img, [image.TransformIndexToPhysicalPoint((int(x), int(y), int(z)))])
    assert hue_match(at[None], "#1f77b4")[0].all(), "the cursor marker is not at the cursor voxel"
    save_shot(win, artifacts, "gui_segmentation_accepted")


def test_ostium_plane_widget_preview_accept(make_window, phantom, tmp_path, artifacts, qtbot):
    """On an atrium mesh (no CT) with a stored plane at the phantom's true ostium."""
    import vtk

    from laa_core.cohort.store import Project
    from laa_core.io.mesh import load_mesh

    _, _, atrium_path, (origin0, normal0), _ = phantom
    phantom_truth_volume = phantom[4]
    pr = Project.create(tmp_path / "p")
    pid = pr.add_patient(patient_id="PH1")
    pr.set_mesh(pid, "atrium", load_mesh(atrium_path))
    pr.set_plane(pid, origin0, normal0, source="auto")
    pr.close()
    win, panel = open_ostium_tab(make_window, tmp_path / "p", pid, qtbot)
    from app.views.ostium_view import LAA_COLOUR

    assert_view_renders(panel.viewer, "ostium", {"LAA": (panel._laa_actor, LAA_COLOUR),
                                                 "ostium contour": (panel._contour_actor, "#d62728")})
    # the ostium shown is the atrium's cross-section at the true plane (about 290 mm² on this
    # phantom), measured independently; within 3 %: the area-derived diameter then agrees to
    # about 0.3 mm, a fraction of a CT voxel and far below the 2.5 mm reader spread (CLINICAL.md)
    atrium = load_mesh(atrium_path)
    true_area = section_area(atrium, origin0, normal0)
    area0 = panel.measurements["ostium_area_mm2"]
    assert area0 == pytest.approx(true_area, rel=0.03)
    # the LAA behind it is the phantom's appendage: within 15 % of its true volume (what a
    # 1 mm shift of the plane changes, CLINICAL.md; 2 mm voxels blur the rest)
    vol0 = panel.measurements["volume_ml"]
    assert vol0 == pytest.approx(phantom_truth_volume, rel=0.15)
    label = panel.measure_labels["Ostium area"].text()
    assert label.endswith("mm²") and float(label.split()[0]) == pytest.approx(area0, abs=0.05)
    assert panel._contour_actor is not None and panel._laa_actor is not None
    assert np.allclose([f.value() for f in panel.origin_fields], origin0, atol=0.06)
    save_shot(win, artifacts, "gui_ostium_plane")
    # drag the plane (through the widget's API + the end-of-interaction event): 3 mm deeper
    w = panel.widget
    w.SetOrigin(*(origin0 + 3.0 * normal0))
    w.InvokeEvent(vtk.vtkCommand.EndInteractionEvent)
    assert np.allclose([f.value() for f in panel.origin_fields], origin0 + 3 * normal0, atol=0.06)
    wait_for(qtbot, lambda: panel.measurements is not None
             and panel.measurements["ostium_area_mm2"] != area0, 30, "the new preview")
    area3 = panel.measurements["ostium_area_mm2"]
    assert area3 == pytest.approx(section_area(atrium, origin0 + 3 * normal0, normal0), rel=0.03)
    # 3 mm deeper removes the slab between the planes: about mean area x 3 mm (trapezoid rule;
    # 15 %: the section changes non-linearly over 3 mm and the mesh is at 2 mm voxels)
    vol_deeper = panel.measurements["volume_ml"]
    assert vol0 - vol_deeper == pytest.approx(0.5 * (area0 + area3) * 3.0 / 1000.0, rel=0.15)
    # tilt it by typing a normal component into a field
    field = panel.normal_fields[0]
    field.lineEdit().selectAll()
    qtbot.keyClicks(field.lineEdit(), f"{normal0[0] + 0.2:.3f}")
    qtbot.keyClick(field.lineEdit(), QtCore.Qt.Key_Enter)
    n = np.array(w.GetNormal())
    want = np.array([normal0[0] + 0.2, normal0[1], normal0[2]])
    assert np.allclose(n, want / np.linalg.norm(want), atol=0.01)
    # reset to the proposal (propose_plane in the background): fields show the proposal
    qtbot.mouseClick(panel.reset_button, QtCore.Qt.LeftButton)
    wait_for(qtbot, lambda: panel.proposal is not None, 60, "the proposal")
    assert np.allclose([f.value() for f in panel.origin_fields], panel.proposal[0], atol=0.06)
    assert np.allclose(np.array(w.GetOrigin()), panel.proposal[0], atol=1e-3)
    # back on the true ostium, accept: plane (user), re-meshed LAA and measurements stored
    panel.set_plane(origin0, normal0)
    wait_for(qtbot, lambda: panel.measurements is not None and abs(
        panel.measurements["ostium_area_mm2"] - area0) < 1e-6, 30, "the preview")
    assert panel.measurements["volume_ml"] > vol_deeper   # a deeper plane keeps less LAA
    qtbot.mouseClick(panel.accept_button, QtCore.Qt.LeftButton)
    wait_for(qtbot, lambda: win.project.get_mesh(pid, "laa") is not None, 60, "the LAA")
    plane = win.project.get_plane(pid)
    assert plane["source"] == "user" and np.allclose(plane["origin"], origin0, atol=0.06)
    m = win.project.get_measurements(pid)
    assert m["ostium_area_mm2"] == pytest.approx(area0, rel=0.1)
    wait_for(qtbot, lambda: win.patient_list.topLevelItem(0).text(4) == "✓", 10, "the list")
    save_shot(win, artifacts, "gui_ostium_accepted")


def test_import_ct_file_shows_slices(make_window, phantom, tmp_path, qtbot):
    import SimpleITK as sitk

    image = phantom[0]
    sitk.WriteImage(image, str(tmp_path / "CT_042.nii.gz"))
    win = make_window()
    assert win.new_project(tmp_path / "p")
    pid = job_result(qtbot, win.import_ct(tmp_path / "CT_042.nii.gz"))
    assert pid is not None, win.last_error
    assert win.project.get_patient(pid).name == "CT_042" and pid != "CT_042"
    assert win.project.get_patient(pid).state["scan"]
    assert win.current_tab() == "Segmentation"
    panel = win.panels["Segmentation"]
    assert panel.vol is not None and panel.vol.shape == sitk.GetArrayViewFromImage(image).shape
    assert _grey(panel.views["coronal"]).std() > 5
    # the CNN starts at once in the background; the info line follows it
    assert win.segmentation_job(pid) is not None and "CNN segmentation" in panel.info.text()
