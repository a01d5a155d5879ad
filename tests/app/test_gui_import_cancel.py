"""Cancel of a CT / mesh import and of the CNN from the Jobs dock: a cancelled job stores nothing.

The imports run in a worker thread (``MainWindow.import_ct`` / ``import_mesh``). Each test holds
the job at a known point (a reader that waits for the test, a write that waits), presses the
row's Cancel button as a user would, and checks the project afterwards: same rows, same files,
no half patient. A cancel that comes while the result is being stored is refused, and the job
then finishes: "cancelled" never hides a stored patient.
"""
from __future__ import annotations

import threading

import numpy as np
import pytest
from PySide6 import QtCore

from app.workers import CANCEL_GRACE_S
from tests.app.gui_helpers import job_result, save_shot, wait_for
from tests.core.bad_inputs_kit import store_checksum

pytestmark = pytest.mark.gui


def _ct_file(path, shape=(24, 40, 40), spacing=(1.5, 1.5, 2.0)):
    import SimpleITK as sitk

    arr = np.random.default_rng(1).normal(0, 20, shape).astype(np.int16)
    image = sitk.GetImageFromArray(arr)
    image.SetSpacing(spacing)
    sitk.WriteImage(image, str(path))
    return path


def _hold(monkeypatch, module, name):
    """Replace ``module.name`` with a copy that says when it is entered and waits for release."""
    entered, release = threading.Event(), threading.Event()
    real = getattr(module, name)

    def held(*args, **kwargs):
        entered.set()
        assert release.wait(20), "the test never released the held call"
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, held)
    return entered, release


def _wait_event(qtbot, event, what):
    wait_for(qtbot, event.is_set, 20, what)


def _click_cancel(qtbot, win, job):
    row = win.jobs_panel.row_for(job)
    assert row is not None and row.cancel_button.isEnabled()
    qtbot.mouseClick(row.cancel_button, QtCore.Qt.LeftButton)
    return row


def _last_window(messages) -> int:
    """The index k of the last 'window k/n' progress message of the CNN (0: none yet)."""
    done = [m for m in messages if m.startswith("window ")]
    return int(done[-1].split()[1].split("/")[0]) if done else 0


def _files(root):
    return sorted(p.relative_to(root).as_posix() for p in (root / "arrays").rglob("*") if p.is_file())


@pytest.fixture
def one_patient(tmp_path):
    """A project with one LAA patient (so that 'unchanged' is more than 'empty')."""
    from laa_core.cohort.store import Project
    from laa_core.synthetic import make_laa

    pr = Project.create(tmp_path / "p")
    pr.add_patient(patient_id="P0")
    pr.set_mesh("P0", "laa", make_laa("windsock", 0, n_verts=200))
    pr.close()
    return tmp_path / "p"


def test_cancel_a_ct_import_while_it_reads_stores_nothing(make_window, one_patient, tmp_path, qtbot,
                                                          monkeypatch, artifacts):
    from laa_core.io import scan as scan_mod

    ct = _ct_file(tmp_path / "CT_7.nii.gz")
    win = make_window(project=one_patient)
    started = []
    monkeypatch.setattr(win, "start_segmentation", lambda pid: started.append(pid))
    before, files = store_checksum(one_patient), _files(one_patient)
    reading, release = _hold(monkeypatch, scan_mod, "load_scan")
    job = win.import_ct(ct)
    assert job is not None and job.kind == "import"
    _wait_event(qtbot, reading, "the import to start reading")
    assert win.isVisible() and job.active                   # the GUI thread is free meanwhile
    row = _click_cancel(qtbot, win, job)
    save_shot(win, artifacts, "gui_import_ct_cancelling")
    release.set()                                          # the read finishes, then sees the cancel
    assert job_result(qtbot, job) is None
    assert job.state == "cancelled" and row.info.text() == "cancelled"
    assert win.project.patient_ids() == ["P0"] and started == []
    assert store_checksum(one_patient) == before and _files(one_patient) == files
    assert win.project.check() == [] and win.last_error is None


def test_a_failed_write_of_an_imported_ct_leaves_no_half_patient(make_window, one_patient, tmp_path, qtbot,
                                                                 monkeypatch):
    import SimpleITK as sitk

    ct = _ct_file(tmp_path / "CT_8.nii.gz")
    win = make_window(project=one_patient)
    monkeypatch.setattr(win, "start_segmentation", lambda pid: None)
    before, files = store_checksum(one_patient), _files(one_patient)

    def disk_full(image, path, *args):
        with open(path, "wb") as fh:                       # a part of the file is written ...
            fh.write(b"\0" * 100)
        raise OSError(28, "No space left on device")        # ... then the disk is full

    monkeypatch.setattr(sitk, "WriteImage", disk_full)
    job = win.import_ct(ct)
    assert job_result(qtbot, job) is None and job.state == "failed"
    assert "No space left" in win.last_error and "\n" not in win.last_error
    assert win.project.patient_ids() == ["P0"]              # no patient without its scan
    assert store_checksum(one_patient) == before and _files(one_patient) == files


def test_a_cancel_while_the_import_is_stored_is_refused_and_it_completes(make_window, one_patient, tmp_path,
                                                                         qtbot, monkeypatch, artifacts):
    import SimpleITK as sitk

    ct = _ct_file(tmp_path / "CT_9.nii.gz")
    win = make_window(project=one_patient)
    started = []
    monkeypatch.setattr(win, "start_segmentation", lambda pid: started.append(pid))
    writing, release = _hold(monkeypatch, sitk, "WriteImage")
    job = win.import_ct(ct)
    _wait_event(qtbot, writing, "the scan's write")
    assert job.committed
    row = _click_cancel(qtbot, win, job)
    assert "too late" in row.info.text() and not job.cancel()
    save_shot(win, artifacts, "gui_import_cancel_refused_while_storing")
    release.set()
    pid = job_result(qtbot, job)
    assert job.state == "done" and pid is not None and pid != "P0"
    assert win.project.get_patient(pid).state["scan"] and win.project.get_patient(pid).name == "CT_9"
    assert win.project.get_scan(pid).GetSize() == (40, 40, 24)
    assert started == [pid] and win.patient_id == pid       # the window moved on as after any import
    assert win.project.check() == []


@pytest.mark.parametrize("held", ["reading", "plausibility"])
def test_cancel_a_mesh_import_stores_nothing(make_window, one_patient, tmp_path, qtbot, monkeypatch, held):
    """Cancelled while the file is read (the work stops there: no checks, no repairs run) or
    during the last check before the store (the store is refused): nothing is stored."""
    from laa_core.io import mesh as mesh_mod
    from laa_core.io import mesh_check
    from laa_core.io.mesh import save_mesh
    from laa_core.surface import plausibility
    from laa_core.synthetic import make_laa

    save_mesh(make_laa("cactus", 3, n_verts=300), tmp_path / "P7.ply")
    win = make_window(project=one_patient)
    before, files = store_checksum(one_patient), _files(one_patient)
    checked = []
    real_check = mesh_check.check_mesh
    monkeypatch.setattr(mesh_check, "check_mesh", lambda *a, **k: checked.append(1) or real_check(*a, **k))
    module, name = (mesh_mod, "load_mesh") if held == "reading" else (plausibility, "check_laa")
    entered, release = _hold(monkeypatch, module, name)
    job = win.import_mesh(tmp_path / "P7.ply", "laa")
    _wait_event(qtbot, entered, f"the mesh import's {held}")
    _click_cancel(qtbot, win, job)
    release.set()
    assert job_result(qtbot, job) is None and job.state == "cancelled"
    assert len(checked) == (0 if held == "reading" else 1)   # it stopped at the next step
    assert win.project.patient_ids() == ["P0"]
    assert store_checksum(one_patient) == before and _files(one_patient) == files
    # the same file imports when nobody cancels it (the cancel, not the file, stopped it)
    pid = job_result(qtbot, win.import_mesh(tmp_path / "P7.ply", "laa"))
    assert pid is not None and win.project.get_mesh(pid, "laa") is not None


def test_cancel_the_cnn_keeps_the_stored_mask(make_window, tmp_path, qtbot, caplog):
    """The real CNN in its worker process, cancelled after its first window: the patient's
    earlier mask stays (same file, same labels), nothing new is written, the panel can run it again."""
    import SimpleITK as sitk

    from laa_core.cohort.store import Project

    # a CT large enough for many sliding windows (about 20 at 2 mm), a bright ball in it
    z, y, x = np.mgrid[0:72, 0:150, 0:150]
    ball = (x - 75) ** 2 + (y - 75) ** 2 + ((z - 36) * 4 / 3) ** 2 <= 35 ** 2
    arr = np.where(ball, 380, -60).astype(np.int16)
    image = sitk.GetImageFromArray(arr)
    image.SetSpacing((1.6, 1.6, 2.0))
    old = sitk.GetImageFromArray(ball.astype(np.uint8))
    old.CopyInformation(image)
    pr = Project.create(tmp_path / "p")
    pr.add_patient(patient_id="S1", scan=image)
    pr.set_mask("S1", "model", old)
    pr.close()
    root = tmp_path / "p"
    win = make_window(project=root)
    win.select_patient("S1")
    win.show_tab("Segmentation")                           # (the session setting is saved here)
    panel = win.panels["Segmentation"]
    before, files = store_checksum(root), _files(root)
    messages = []
    job = win.start_segmentation("S1")
    job.progress.connect(lambda _f, _eta, msg: messages.append(msg))
    wait_for(qtbot, lambda: any(m.startswith("window ") for m in messages), 60, "the CNN's first window")
    n_windows = int(next(m for m in messages if m.startswith("window ")).split("/")[1])
    assert n_windows >= 8, n_windows                       # there was work left to cancel
    _click_cancel(qtbot, win, job)
    seen_at_cancel = _last_window(messages)
    wait_for(qtbot, lambda: not job.active, 3 * CANCEL_GRACE_S, "the cancel")
    # the CNN stopped itself at its next window, before the job would terminate its process
    # (CANCEL_GRACE_S after the cancel, logged). Counted in windows and events, not seconds: at a
    # load of 8 one window takes longer (a 5 s bound failed once, 5.9 s), and the worker's exit after
    # it said 'cancelled' can outlast the job's 2 s join (exit code None then).
    assert job.state == "cancelled"
    # it said so itself: the job was not ended by terminating its process after the grace time
    assert not [r for r in caplog.records if "did not stop" in r.getMessage()], "the worker was terminated"
    # the window running at the cancel ends, one more report may be in flight; then it stops
    assert _last_window(messages) <= seen_at_cancel + 2 < n_windows, (seen_at_cancel, messages[-3:])
    assert store_checksum(root) == before and _files(root) == files
    kept = sitk.GetArrayFromImage(win.project.get_mask("S1", "model"))
    assert np.array_equal(kept, ball.astype(np.uint8))
    assert win.segmentation_job("S1") is None and panel.cnn_button.isEnabled()
    assert "cancelled" in win.statusBar().currentMessage()
