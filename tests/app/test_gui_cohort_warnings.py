"""The Cohort view warns as the cohort report does: most distances unreliable, a small cohort, a K no
rule chose. It showed none of them, printed the analysis' "only possible K (...)" prose raw, and its
long info line widened the window."""
from __future__ import annotations

import html

import pytest

from tests.app.gui_helpers import save_shot, wait_for

pytestmark = pytest.mark.gui


def test_cohort_view_shows_the_reports_warnings(make_window, tmp_path, artifacts, qtbot):
    from laa_core.analysis import analyse
    from laa_core.report.data import cohort_warnings

    from tests.core.report.report_fixtures import KEY
    from tests.core.report.test_reports_s12 import _three_patients_mostly_poor

    p = _three_patients_mostly_poor(tmp_path / "poor3")
    ids, D, _ = p.distance_matrix(KEY)
    r = analyse(D, ids, n_runs=10)
    r["key"] = KEY
    p.save_clustering(r)
    p.close()
    win = make_window(project=tmp_path / "poor3")
    width = win.width()
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 60, "the clustering")
    qtbot.wait(100)
    assert panel.warn.isVisible()
    shown = panel.warn.text()
    assert "Most distances are unreliable: 5 of 6 directed pairs fit poorly" in shown
    assert "Small cohort: 3 patients" in shown
    assert "K = 2 was chosen by no rule: it is the only K a clustering allows here" in shown
    for w in cohort_warnings(win.project, panel.result):     # the report's words, all of them
        assert html.escape(w) in shown
    assert "only possible K" not in panel.info.text()
    assert "(no rule: the only K possible with 3 patients, 3 distinct shapes)" in panel.info.text()
    assert win.width() == width, "the Cohort tab's info line widened the window"
    save_shot(win, artifacts, "gui_cohort_warnings")
