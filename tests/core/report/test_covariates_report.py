"""The cohort report's clinical covariates pages: only when asked, the table, the tests, the sentence."""
from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest
from PIL import Image

from laa_core.analysis.covariate_stats import project_covariates
from laa_core.cohort import covariates as cov
from laa_core.report import build_cohort_report
from laa_core.report.covariates import fmt_p

from tests.core.report.report_fixtures import build_project


def pdftext(path, layout=True) -> str:
    return subprocess.run(["pdftotext"] + (["-layout"] if layout else []) + [str(path), "-"], check=True,
                          capture_output=True, text=True).stdout


@pytest.fixture(scope="module")
def covariate_project(tmp_path_factory):
    """8 clustered patients (2 per cluster) with known covariates; one age missing."""
    prj = build_project(tmp_path_factory.mktemp("cov") / "cohort", real_shapes=False)
    labels = prj.latest_clustering()["labels"]
    by_cluster: dict = {}
    for pid in sorted(labels):
        by_cluster.setdefault(labels[pid], []).append(pid)
    first = min(by_cluster)
    for c, members in by_cluster.items():
        for k, pid in enumerate(members):
            vals = {"age": 60 + 10 * k + (5 if c == first else 0), "sex": ("female", "male")[k],
                    "prior_stroke_tia": c == first, "cha2ds2_vasc": 2 + k}
            if c == max(by_cluster) and k == 1:
                vals.pop("age")
            cov.set_values(prj, pid, vals)
    yield prj, by_cluster
    prj.close()


def test_covariate_pages_only_when_asked(covariate_project, tmp_path):
    prj, by_cluster = covariate_project
    plain = pdftext(build_cohort_report(prj, tmp_path / "plain.pdf"))
    assert "Clinical covariates" not in plain and "Prior stroke/TIA" not in plain
    out = build_cohort_report(prj, tmp_path / "cov.pdf", covariates=True)
    text = pdftext(out)
    stats = project_covariates(prj)
    first = min(by_cluster)
    for title in ("Clinical covariates", "Shape measurements per cluster", "Tests of association with the cluster",
                  "A p-value is the probability", "not corrected for the number"):
        assert title in text, title
    assert "SYNTHETIC" not in text
    assert "65.0 (62.5–67.5)" in text and "70.0 (67.5–72.5)" in text          # ages 60/70 and 65/75
    flat = re.sub(r"\s+", "", pdftext(out, layout=False))                    # table cells may wrap
    assert "60.0,n=1" in flat and "65.0(60.0–70.0),n=7" in flat     # a cluster missing one age: one value, no range
    assert "60.0(60.0–60.0)" not in flat
    assert "2/2 (100%)" in text and "0/2 (0%)" in text and "2/8 (25%)" in text
    for f in stats["fields"]:
        if f["n_with_data"]:
            assert f"{f['n_with_data']} of 8" in text
    assert "7 of 8" in text                                                   # patients with an age
    p = next(f for f in stats["fields"] if f["name"] == "prior_stroke_tia")["test"]["p"]
    assert fmt_p(p) in text and "No data recorded for: AF type, LAA thrombus or sludge, Anticoagulation" in text
    assert "Not fitted: too few patients" in text
    assert f"Cluster {first} (n = 2)" in text
    prefix = tmp_path / "pg"
    subprocess.run(["pdftoppm", "-png", "-r", "40", "-f", "1", "-l", "99", str(out), str(prefix)], check=True)
    last = sorted(tmp_path.glob("pg-*.png"))[-1]
    assert np.asarray(Image.open(last).convert("L"), dtype=float).var() > 50  # the pages are drawn


def test_synthetic_covariates_are_marked(covariate_project, tmp_path):
    prj, _ = covariate_project
    prj.set_setting(cov.SYNTHETIC_SETTING, {"file": cov.DEMO_FILE})
    try:
        text = pdftext(build_cohort_report(prj, tmp_path / "syn.pdf", covariates=True))
    finally:
        prj.set_setting(cov.SYNTHETIC_SETTING, None)
    assert "SYNTHETIC DATA" in text


def test_cli_report_covariates_option(covariate_project, tmp_path, capsys):
    from laa_core.cli import main

    prj, _ = covariate_project
    out = tmp_path / "cli.pdf"
    assert main(["report", str(prj.root), "--out", str(out), "--covariates"]) == 0
    assert "Tests of association" in pdftext(out)
