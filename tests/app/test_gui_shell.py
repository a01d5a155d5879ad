"""The shell: menus, patient list, imports (menu and drag and drop), errors, session, reopening."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6 import QtCore, QtGui, QtWidgets

from tests.app.gui_helpers import Answers, job_result, save_shot, wait_for

pytestmark = pytest.mark.gui


def test_parse_args():
    from app.gui import parse_args

    assert parse_args(["--demo"]) == {"demo": True, "project": None, "benchmark": False}
    assert parse_args(["/x"])["project"] == "/x"
    with pytest.raises(ValueError, match="unknown option"):
        parse_args(["--frobnicate"])


def test_menus_list_and_errors(make_window, tmp_path, artifacts, qtbot):
    win = make_window()
    menus = {a.text().replace("&", "") for a in win.menuBar().actions()}
    assert {"File", "Jobs", "Help"} <= menus
    file_items = [a.text().replace("&", "") for a in win.menuBar().actions()[0].menu().actions()]
    for want in ("New project…", "Open project…", "Recent projects", "Import CT…",
                 "Import LAA mesh…", "Import atrium mesh…", "Export patient report…"):
        assert want in file_items
    assert not win.act_import_ct.isEnabled()             # nothing to import into yet
    # opening a folder that is not a project: a readable message box, no exception
    (tmp_path / "empty").mkdir()
    assert not win.open_project(tmp_path / "empty")
    assert win.error_box is not None and win.error_box.isVisible()
    assert "not an LAA Studio project" in win.error_box.text()
    assert "not an LAA Studio project" in win.statusBar().currentMessage()
    save_shot(win, artifacts, "gui_error_window")
    save_shot(win.error_box, artifacts, "gui_error_box")     # the message box itself
    win.error_box.close()
    # a new project, then imports through the API the menus call
    assert win.new_project(tmp_path / "proj")
    assert win.act_import_ct.isEnabled()
    from laa_core.io.mesh import save_mesh
    from laa_core.synthetic import make_laa

    save_mesh(make_laa("cactus", 3, n_verts=300), tmp_path / "P7.ply")
    pid = job_result(qtbot, win.import_mesh(tmp_path / "P7.ply"))            # open mesh, one loop: an LAA
    assert pid and win.project.get_mesh(pid, "laa") is not None
    assert win.project.get_patient(pid).name == "P7"       # the file name is not the ID
    item = win.patient_list.topLevelItem(0)
    assert item.text(0) == pid and item.text(4) == "✓" and item.text(1) == "–"
    assert item.toolTip(0) == f"{pid} (P7)"              # the full ID (it may be elided) and the name
    # a broken file gives a message, not a crash
    (tmp_path / "bad.stl").write_text("this is not a mesh")
    assert job_result(qtbot, win.import_mesh(tmp_path / "bad.stl")) is None
    assert "bad.stl" in win.last_error                     # the user is told which file ...
    # Help > Show log lists what happened, without file names (they often carry a patient's name)
    dlg = win.show_log()
    logged = dlg.findChild(QtWidgets.QPlainTextEdit).toPlainText()
    assert "Import mesh" in logged and "<path>" in logged and "bad.stl" not in logged and "P7" not in logged
    dlg.close()


def test_drop_files_imports_them(make_window, tmp_path, qtbot):
    from laa_core.io.mesh import save_mesh
    from laa_core.synthetic import make_laa

    win = make_window()
    assert win.new_project(tmp_path / "proj")
    save_mesh(make_laa("windsock", 1, n_verts=300), tmp_path / "dropped.vtp")
    (tmp_path / "notes.txt").write_text("x")
    mime = QtCore.QMimeData()
    mime.setUrls([QtCore.QUrl.fromLocalFile(str(tmp_path / "dropped.vtp")),
                  QtCore.QUrl.fromLocalFile(str(tmp_path / "notes.txt"))])
    pos = QtCore.QPointF(win.width() / 2, win.height() / 2)
    enter = QtGui.QDragEnterEvent(pos.toPoint(), QtCore.Qt.CopyAction, mime, QtCore.Qt.LeftButton,
                                  QtCore.Qt.NoModifier)
    QtWidgets.QApplication.sendEvent(win, enter)
    assert enter.isAccepted()
    drop = QtGui.QDropEvent(pos, QtCore.Qt.CopyAction, mime, QtCore.Qt.LeftButton,
                            QtCore.Qt.NoModifier)
    QtWidgets.QApplication.sendEvent(win, drop)
    wait_for(qtbot, lambda: len(win.patient_ids()) == 1, 20, "the dropped mesh")
    pid = win.patient_ids()[0]
    assert win.project.get_patient(pid).name == "dropped"
    assert win.project.get_mesh(pid, "laa") is not None
    wait_for(qtbot, lambda: win.last_error and "notes.txt" in win.last_error, 5, "the error")


def test_session_restored_and_projects_reopened(make_window, cohort_dir, tmp_path, qtbot,
                                                artifacts):
    from laa_core.system import recent_projects

    win = make_window(project=cohort_dir)
    ids = win.patient_ids()
    # the user clicks a patient in the list and opens the Geodesic tab
    item = win.patient_list.topLevelItem(2)
    rect = win.patient_list.visualItemRect(item)
    qtbot.mouseClick(win.patient_list.viewport(), QtCore.Qt.LeftButton, pos=rect.center())
    assert win.patient_id == ids[2]
    win.tabs.setCurrentIndex(3)
    cohort = win.panels["Cohort"]
    wait_for(qtbot, lambda: cohort.result is not None, 30, "the cohort")
    cohort.viewer.plotter.camera.Azimuth(25.0)           # the user turns the cohort map
    camera = cohort.viewer.camera()
    cohort.method_box.setCurrentIndex(1)                  # ... picks agglomerative clustering
    assert cohort.method == "agglomerative"
    cohort.plot_tabs.setCurrentIndex(2)                   # ... looks at the dendrogram
    win.tabs.setCurrentIndex(4)
    assert win.current_tab() == "Geodesic"
    geo = win.panels["Geodesic"]
    geo.speed_box.setCurrentIndex(4)                      # ... and sets the player to 4x, no loop
    geo.loop_box.setChecked(False)
    pair = (geo.src_box.currentText(), geo.tgt_box.currentText())
    assert all(pair)
    win.close()
    assert all(v.closed for p in win.panels.values() for v in p._viewers)
    assert str(cohort_dir.resolve()) in recent_projects()
    # reopening restores patient and tab
    win2 = make_window(project=cohort_dir)
    assert win2.patient_id == ids[2] and win2.current_tab() == "Geodesic"
    assert win2.patient_list.currentItem().text(0) == ids[2]
    geo2 = win2.panels["Geodesic"]
    assert geo2.speed_box.currentIndex() == 4 and not geo2.loop_box.isChecked()
    assert (geo2.src_box.currentText(), geo2.tgt_box.currentText()) == pair
    win2.show_tab("Cohort")
    cohort2 = win2.panels["Cohort"]
    wait_for(qtbot, lambda: cohort2.result is not None, 30, "the cohort")
    assert np.allclose(cohort2.viewer.camera(), camera, atol=1e-3)
    # the clustering method and the plot tab come back, and the map is coloured by that method
    assert cohort2.method == "agglomerative" and cohort2.method_box.currentIndex() == 1
    assert cohort2.plot_tabs.currentIndex() == 2
    assert cohort2.labels() == {k: int(v) for k, v in cohort2.result["agglomerative"]["labels"].items()}
    # open/close projects repeatedly in one window (views are kept, cleared, and still render)
    from laa_core.cohort.store import Project

    Project.create(tmp_path / "empty").close()
    for _ in range(3):
        assert win2.open_project(tmp_path / "empty")
        assert win2.patient_list.topLevelItemCount() == 0
        assert win2.open_project(cohort_dir)
        win2.show_tab("Cohort")
        wait_for(qtbot, lambda: win2.panels["Cohort"].result is not None, 30, "the cohort")
    from tests.app.gui_helpers import assert_view_renders

    assert_view_renders(win2.panels["Cohort"].viewer, "cohort after reopening")
    win2.close_project()
    assert win2.project is None and win2.windowTitle() == "LAA Studio"
    assert win2.patient_list.topLevelItemCount() == 0 and not win2.act_import_ct.isEnabled()
    save_shot(win2, artifacts, "gui_no_project")


def test_export_patient_report(make_window, cohort_dir, tmp_path, qtbot):
    win = make_window(project=cohort_dir)
    pid = win.patient_ids()[0]
    win.select_patient(pid)
    out = tmp_path / "report.pdf"
    ok = win.export_report(out)
    assert ok, win.last_error
    assert out.read_bytes()[:5] == b"%PDF-" and out.stat().st_size > 2000


def test_failing_core_step_gives_a_clear_message(make_window, cohort_dir, qtbot, monkeypatch):
    """A core function that fails: the panel says so in one sentence, the window keeps working."""
    from laa_core.analysis import AnalysisError

    def fail(*args, **kwargs):
        raise AnalysisError("the clustering is not available yet for this cohort.")

    monkeypatch.setattr("laa_core.analysis.analyse", fail)
    win = make_window(project=cohort_dir)
    panel = win.panels["Cohort"]
    panel._dirty_params = True
    panel.auto_k.setChecked(False)       # a K the stored clustering lacks: analyse is needed
    panel.k_spin.setValue(5)
    win.show_tab("Cohort")
    wait_for(qtbot, lambda: win.last_error and "not available yet" in win.last_error, 10, "msg")
    assert "not available yet" in panel.viewer.message.text()
    win.select_patient(win.patient_ids()[0])   # the rest of the window still works
    win.show_tab("Patient")
    assert win.patient_ids()[0] in win.panels["Patient"].text.text()
