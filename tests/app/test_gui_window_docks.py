"""The window around the tabs: the patient list stays readable, the Jobs dock keeps to a few
rows and shrinks when cleared, an import proposes the ostium plane once."""
from __future__ import annotations

import numpy as np
import pytest

from tests.app.gui_helpers import job_result, save_shot, wait_for

pytestmark = pytest.mark.gui

LONG_ID = "CARDIO-2024-000123"        # 18 characters (ID_CHARS_SHOWN): shown whole
TOO_LONG_ID = "STUDY-" + "X" * 40 + "-END"


def test_patient_ids_readable_and_long_texts_elide(make_window, ball_project, qtbot, artifacts):
    from laa_core.cohort.store import Project

    pr = Project.open(ball_project)
    pr.add_patient(patient_id=LONG_ID)
    pr.add_patient(patient_id=TOO_LONG_ID)
    pr.close()
    win = make_window(project=ball_project)
    win.show_tab("Patient")
    qtbot.wait(100)
    dock = win.findChild(type(win.jobs_dock), "dock-patients")
    width0, win_w = dock.width(), win.width()
    lst = win.patient_list
    fm = lst.fontMetrics()
    items = {lst.topLevelItem(i).text(0): lst.topLevelItem(i) for i in range(lst.topLevelItemCount())}
    assert set(items) == {"B1", LONG_ID, TOO_LONG_ID}
    # every state column fits, and IDs up to 18 characters are drawn whole
    header = lst.header()
    assert sum(header.sectionSize(k) for k in range(header.count())) <= lst.viewport().width() + 1
    assert lst.columnWidth(0) >= fm.horizontalAdvance(LONG_ID) + 8
    assert items[TOO_LONG_ID].toolTip(0).startswith(TOO_LONG_ID)   # elided, the tooltip has it
    # the Segmentation tab with a long info line does not squeeze the dock
    win.select_patient("B1")
    win.show_tab("Segmentation")
    panel = win.panels["Segmentation"]
    panel.info.setText("CNN mask, edited since the CNN (not accepted yet) · " + "a very long note " * 20)
    qtbot.wait(100)
    assert abs(dock.width() - width0) <= 2, f"the patient dock went from {width0} to {dock.width()} px"
    assert win.width() == win_w, "the window grew to make room for the tab"
    assert lst.columnWidth(0) >= fm.horizontalAdvance(LONG_ID) + 8
    assert panel.info.is_elided() and panel.info.displayed_text().endswith("…")
    assert panel.info.toolTip() == panel.info.text()
    assert panel.info.width() <= panel.width()
    save_shot(win, artifacts, "gui_window_patient_list")


def test_jobs_dock_keeps_to_a_few_rows_and_shrinks_when_cleared(make_window, qtbot, artifacts):
    from app.workers import ThreadJob

    win = make_window()
    dock = win.jobs_dock
    qtbot.wait(50)
    empty_h = dock.height()
    central_h = win.tabs.height()

    def submit(k):
        job = ThreadJob(f"quick job {k}", lambda progress, cancel: k, kind="quick")
        win.jobs.submit(job)
        return job

    heights = []
    jobs = []
    for k in range(12):
        jobs.append(submit(k))
        qtbot.wait(20)
        heights.append(dock.height())
    wait_for(qtbot, lambda: not any(j.active for j in jobs), 20, "the jobs")
    qtbot.wait(50)
    row_h = win.jobs_panel.row_height()
    assert row_h > 0
    # it grows for the first rows, then stays: the rest scroll
    assert heights[0] > empty_h
    assert len(set(heights[4:])) == 1, f"the dock grows with every job: {heights}"
    assert heights[-1] <= empty_h + 4 * row_h + 12, heights
    assert win.tabs.height() >= central_h - 4 * row_h - 12          # the tabs keep their room
    save_shot(win, artifacts, "gui_jobs_dock_many")
    win.jobs_panel.clear_button.click()
    qtbot.wait(50)
    assert not win.jobs_panel.rows
    assert abs(dock.height() - empty_h) <= 2, f"the cleared dock is {dock.height()} px, was {empty_h}"
    assert abs(win.tabs.height() - central_h) <= 2


@pytest.fixture
def atrium_file(tmp_path):
    """A closed atrium-like surface (a ball with a blind pouch), as a mesh file."""
    import SimpleITK as sitk

    from laa_core.io.mesh import save_mesh
    from laa_core.surface import mask_to_mesh

    z, y, x = np.mgrid[0:48, 0:48, 0:64]
    body = (x - 24) ** 2 + (y - 24) ** 2 + (z - 24) ** 2 <= 16 ** 2
    pouch = ((x - 44) ** 2 / 1.0 + (y - 24) ** 2 * 4 + (z - 24) ** 2 * 4) <= 11 ** 2
    img = sitk.GetImageFromArray((body | pouch).astype(np.uint8))
    img.SetSpacing((1.5, 1.5, 1.5))
    path = tmp_path / "atrium.vtp"
    save_mesh(mask_to_mesh(img), path)
    return path


def test_an_import_proposes_the_ostium_once(make_window, atrium_file, tmp_path, qtbot, monkeypatch):
    import laa_core.surface as surface
    from laa_core.surface import Plane

    calls = []

    def counting_proposal(atrium, *args, **kwargs):
        calls.append(atrium.n_verts)
        return Plane(atrium.verts.mean(axis=0), (1.0, 0.0, 0.0))

    monkeypatch.setattr(surface, "propose_plane", counting_proposal)
    win = make_window()
    assert win.new_project(tmp_path / "p")
    panel = win.panels["Ostium"]

    def settled(n):
        wait_for(qtbot, lambda: len(calls) >= n and panel.proposal is not None, 30, "the proposal")
        qtbot.wait(400)  # a second proposal would be queued by now
        return len(calls)

    proposals = lambda: [j for j in win.jobs.jobs if j.kind == "propose"]  # noqa: E731
    # from another tab: the import shows the Ostium tab, which proposes once
    pid = job_result(qtbot, win.import_mesh(atrium_file, "atrium"))
    assert pid is not None, win.last_error
    assert win.current_tab() == "Ostium"
    assert settled(1) == 1 and len(proposals()) == 1
    # with the Ostium tab shown, a new patient's atrium
    pid2 = job_result(qtbot, win.import_mesh(atrium_file, "atrium"))
    assert pid2 != pid and panel.patient_id == pid2
    assert settled(2) == 2 and len(proposals()) == 2
    # the same patient's atrium again (replaced), and a dropped file
    assert job_result(qtbot, win.import_mesh(atrium_file, "atrium", patient_id=pid2)) == pid2
    assert settled(3) == 3
    win.show_tab("Patient")
    [job] = win.import_paths([str(atrium_file)])
    assert job_result(qtbot, job) is not None
    assert settled(4) == 4 and len(proposals()) == 4
