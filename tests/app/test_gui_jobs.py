"""Background jobs: progress, ETA, cancel in the jobs panel; distances resume after a restart."""
from __future__ import annotations

import os

import pytest
from PySide6 import QtCore

from tests.app.gui_helpers import Answers, save_shot, wait_for

pytestmark = pytest.mark.gui


def test_process_job_progress_result_failure_cancel(qtbot):
    from app.views.jobs_panel import JobsPanel
    from app.workers import JobManager, ProcessJob
    from laa_core.system import format_eta

    manager = JobManager()
    panel = JobsPanel(manager)
    qtbot.addWidget(panel)
    ok = manager.submit(ProcessJob("ok", "app.job_targets:self_test", kwargs={"steps": 3,
                                                                            "delay_s": 0.05}))
    seen = []
    ok.progress.connect(lambda f, eta, msg: seen.append((f, msg)))
    wait_for(qtbot, lambda: not ok.active, 60, "the process job")
    assert ok.state == "done" and ok.result["steps"] == 3
    assert ok.result["pid"] != os.getpid()                     # it ran in another process
    assert seen and seen[-1][0] == 1.0 and "step 3/3" in seen[-1][1]
    row = panel.row_for(ok)
    assert row.bar.value() == 1000 and row.info.text() == "done" and not row.cancel_button.isEnabled()
    bad = manager.submit(ProcessJob("bad", "app.job_targets:self_test", kwargs={"steps": 1,
                                                                              "delay_s": 0.0,
                                                                              "fail": True}))
    wait_for(qtbot, lambda: not bad.active, 60, "the failing job")
    assert bad.state == "failed" and "asked to fail" in bad.error
    assert "asked to fail" in panel.row_for(bad).info.text()
    slow = manager.submit(ProcessJob("slow", "app.job_targets:self_test", kwargs={"steps": 400,
                                                                                "delay_s": 0.05}))
    wait_for(qtbot, lambda: slow.fraction > 0, 60, "the first progress")
    qtbot.mouseClick(panel.row_for(slow).cancel_button, QtCore.Qt.LeftButton)
    wait_for(qtbot, lambda: not slow.active, 20, "the cancel")
    assert slow.state == "cancelled" and panel.row_for(slow).info.text() == "cancelled"
    assert format_eta(75) == "ETA 1 min 15 s" and format_eta(-1) == ""


def test_distances_cancel_close_and_resume(make_window, tmp_path, qtbot, monkeypatch, artifacts):
    """Distances run in worker processes; quitting mid-job keeps them pending; reopening resumes."""
    from laa_core.cohort.store import Project
    from laa_core.synthetic import make_laa

    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    monkeypatch.setenv("LAA_STUDIO_STANDIN_DELAY", "0.4")
    pr = Project.create(tmp_path / "p")
    for k, fam in enumerate(("windsock", "cactus", "cauliflower", "chicken_wing")):
        pr.add_patient(patient_id=f"P{k}")
        pr.set_mesh(f"P{k}", "laa", make_laa(fam, k, n_verts=200))
    pr.close()
    total = 12
    ask = Answers(True)
    win = make_window(project=tmp_path / "p", ask=ask)
    job = win.start_distances(preset="test", workers=1)
    assert job is not None and win.start_distances(preset="test") is job   # one at a time
    wait_for(qtbot, lambda: job.fraction > 0, 90, "the first pair")
    row = win.jobs_panel.row_for(job)
    assert "pairs" in row.info.text()
    save_shot(win, artifacts, "gui_jobs_running")
    assert win.project.get_setting("gui.pending_jobs")[0]["kind"] == "distances"
    win.close()                                    # the user confirms quitting mid-job
    assert any("still running" in q[1] for q in ask.asked)
    pr = Project.open(tmp_path / "p")
    assert pr.get_setting("gui.pending_jobs")[0]["kind"] == "distances"
    done_before = total - len(pr.missing_pairs(pr.pair_results()[0]["key"])) if pr.pair_results() else 0
    pr.close()
    assert done_before < total
    # reopening offers to resume; yes -> the job runs to the end, computing only what is missing
    ask2 = Answers(True)
    win2 = make_window(project=tmp_path / "p", ask=ask2)
    wait_for(qtbot, lambda: win2.jobs.active("distances"), 10, "the resume offer")
    assert any("Resume" in q[0] for q in ask2.asked)
    job2 = win2.jobs.active("distances")[0]
    wait_for(qtbot, lambda: not job2.active, 120, "the resumed distances")
    assert job2.state == "done", job2.error
    assert job2.result["already"] == done_before and job2.result["pending"] == 0
    assert win2.project.get_setting("gui.pending_jobs") == []
    wait_for(qtbot, lambda: win2.patient_list.topLevelItem(0).text(5) == "✓", 10, "the list")


def test_distances_cancel_in_the_jobs_panel_stops_and_keeps_the_done_pairs(make_window, tmp_path, qtbot,
                                                                          monkeypatch):
    """Cancel in the Jobs dock: the run stops (pairs left undone, no worker still writing), what was
    computed stays, the job is not offered for resume, and the next run computes only the rest."""
    from laa_core.cohort.store import Project
    from laa_core.synthetic import make_laa

    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    monkeypatch.setenv("LAA_STUDIO_STANDIN_DELAY", "0.5")
    pr = Project.create(tmp_path / "p")
    for k, fam in enumerate(("windsock", "cactus", "cauliflower", "chicken_wing")):
        pr.add_patient(patient_id=f"P{k}")
        pr.set_mesh(f"P{k}", "laa", make_laa(fam, k, n_verts=200))
    pr.close()
    win = make_window(project=tmp_path / "p")
    job = win.start_distances(preset="test", workers=1)
    wait_for(qtbot, lambda: job.fraction > 0, 90, "the first pair")
    row = win.jobs_panel.row_for(job)
    qtbot.mouseClick(row.cancel_button, QtCore.Qt.LeftButton)
    wait_for(qtbot, lambda: not job.active, 30, "the cancel")
    assert job.state == "cancelled" and row.info.text() == "cancelled"
    key = win.project.current_key()
    done = len(win.project.pair_results(key))
    assert 1 <= done < 12                                  # it stopped, and kept what it had
    qtbot.wait(1500)                                       # no worker goes on writing afterwards
    assert len(win.project.pair_results(key)) == done and win.project.check() == []
    assert win.project.get_setting("gui.pending_jobs") == []
    again = win.start_distances(preset="test", workers=1)
    wait_for(qtbot, lambda: not again.active, 120, "the second run")
    assert again.state == "done" and again.result["already"] == done
    assert again.result["computed"] == 12 - done and again.result["pending"] == 0


def test_a_cancel_after_the_commit_is_refused_and_the_job_finishes(qtbot):
    """``cancel.commit()`` is the point of no return: before it a cancel stops the work (state
    cancelled), after it the cancel is refused and the job ends done, in a thread and in a process."""
    import threading

    from app.workers import JobManager, ProcessJob, ThreadJob
    from laa_core.errors import Cancelled

    manager = JobManager()
    at_commit, go_on = threading.Event(), threading.Event()

    def work(progress, cancel):
        if not cancel.commit():
            raise Cancelled("stopped before storing")
        at_commit.set()
        assert go_on.wait(10)
        return "stored"

    late = manager.submit(ThreadJob("late cancel", work))
    wait_for(qtbot, at_commit.is_set, 10, "the commit")
    assert late.committed and late.cancel() is False
    go_on.set()
    wait_for(qtbot, lambda: not late.active, 10, "the thread job")
    assert late.state == "done" and late.result == "stored"
    early = ThreadJob("early cancel", work)
    early.cancel()                                 # queued: accepted, so the commit is refused
    manager.submit(early)
    wait_for(qtbot, lambda: not early.active, 10, "the cancelled thread job")
    assert early.state == "cancelled" and not early.committed
    # the same in a worker process: self_test commits at step 2 of 40
    proc = manager.submit(ProcessJob("commit", "app.job_targets:self_test",
                                     kwargs={"steps": 40, "delay_s": 0.05, "commit_at": 2}))
    wait_for(qtbot, lambda: proc.fraction >= 0.1, 60, "the steps after the commit")
    assert proc.cancel() is False
    wait_for(qtbot, lambda: not proc.active, 30, "the process job")
    assert proc.state == "done" and proc.result["steps"] == 40
    before = manager.submit(ProcessJob("no commit yet", "app.job_targets:self_test",
                                       kwargs={"steps": 400, "delay_s": 0.05, "commit_at": 300}))
    wait_for(qtbot, lambda: before.fraction > 0, 60, "the first step")
    assert before.cancel() is True
    wait_for(qtbot, lambda: not before.active, 30, "the cancel")
    assert before.state == "cancelled"


def test_the_jobs_rows_progress_bars_line_up(qtbot, artifacts):
    """Each row's bar started after its job's name and ended before its message, so rows with
    names and messages of different lengths had bars at different x (the dock on the real CT:
    'Segment CT-PATIENT-0001' over 'Accept LAA CT-PATIENT-0001' over 'Ostium preview')."""
    from app.views.jobs_panel import JobsPanel
    from app.workers import JobManager, ThreadJob

    manager = JobManager()
    panel = JobsPanel(manager)
    panel.resize(1300, 200)
    qtbot.addWidget(panel)
    panel.show()
    qtbot.waitExposed(panel)

    def fail(progress, cancel):
        raise ValueError("no left atrium was found in patient CT-PATIENT-0001's scan: the segmentation "
                         "marks only 0.6 mL (400 voxels; a left atrium: about 40-200 mL)")

    jobs = [manager.submit(ThreadJob(name, fn)) for name, fn in (
        ("Ostium preview", lambda progress, cancel: 1),
        ("Segment CT-PATIENT-0001-A-VERY-LONG-PSEUDONYM-FROM-THE-SITE", fail),
        ("Accept LAA CT-PATIENT-0001", lambda progress, cancel: (progress(0.4, "clipping"), 2)[1]))]
    wait_for(qtbot, lambda: not any(j.active for j in jobs), 20, "the jobs")
    qtbot.wait(100)
    rows = [panel.row_for(j) for j in jobs]
    lefts = {r.bar.mapTo(panel, QtCore.QPoint(0, 0)).x() for r in rows}
    widths = {r.bar.width() for r in rows}
    assert len(lefts) == 1 and len(widths) == 1, (lefts, widths)
    assert rows[1].name.is_elided() and "VERY-LONG" in rows[1].name.toolTip()
    assert rows[1].info.is_elided() and "40-200 mL" in rows[1].info.toolTip()
    save_shot(panel, artifacts, "gui_jobs_rows_aligned")
