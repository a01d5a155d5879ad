"""PDF reports: sections and numbers in the text, pages not blank, thumbnails drawn,
reproducible bytes, privacy, missing-step errors."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
from PIL import Image

from laa_core.report import ReportError, build_cohort_report, build_patient_report
from laa_core.report.cohort import SECTION_TITLES
from laa_core.report.common import f3

from tests.core.report.report_fixtures import build_project


def pdftext(path) -> str:
    return subprocess.run(["pdftotext", "-layout", str(path), "-"], check=True, capture_output=True,
                          text=True).stdout


def pages(path, tmp_path, dpi=50) -> list[np.ndarray]:
    prefix = tmp_path / f"{path.stem}-pg"
    subprocess.run(["pdftoppm", "-png", "-r", str(dpi), str(path), str(prefix)], check=True)
    return [np.asarray(Image.open(p).convert("RGB"), dtype=np.float64)
            for p in sorted(tmp_path.glob(f"{path.stem}-pg-*.png"))]


@pytest.fixture(scope="module")
def cohort_pdf(cohort_project, tmp_path_factory):
    out = tmp_path_factory.mktemp("pdf") / "cohort.pdf"
    return build_cohort_report(cohort_project, out)


def test_cohort_report_text_has_sections_and_numbers(cohort_project, cohort_pdf):
    text = pdftext(cohort_pdf)
    r = cohort_project.latest_clustering()
    for title in SECTION_TITLES[1:] + ("LAA Studio cohort report", "Elastic metric and matching parameters"):
        assert title in text, title
    for c in range(1, r["k"] + 1):
        assert f"Cluster {c}" in text
    km, ag = r["kmeans"], r["agglomerative"]
    for name in ("silhouette", "calinski_harabasz", "davies_bouldin"):
        for part in ("mean", "lo", "hi"):
            assert f3(km[name][part]) in text, (name, part)
        assert f3(ag[name]) in text
    for s in (r["ari"], r["nmi"]):
        assert f3(s["mean"]) in text and f3(s["lo"]) in text
    for v in r["inertia"]:
        assert f3(v) in text
    assert f3(r["stress"]) in text and f3(r["dendrogram"]["cut_height"]) in text
    for pid in r["medoids"].values():
        assert pid in text
    # the stored pair results' parameters and the version are on the title page
    assert "metric.a1" in text and "matching.time_steps" in text and "0.1.0" in text
    # the unmeasured patient shows as such, measured means are there
    assert "not measured" in text and "14.1 (14.0–14.2)" in text
    # pseudonymous IDs only: no names in a cohort report
    assert "Doe" not in text


def test_cohort_report_pages_not_blank_and_thumbnails_drawn(cohort_pdf, tmp_path):
    imgs = pages(cohort_pdf, tmp_path)
    assert len(imgs) >= 5
    for im in imgs:
        assert im.var() > 50
    # page 1 and the cluster pages after it carry coloured shapes: strongly saturated pixels that
    # text never has
    sat = [(im.max(axis=2) - im.min(axis=2) > 80).mean() for im in imgs[:3]]
    assert min(sat) > 0.005


def test_cohort_report_is_reproducible(cohort_project, cohort_pdf, tmp_path):
    again = build_cohort_report(cohort_project, tmp_path / "again.pdf")
    assert again.read_bytes() == cohort_pdf.read_bytes()


def test_patient_report(cohort_project, tmp_path):
    r = cohort_project.latest_clustering()
    pid = "CHI-02"
    out = build_patient_report(cohort_project, pid, tmp_path / "p.pdf", date="2026-01-02")
    text = pdftext(out)
    for title in ("LAA Studio patient report", "Left atrial appendage", "Ostium and LAA measurements",
                  "Cluster assignment", "Position on the cohort map", "Research tool, not a diagnosis"):
        assert title in text
    assert pid in text and "2026-01-02" in text and "Doe" not in text
    assert f"Cluster {r['labels'][pid]}" in text
    assert "14.2" in text and "5.62" in text           # ostium dmin (mm), volume (mL)
    ids = r["ids"]
    _, D, _ = cohort_project.distance_matrix(r["key"])
    for c, m in r["medoids"].items():
        assert f3(D[ids.index(pid), ids.index(m)]) in text
    # the three views are rendered (pixel variance in the view strip of page 1)
    page = pages(out, tmp_path, dpi=60)[0]
    h = page.shape[0]
    strip = page[int(0.28 * h):int(0.5 * h)]
    assert strip.var() > 500 and (strip.max(axis=2) - strip.min(axis=2) > 80).mean() > 0.02
    # identical bytes on a second build
    assert build_patient_report(cohort_project, pid, tmp_path / "q.pdf", date="2026-01-02").read_bytes() \
        == out.read_bytes()


def test_patient_name_only_on_request(cohort_project, tmp_path):
    text = pdftext(build_patient_report(cohort_project, "WIN-01", tmp_path / "n.pdf", include_name=True))
    assert "Doe^windsock0" in text
    cohort_project_no_name = cohort_project.add_patient("NONAME-1")
    try:
        with pytest.raises(ReportError, match="no LAA mesh"):
            build_patient_report(cohort_project, cohort_project_no_name, tmp_path / "x.pdf", include_name=True)
    finally:
        cohort_project.remove_patient(cohort_project_no_name)


def test_missing_steps_are_named(tmp_path):
    prj = build_project(tmp_path / "nodist", n_per_family=1, distances=False, real_shapes=False)
    with pytest.raises(ReportError, match="laa-studio distances"):
        build_cohort_report(prj, tmp_path / "a.pdf")
    prj2 = build_project(tmp_path / "nocluster", n_per_family=1, cluster=False, real_shapes=False)
    with pytest.raises(ReportError, match="laa-studio cluster"):
        build_cohort_report(prj2, tmp_path / "b.pdf")
    with pytest.raises(ReportError, match="laa-studio cluster"):
        build_patient_report(prj2, prj2.laa_ids()[0], tmp_path / "c.pdf")
    with pytest.raises(ReportError, match="no patient"):
        build_patient_report(prj2, "NOPE", tmp_path / "d.pdf")
