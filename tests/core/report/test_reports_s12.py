"""Report leftovers of session 11, fixed in session 12: the elastic distance's missing unit, the
project's full path on the covariates page, and the "only possible K" prose stored by the analysis
(the report rewrote it; the GUI printed it raw)."""
from __future__ import annotations

import numpy as np
import pytest

from tests.core.report.report_fixtures import KEY, PARAMS, build_project
from tests.core.report.test_reports_heldout import pdftext


def _three_patients_mostly_poor(root):
    """Three patients (so K = 2 is the only K possible), 5 of their 6 directed pairs poor fits."""
    p = build_project(root, n_per_family=1, real_shapes=False, cluster=False)
    p.remove_patient(p.laa_ids()[-1])
    rows = [r for r in p.pair_results(KEY) if r["source"] != r["target"]]
    for j, row in enumerate(rows[:5]):
        bad = {**PARAMS, "fit": {"mean_mm": 1.0 + j, "p95_mm": 9.0}, "target_diameter_mm": 40.0}
        p.save_pair(row["source"], row["target"], KEY, {"distance": row["distance"], "params": bad, "seconds": 1.0})
    return p


def test_the_analysis_stores_how_k_was_chosen_as_a_token_and_its_reason_apart():
    """A 3-patient cohort: k_method was the sentence 'only possible K (3 patients, 3 distinct
    shapes)', which the report had to rewrite and the GUI printed as it was."""
    from laa_core.analysis import analyse
    from laa_core.analysis.choose_k import NO_RULE, k_method_label, k_method_of

    rng = np.random.default_rng(0)
    X = rng.normal(size=(3, 2))
    D = np.sqrt(((X[:, None] - X[None]) ** 2).sum(-1))
    r = analyse(D, ["A", "B", "C"], n_runs=5)
    assert r["k"] == 2 and r["k_method"] == NO_RULE == "no rule"
    assert r["k_note"] == "3 patients, 3 distinct shapes"
    assert k_method_label(r) == "no rule: the only K possible with 3 patients, 3 distinct shapes"
    # runs stored before session 12 are read the same way
    old = {"k": 2, "k_method": "only possible K (3 patients, 3 distinct shapes)"}
    assert k_method_of(old) == (NO_RULE, "3 patients, 3 distinct shapes")
    assert k_method_label(old) == k_method_label(r)
    big = analyse(np.abs(np.subtract.outer(np.arange(8.0), np.arange(8.0))) + 0.0, list("ABCDEFGH"), n_runs=5)
    assert big["k_method"] != NO_RULE and big["k_note"] == ""


@pytest.fixture(scope="module")
def poor3(tmp_path_factory):
    from laa_core.analysis import analyse

    root = tmp_path_factory.mktemp("s12-home-jdoe") / "cohort"
    p = _three_patients_mostly_poor(root)
    ids, D, _ = p.distance_matrix(KEY)
    r = analyse(D, ids, n_runs=10)
    r["key"] = KEY
    p.save_clustering(r)
    return p, r, root


def test_reports_say_what_the_elastic_distance_is(poor3, tmp_path):
    """The distance was printed with no unit and no word on what it is (it mixes mm-based terms)."""
    from laa_core.report import build_cohort_report, build_patient_report
    from laa_core.report.common import DISTANCE_NOTE

    p, r, _ = poor3
    note = " ".join(DISTANCE_NOTE.split())
    assert "no physical unit" in note and "only within one elastic preset and distance key" in note
    cohort = pdftext(build_cohort_report(p, tmp_path / "c.pdf", result=r))
    assert note in cohort                 # beside the distance matrices
    appendix = cohort[cohort.rindex("Appendix: elastic"):]
    assert "The elastic distance has no physical unit" in appendix and "never across presets" in appendix
    patient = pdftext(build_patient_report(p, r["ids"][0], tmp_path / "p.pdf", result=r))
    assert note in patient


def test_the_covariates_hint_does_not_print_the_projects_path(poor3, tmp_path):
    """'import them with laa-studio covariates /home/jdoe/.../cohort --import FILE.csv': the project's
    full path (which may name a user or a patient) was printed in the PDF."""
    from laa_core.report import build_cohort_report

    p, r, root = poor3
    text = pdftext(build_cohort_report(p, tmp_path / "c.pdf", result=r, covariates=True))
    assert "No covariate is recorded" in text
    assert "laa-studio covariates PROJECT --import FILE.csv (PROJECT: this project's folder)" in text
    assert str(root) not in text and "s12-home-jdoe" not in text


def test_the_gui_and_the_report_give_the_same_warnings(poor3, tmp_path):
    """cohort_warnings (what the GUI's Cohort view shows) says what page 1 of the report says."""
    from laa_core.report import build_cohort_report
    from laa_core.report.data import cohort_warnings

    p, r, _ = poor3
    page1 = pdftext(build_cohort_report(p, tmp_path / "c.pdf", result=r), 1, 1)
    said = cohort_warnings(p, r)
    assert said[0].startswith("Most distances are unreliable: 5 of 6 directed pairs fit poorly")
    assert "Most distances are unreliable: 5 of 6 directed pairs fit poorly" in page1
    assert any(w.startswith("Small cohort: 3 patients") for w in said) and "Small cohort: 3 patients" in page1
    assert said[-1].startswith("K = 2 was chosen by no rule: it is the only K a clustering allows here "
                               "(3 patients, 3 distinct shapes;")
    assert "K = 2, chosen by no rule: the only K a clustering allows here (3 patients, 3 distinct shapes;" in page1
    assert "only possible" not in page1
