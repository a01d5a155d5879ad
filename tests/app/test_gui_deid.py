"""A DICOM series full of identifying fields imported through the GUI: no header value, and not
the folder's name (hospital exports are named after the patient), reaches the project, the
settings or the log (Help > Show log, the log records, the log file)."""
from __future__ import annotations

import logging

import pytest

from tests.app.gui_helpers import job_result
from tests.core.test_deid_end_to_end import FOLDER, PHI, found_in, identifying_values, leaks

pytestmark = pytest.mark.gui


def test_gui_dicom_import_keeps_identities_out(make_window, tmp_path, qtbot, monkeypatch, caplog):
    import pydicom
    import sqlite3

    from PySide6 import QtWidgets

    from laa_core.io.scan import write_dicom_series
    from laa_core.segmentation.phantoms import make_phantom

    home = tmp_path / "home"
    monkeypatch.setenv("LAA_STUDIO_HOME", str(home))
    caplog.set_level(logging.DEBUG)
    image, _, _ = make_phantom(5, spacing=3.0, source="synthetic")
    folder = tmp_path / "hospital" / FOLDER
    files = write_dicom_series(image, folder, series_description="CTA Marchetti", patient=PHI)
    ds = pydicom.dcmread(files[0])
    values = identifying_values([ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.FrameOfReferenceUID,
                                 ds.SOPInstanceUID])
    win = make_window()
    assert win.new_project(tmp_path / "proj")
    pid = job_result(qtbot, win.import_ct(folder))
    assert pid is not None, win.last_error
    assert win.project.get_scan(pid).GetSize() == image.GetSize()
    assert win.project.get_patient(pid).name is None      # a DICOM folder's name is not kept
    assert win.current_tab() == "Segmentation" and win.panels["Segmentation"].vol is not None
    logged = win.show_log().findChild(QtWidgets.QPlainTextEdit).toPlainText()
    assert f"patient {pid}" in logged                          # the import was logged ...
    assert found_in(logged, values) == []                      # ... without identities or the folder
    assert found_in(caplog.text, values) == []
    win.close_project()
    con = sqlite3.connect(tmp_path / "proj" / "project.sqlite")
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    assert leaks(tmp_path / "proj", values) == []
    assert leaks(home, values) == [] and leaks(tmp_path / "config", values) == []
