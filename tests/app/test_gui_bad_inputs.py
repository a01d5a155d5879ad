"""The bad inputs of issue 14 as a file dialog delivers them to the main window: each import,
open and export refuses with one readable message, the window stays up, the store is unchanged."""
from __future__ import annotations

import shutil

import pytest

from laa_core.cohort.store import DB_NAME
from tests.app.gui_helpers import job_result
from tests.core.bad_inputs_kit import bad_input_files, file_checksum, store_checksum


def _message(win) -> str:
    text = win.last_error or ""
    assert text and "Traceback" not in text
    return text


def test_bad_files_from_the_import_dialogs(make_window, cohort_dir, tmp_path, artifacts, qtbot):
    bad = bad_input_files(tmp_path / "bad")
    win = make_window(project=cohort_dir)
    n = len(win.patient_ids())
    before = store_checksum(cohort_dir)
    for case, path in bad.items():
        win.last_error = None
        if case in ("truncated nii.gz", "DICOM series, first slice truncated"):
            assert job_result(qtbot, win.import_ct(path)) is None, case
            assert "truncated" in _message(win)
            continue
        for kind in ("laa", "atrium"):
            win.last_error = None
            assert job_result(qtbot, win.import_mesh(path, kind)) is None, case
            text = _message(win)
            assert path.name in text or "NaN" in text or "exist" in text or "folder" in text, (case, text)
    assert len(win.patient_ids()) == n
    assert store_checksum(cohort_dir) == before
    assert win.isVisible()
    win.last_error = None
    assert job_result(qtbot, win.import_mesh(bad["corrupt binary vtk"], "laa")) is None   # the message box a user sees
    from PySide6 import QtWidgets

    QtWidgets.QApplication.processEvents()
    assert win.error_box is not None and "crashed on it" in win.error_box.text()
    win.error_box.grab().save(str(artifacts / "gui_bad_mesh_error.png"))


def test_damaged_and_read_only_projects_from_the_open_dialog(make_window, cohort_dir, tmp_path, monkeypatch):
    from laa_core.cohort import store as store_mod

    damaged = tmp_path / "damaged"
    shutil.copytree(cohort_dir, damaged)
    for side in ("-wal", "-shm"):
        (damaged / f"{DB_NAME}{side}").unlink(missing_ok=True)
    (damaged / DB_NAME).write_bytes(b"")
    before = file_checksum(damaged)
    win = make_window()
    assert not win.open_project(damaged)
    assert "restore" in _message(win) and win.project is None
    assert file_checksum(damaged) == before
    monkeypatch.setattr(store_mod, "_writable", lambda root: False)
    ro_before = store_checksum(cohort_dir)
    assert win.open_project(cohort_dir)
    assert "read-only" in win.windowTitle() and win.project.read_only
    win.close_project()
    assert store_checksum(cohort_dir) == ro_before


def test_report_export_never_overwrites_the_project(make_window, cohort_dir, tmp_path):
    win = make_window(project=cohort_dir)
    win.select_patient(win.patient_ids()[0])
    before, db = store_checksum(cohort_dir), (cohort_dir / DB_NAME).read_bytes()[:100]
    for target in (cohort_dir / DB_NAME, cohort_dir / "arrays" / "r.pdf"):
        win.last_error = None
        assert not win.export_report(target)
        assert "project's own files" in _message(win)
        assert not win.export_cohort_report(target, covariates=False)
    assert (cohort_dir / DB_NAME).read_bytes()[:100] == db and store_checksum(cohort_dir) == before
    out = tmp_path / "r.pdf"
    assert win.export_report(out) and out.read_bytes().startswith(b"%PDF")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_scan_warnings_are_shown_when_a_ct_is_imported(make_window, tmp_path, artifacts, qtbot, monkeypatch):
    # The GUI's CT import dropped the scan's warnings (a series of another modality, intensities
    # that are not HU): the CLI printed them, the window imported the MR and said nothing.
    from PySide6 import QtWidgets

    from laa_core.io.scan import write_dicom_series
    from laa_core.segmentation.phantoms import make_phantom
    from tests.app.gui_helpers import save_shot

    image, _, _ = make_phantom(5, spacing=3.0, source="synthetic")
    folder = tmp_path / "series"
    write_dicom_series(image, folder, patient={"Modality": "MR"})
    win = make_window()
    monkeypatch.setattr(win, "start_segmentation", lambda pid: None)  # the CNN is not what is tested
    assert win.new_project(tmp_path / "proj")
    pid = job_result(qtbot, win.import_ct(folder))
    assert pid is not None, win.last_error
    QtWidgets.QApplication.processEvents()
    words = "the series is modality MR, not CT"
    assert win.last_warning and words in win.last_warning and pid in win.last_warning
    box = win.warning_box
    assert box is not None and box.isVisible() and words in box.text()
    box.grab().save(str(artifacts / "gui_scan_warning_box.png"))
    box.accept()
    # kept with the patient: its Patient tab lists it (also after reopening the project)
    win.close_project()
    assert win.open_project(tmp_path / "proj")
    win.select_patient(pid)
    win.show_tab("Patient")
    text = win.panels["Patient"].text.text()
    assert "Check the scan" in text and words in text
    save_shot(win, artifacts, "gui_scan_warning_patient_tab")
    # a scan without warnings shows none
    ok = tmp_path / "ok"
    write_dicom_series(image, ok)
    win.last_warning = None
    pid2 = job_result(qtbot, win.import_ct(ok))
    QtWidgets.QApplication.processEvents()
    assert pid2 is not None and win.last_warning is None
    win.select_patient(pid2)
    assert "Check the scan" not in win.panels["Patient"].text.text()


def test_jobs_on_a_read_only_project_are_refused_before_they_run(make_window, ball_project, tmp_path, qtbot,
                                                                 monkeypatch):
    # On a read-only project 'Compute pairwise distances' raised out of the menu action ('Unexpected
    # error', a traceback in the log), and 'Run CNN' segmented for as long as the CNN takes, then
    # failed to store its mask. Now each is refused at once, with the reason, and nothing runs.
    from laa_core.cohort import store as store_mod
    from laa_core.io.mesh import save_mesh
    from tests.core.cohort.cohort_testkit import cup

    monkeypatch.setattr(store_mod, "_writable", lambda root: False)
    before = store_checksum(ball_project)
    win = make_window(project=ball_project)
    assert win.project.read_only
    mesh = save_mesh(cup(), tmp_path / "laa.ply")
    for what, start in (("Distances", lambda: win.start_distances(preset="test", workers=1)),
                        ("Run CNN", lambda: win.start_segmentation("B1")),
                        ("Import mesh", lambda: win.import_mesh(mesh, "laa"))):
        win.last_error = None
        assert start() is None, what
        assert "read-only" in _message(win) and "Copy it to a writable folder" in win.last_error, what
    assert not win.jobs.active() and win.segmentation_job("B1") is None
    assert store_checksum(ball_project) == before


def test_a_report_of_a_one_patient_project_says_what_it_needs(make_window, tmp_path, qtbot, capsys):
    """One patient with an LAA: 'Export report' offered to compute the cohort's distances (there
    are none to compute: the same question came back every time), and the CLI said that 'a cohort
    report needs at least 3' when a patient report was asked for."""
    from laa_core.cli import main as cli
    from laa_core.cohort.store import Project
    from laa_core.synthetic import make_laa
    from tests.app.gui_helpers import Answers

    with Project.create(tmp_path / "p") as pr:
        pr.add_patient(patient_id="ONE")
        pr.set_mesh("ONE", "laa", make_laa("windsock", seed=1, n_verts=300))
    answers = Answers(True)
    win = make_window(project=tmp_path / "p", ask=answers)
    win.select_patient("ONE")
    for export in (win.export_report, win.export_cohort_report):
        assert export(tmp_path / "r.pdf") is False
        assert "at least 3 clustered LAAs; this project has 1 patient with an LAA" in win.last_error
    assert answers.asked == [] and not win.jobs.active(), "it offered a distances run that has nothing to do"
    assert not (tmp_path / "r.pdf").exists()
    capsys.readouterr()
    assert cli(["report", str(tmp_path / "p"), "--patient", "ONE", "--out", str(tmp_path / "r.pdf")]) == 2
    err = capsys.readouterr().err
    assert "has 1 patient with an LAA mesh; a patient report (patient ONE's place among clustered LAAs) " \
           "needs a clustered cohort of at least 3" in err, err
