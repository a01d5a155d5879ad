"""Clinical covariates in the GUI: edit them in the Patient tab, the Covariates page, colour the map."""
from __future__ import annotations

import pytest

from tests.app.gui_helpers import assert_view_renders, hue_fraction, save_shot, wait_for
from laa_core.cohort import covariates as cov

pytestmark = pytest.mark.gui


def test_patient_tab_edits_covariates(make_window, cohort_dir, artifacts, qtbot):
    win = make_window(project=cohort_dir)
    pid = win.patient_ids()[0]
    win.select_patient(pid)
    win.show_tab("Patient")
    ed = win.panels["Patient"].editor
    wait_for(qtbot, lambda: ed.isVisible() and ed.inputs, 10, "the covariate form")
    ed.inputs["age"].setText("71")
    ed.inputs["sex"].setCurrentText("female")
    ed.inputs["af_type"].setCurrentText("persistent")
    ed.inputs["cha2ds2_vasc"].setText("4")
    ed.inputs["prior_stroke_tia"].setCurrentText("yes")
    ed.save_button.click()
    assert cov.get_values(win.project, pid) == {"age": 71.0, "sex": "female", "af_type": "persistent",
                                                "cha2ds2_vasc": 4.0, "prior_stroke_tia": True}
    save_shot(win, artifacts, "gui_patient_covariates")
    ed.inputs["age"].setText("200")                          # out of range: a message, nothing stored
    ed.inputs["cha2ds2_vasc"].setText("5")
    ed.save_button.click()
    assert "out of range" in win.last_error and "200" not in win.last_error
    assert cov.get_values(win.project, pid)["cha2ds2_vasc"] == 4.0
    ed.revert_button.click()
    assert ed.inputs["age"].text() == "71" and ed.inputs["cha2ds2_vasc"].text() == "4"
    ed.inputs["sex"].setCurrentText("not recorded")         # clearing a field
    ed.save_button.click()
    assert "sex" not in cov.get_values(win.project, pid)
    other = win.patient_ids()[1]
    win.select_patient(other)                               # another patient: an empty form
    wait_for(qtbot, lambda: ed.patient_id == other, 10, "the other patient")
    assert ed.inputs["age"].text() == "" and ed.inputs["prior_stroke_tia"].currentText() == "not recorded"


def test_covariates_page_and_colour_by(make_window, cohort_dir, artifacts, qtbot, tmp_path):
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    labels = panel.labels()
    first = min(labels.values())
    ids = sorted(labels)
    # stroke in every patient of the first cluster, in none of the others; one patient without data
    lines = ["patient_id,age,prior_stroke_tia,cha2ds2_vasc"]
    lines += [f"{pid},{60 + i},{'yes' if labels[pid] == first else 'no'},{i % 5}" for i, pid in enumerate(ids[1:])]
    csv = tmp_path / "cov.csv"
    csv.write_text("\n".join(lines) + "\n")
    tools = panel.covariates
    panel.plot_tabs.setCurrentWidget(tools.page)
    assert tools.import_csv(csv)
    wait_for(qtbot, lambda: tools.stats is not None and tools.tests.rowCount() > 0, 20, "the covariates page")
    rows = {tools.tests.item(r, 0).text(): r for r in range(tools.tests.rowCount())}
    r = rows["Prior stroke/TIA"]
    assert tools.tests.item(r, 4).text() == f"{len(ids) - 1} of {len(ids)}"
    stroke = next(f for f in tools.stats["fields"] if f["name"] == "prior_stroke_tia")
    assert stroke["test"]["p"] < 0.05                        # the planted association is found
    assert tools.tests.item(r, 2).text() == ("< 0.001" if stroke["test"]["p"] < 0.001
                                             else f"{stroke['test']['p']:.3f}")
    heads = [tools.summary.horizontalHeaderItem(c).text() for c in range(tools.summary.columnCount())]
    assert heads[1].startswith(f"Cluster {first} (n = ")
    first_row = [tools.summary.item(0, c).text() for c in range(tools.summary.columnCount())]
    assert first_row[0] == "Age (years)"
    save_shot(win, artifacts, "gui_covariates_panel")
    # colour the map by prior stroke/TIA: red = yes, blue = no, grey = not recorded
    tools.colour_box.select("prior_stroke_tia")
    from tests.app.gui_helpers import rgb

    expect = {pid: cov_colour for pid, cov_colour in (
        (p, "#d62728" if labels[p] == first else "#6baed6") for p in ids[1:])}
    expect[ids[0]] = "#cfcfcf"
    for pid, colour in expect.items():
        assert tuple(panel.actors[pid].GetProperty().GetColor()) == pytest.approx(tuple(rgb(colour)), abs=1e-3)
    panel.plot_tabs.setCurrentIndex(0)
    ax = panel.figs["MDS map"].axes[0]                      # the 2-D map is coloured the same way
    assert {t.get_text() for t in ax.get_legend().get_texts()} == {"yes", "no", "not recorded"}
    dots = ax.collections[0]
    order = list(panel.result["mds"])
    for j, pid in enumerate(order):
        assert tuple(dots.get_facecolors()[j][:3]) == pytest.approx(tuple(rgb(expect[pid])), abs=1e-3)
    img = assert_view_renders(panel.viewer, "cohort map by stroke", {
        pid: (panel.actors[pid], colour) for pid, colour in expect.items() if colour != "#cfcfcf"})
    assert hue_fraction(img, "#d62728") > 0.002 and hue_fraction(img, "#6baed6") > 0.002
    save_shot(win, artifacts, "gui_cohort_map_by_stroke")
    tools.colour_box.select("age")                           # numbers: viridis
    assert tuple(panel.actors[ids[1]].GetProperty().GetColor()) != tuple(panel.actors[ids[-1]].GetProperty().GetColor())
    tools.colour_box.select(None)                            # back to the clusters
    from app.views.viewer3d import cluster_colour

    legend = {t.get_text() for t in panel.figs["MDS map"].axes[0].get_legend().get_texts()}
    assert legend == {f"cluster {c}" for c in set(labels.values())}

    assert tuple(panel.actors[ids[0]].GetProperty().GetColor()) == pytest.approx(
        tuple(rgb(cluster_colour(labels[ids[0]] - 1))), abs=1e-3)
    # a user-defined field: added on the page, then in the Patient tab's form
    assert tools.add_field("lvef:number:10-80")
    assert not tools.add_field("lvef:yesno") and "already exists" in win.last_error
    win.select_patient(ids[0])
    win.show_tab("Patient")
    ed = win.panels["Patient"].editor
    wait_for(qtbot, lambda: "lvef" in ed.inputs, 10, "the new field in the form")
    ed.inputs["lvef"].setText("55")
    ed.save_button.click()
    assert cov.get_values(win.project, ids[0]) == {"lvef": 55.0}
    # a bad file: one line, nothing imported
    bad = tmp_path / "bad.csv"
    bad.write_text(f"patient_id,age\n{ids[0]},70\nNOBODY,50\n")
    assert not tools.import_csv(bad)
    assert "row 3" in win.last_error and "nothing was imported" in win.last_error
    assert "age" not in cov.get_values(win.project, ids[0])
    bad.write_text(f"patient_id,bmi\n{ids[0]},25\n")
    assert not tools.import_csv(bad) and "Add field" in win.last_error


def test_cohort_report_asks_before_adding_covariates(make_window, cohort_dir, tmp_path):
    import subprocess

    from tests.app.gui_helpers import Answers

    ask = Answers(False)
    win = make_window(project=cohort_dir, ask=ask)
    assert win.export_cohort_report(tmp_path / "none.pdf")
    assert ask.asked == []                                   # no covariates: nothing to ask
    cov.set_values(win.project, win.patient_ids()[0], {"prior_stroke_tia": True})
    assert win.export_cohort_report(tmp_path / "no.pdf")
    assert len(ask.asked) == 1 and "sensitive" in ask.asked[0][1]
    ask.answer = True
    assert win.export_cohort_report(tmp_path / "yes.pdf")
    texts = {name: subprocess.run(["pdftotext", str(tmp_path / name), "-"], capture_output=True, text=True,
                                  check=True).stdout for name in ("no.pdf", "yes.pdf")}
    assert "Clinical covariates" not in texts["no.pdf"] and "Clinical covariates" in texts["yes.pdf"]
