"""Segmentation review as a clinician does it: a brush stroke is one undo step, the brush's size
is drawn on the slice, the 3-D view follows the mask before Accept, the info line says when the
mask was edited; importing a CT starts the CNN at once."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6 import QtCore, QtGui, QtWidgets

from tests.app.gui_helpers import BALL_CENTRE as CENTRE
from tests.app.gui_helpers import BALL_SPACING as SPACING
from tests.app.gui_helpers import job_result
from tests.app.gui_helpers import _grab_array, hue_fraction, save_shot, wait_for

pytestmark = pytest.mark.gui


def _mouse(view, kind, zyx, buttons):
    """Send a real mouse event at voxel ``zyx`` of a slice view (press / move / release)."""
    types = {"press": QtCore.QEvent.MouseButtonPress, "move": QtCore.QEvent.MouseMove,
             "release": QtCore.QEvent.MouseButtonRelease}
    pos = view.widget_pos_of_voxel(zyx)
    button = QtCore.Qt.NoButton if kind == "move" else QtCore.Qt.LeftButton
    ev = QtGui.QMouseEvent(types[kind], pos, view.mapToGlobal(pos), button, buttons,
                           QtCore.Qt.NoModifier)
    QtWidgets.QApplication.sendEvent(view, ev)


def _stroke(view, points):
    _mouse(view, "press", points[0], QtCore.Qt.LeftButton)
    for p in points[1:]:
        _mouse(view, "move", p, QtCore.Qt.LeftButton)
    _mouse(view, "release", points[-1], QtCore.Qt.NoButton)


def _green(arr):
    """Pixels of the brush cursor's colour (bright green, whatever the antialiasing)."""
    a = arr.astype(int)
    return (a[..., 1] > 170) & (a[..., 0] < 150) & (a[..., 2] < 190) & (a[..., 1] - a[..., 0] > 80)


def _amber_fraction(panel):
    from app.views.segmentation_view import hex_colour
    from app.views.slice_view import MASK_COLOURS

    return hue_fraction(np.asarray(panel.viewer.screenshot()), hex_colour(MASK_COLOURS[2]), tol_deg=10)


def test_stroke_is_one_undo_step_cursor_preview_and_edited_flag(make_window, ball_project, qtbot,
                                                               artifacts):
    win = make_window(project=ball_project)
    win.select_patient("B1")
    win.show_tab("Segmentation")
    panel = win.panels["Segmentation"]
    ax = panel.views["axial"]
    assert panel.mask is not None and not panel.edited
    assert "CNN mask" in panel.info.text() and "edited" not in panel.info.text()
    # before Accept the 3-D view shows the CNN mask (no atrium surface is stored yet)
    wait_for(qtbot, lambda: 1 in panel.preview_actors, 30, "the 3-D preview of the mask")
    assert 2 not in panel.preview_actors and _amber_fraction(panel) < 1e-4

    # the brush cursor: a circle of the brush's radius in mm around the voxel under the mouse
    panel.tool_box.setCurrentText("Brush")
    panel.label_box.setCurrentIndex(1)         # 2 appendage
    panel.radius.setValue(3)
    z = CENTRE[0]
    panel.set_cursor((z, 32, 28))
    hover = (z, 50, 12)
    _mouse(ax, "move", hover, QtCore.Qt.NoButton)
    ring = ax.brush_outline()
    assert ring is not None and ax.hover_zyx == hover
    r = ax._layout_rect()
    px_per_mm = r.width() / (ax._image.width() * SPACING[0])
    assert ring.width() / 2 == pytest.approx(3 * min(SPACING) * px_per_mm, rel=0.01)
    shot = _grab_array(ax.grab())
    c = ring.center()
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    on_ring = sum(_green(shot[int(round(c.y() + s * ring.height() / 2)) - 1:
                              int(round(c.y() + s * ring.height() / 2)) + 2,
                              int(round(c.x() + k * ring.width() / 2)) - 1:
                              int(round(c.x() + k * ring.width() / 2)) + 2]).any()
                  for k, s in zip(np.cos(angles), np.sin(angles)))
    assert on_ring >= 14, f"the brush circle is drawn at only {on_ring} of 16 points of its outline"
    QtGui.QImage(ax.grab().toImage()).save(str(artifacts / "gui_brush_cursor.png"))
    panel.tool_box.setCurrentText("Navigate")   # no brush: no circle
    assert ax.brush_outline() is None and not _green(_grab_array(ax.grab())).any()
    panel.tool_box.setCurrentText("Brush")

    # one stroke of 31 mouse positions outside the ball (anterior to it): ONE undo step
    before = panel.mask.copy()
    n_hist = len(panel.editor.history_labels())
    points = [(z, 8, x) for x in range(20, 51)]
    _stroke(ax, points)
    after = panel.mask.copy()
    assert all(after[p] == 2 for p in points)
    assert after[z + 1, 8, 35] == 0                     # a disc in the slice
    assert (after != before).sum() >= 31 * 5
    assert len(panel.editor.history_labels()) == n_hist + 1
    assert panel.edited and "edited since the CNN" in panel.info.text()
    # the 3-D preview follows: the painted appendage label appears, in its colour
    wait_for(qtbot, lambda: 2 in panel.preview_actors, 30, "the preview after the stroke")
    qtbot.wait(50)
    amber = _amber_fraction(panel)
    assert amber > 0.002, f"the stroke is not drawn in 3-D ({100 * amber:.2f} % amber pixels)"
    lo, hi = np.array(panel.preview_actors[2].GetBounds()).reshape(3, 2).T
    for p in (points[0], points[-1]):
        xyz = np.array(panel.image.TransformIndexToPhysicalPoint((p[2], p[1], p[0])))
        assert np.all(xyz >= lo - 4) and np.all(xyz <= hi + 4)
    save_shot(win, artifacts, "gui_segmentation_stroke")
    # Ctrl+Z undoes the whole stroke at once, Ctrl+Shift+Z redoes it
    ax.setFocus()
    qtbot.keyClick(ax, QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier)
    assert np.array_equal(panel.mask, before)
    assert not panel.edited and "edited" not in panel.info.text()
    wait_for(qtbot, lambda: 2 not in panel.preview_actors and 1 in panel.preview_actors, 30,
             "the preview after undo")
    assert _amber_fraction(panel) < 1e-4
    qtbot.keyClick(ax, QtCore.Qt.Key_Z, QtCore.Qt.ControlModifier | QtCore.Qt.ShiftModifier)
    assert np.array_equal(panel.mask, after) and panel.edited
    # Accept stores the edited mask: the info line no longer calls it edited
    qtbot.mouseClick(panel.accept_button, QtCore.Qt.LeftButton)
    wait_for(qtbot, lambda: win.project.get_mesh("B1", "atrium") is not None, 60, "the atrium")
    wait_for(qtbot, lambda: not panel.edited, 10, "the accepted state")
    assert "accepted mask" in panel.info.text() and "edited" not in panel.info.text()


def test_import_ct_starts_the_cnn_with_progress(make_window, shared_data, tmp_path, qtbot, artifacts):
    cta = shared_data / "ct" / "cta_heart_crop.nii.gz"
    if not cta.is_file():
        pytest.skip("the shared CT is not there")
    win = make_window()
    assert win.new_project(tmp_path / "p")
    pid = job_result(qtbot, win.import_ct(cta))
    assert pid is not None, win.last_error
    panel = win.panels["Segmentation"]
    job = win.segmentation_job(pid)
    assert job is not None and job.kind == "segment" and job in win.jobs.jobs   # started at once
    assert win.jobs_panel.row_for(job) is not None
    assert "CNN segmentation" in panel.info.text() and not panel.tool_box.isEnabled()
    seen, texts = [], []
    job.progress.connect(lambda f, _eta, _msg: seen.append(f))
    job.progress.connect(lambda *_: texts.append(panel.info.text()))  # after the panel's slot
    save_shot(win, artifacts, "gui_import_ct_cnn_running")
    wait_for(qtbot, lambda: not job.active, 240, "the CNN")
    assert job.state == "done", job.error
    assert seen and max(seen) > 0.5                       # its progress came through
    assert any("CNN segmentation running:" in t and "%" in t for t in texts), texts[-3:]
    assert win.project.get_mask(pid, "model") is not None
    wait_for(qtbot, lambda: panel.mask is not None and panel.mask.any(), 30, "the CNN mask")
    assert panel.tool_box.isEnabled() and panel.info.text().startswith("CNN mask")
    wait_for(qtbot, lambda: bool(panel.preview_actors), 30, "the 3-D preview")
    save_shot(win, artifacts, "gui_segmentation_cta_cnn")
    # a second import of the same patient's scan does not start a second CNN while one runs
    assert win.start_segmentation(pid) is not job


def test_run_cnn_refuses_an_atrium_under_10_ml_and_keeps_the_users_mask(make_window, ball_project, qtbot,
                                                                      monkeypatch, artifacts):
    """The GUI's Run CNN stored any CNN mask as 'model' for review; import-ct refuses a CNN atrium
    under 10 mL (pipeline.MIN_ATRIUM_ML). The worker runs the same core check
    (pipeline.check_cnn_labels) before it stores: a 1.2 mL thin sheet (the CNN's output on a heart
    mask imported as a CT) is refused with the core's message; the reviewed mask, the CNN mask and
    the atrium stay as they were, and the panel can be used again."""
    import SimpleITK as sitk

    import app.workers as workers
    from laa_core.cohort.store import Project
    from laa_core.pipeline import accept_mask

    with Project.open(ball_project) as pr:
        ball = pr.get_mask("B1", "model")
    n_atrium = accept_mask(ball_project, "B1", ball)["atrium"].n_verts   # the user's reviewed mask
    ball = sitk.GetArrayFromImage(ball)

    class StubCNN(workers.ProcessJob):                   # the worker runs the stand-in network
        def __init__(self, name, target, *a, **kw):
            if target == "app.job_targets:segment_patient":
                target = "tests.app.cnn_stub:segment_patient_thin_sheet"
            super().__init__(name, target, *a, **kw)

    monkeypatch.setattr(workers, "ProcessJob", StubCNN)
    win = make_window(project=ball_project)
    win.select_patient("B1")
    win.show_tab("Segmentation")
    panel = win.panels["Segmentation"]
    assert panel.mask_kind == "user" and np.array_equal(panel.mask > 0, ball > 0)
    job = panel.run_cnn()
    assert job is not None
    wait_for(qtbot, lambda: not job.active, 120, "the CNN job")
    assert job.state == "failed", job.state
    text = win.last_error or ""
    assert "no left atrium" in text and "marks only 1.2 mL" in text and "40-200 mL" in text, text
    assert win.error_box is not None and "1.2 mL" in win.error_box.text()
    for kind in ("user", "model"):
        assert np.array_equal(sitk.GetArrayFromImage(win.project.get_mask("B1", kind)), ball), kind
    assert win.project.get_mesh("B1", "atrium").n_verts == n_atrium
    qtbot.wait(300)
    assert panel.mask_kind == "user" and np.array_equal(panel.mask > 0, ball > 0)
    assert panel.cnn_button.isEnabled() and panel.tool_box.isEnabled()
    save_shot(win, artifacts, "gui_run_cnn_atrium_under_10ml")
