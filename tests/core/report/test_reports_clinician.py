"""Reports a clinician reads (issue 15): page 1, the model named, export date, warnings, the
interval format, model-type wording, provenance, the ostium plane on the atrium and CT, and the
nearest conventional morphology."""
from __future__ import annotations

import subprocess
from datetime import datetime, timezone

import numpy as np
import pytest

from laa_core.analysis import use_method
from laa_core.analysis.clustering import summary
from laa_core.analysis.references import compute_references
from laa_core.report import build_cohort_report, build_patient_report
from laa_core.report.common import interval

from tests.core.report.report_fixtures import build_project, fake_match


def pdftext(path, first=None, last=None) -> str:
    cmd = ["pdftotext", "-layout"] + (["-f", str(first), "-l", str(last)] if first else []) + [str(path), "-"]
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def test_interval_never_prints_a_mean_outside_its_interval():
    s = summary([0.598] * 98 + [0.4, 0.41])
    assert s["lo"] == pytest.approx(0.598) and s["mean"] < s["lo"]
    text = interval(s)
    assert text.startswith("0.598 (0.598 to 0.598)") and "mean 0.594" in text
    old = {"mean": 0.594, "lo": 0.598, "hi": 0.598}          # a stored run without a median
    assert interval(old) == "mean 0.594; 95% of runs 0.598 to 0.598"


@pytest.fixture(scope="module")
def prj(tmp_path_factory):
    p = build_project(tmp_path_factory.mktemp("clin") / "prj", real_shapes=False)
    compute_references(p, match_fn=fake_match)
    return p


def test_cohort_page_one_is_for_a_clinician(prj, tmp_path):
    out = build_cohort_report(prj, tmp_path / "c.pdf")
    page1 = pdftext(out, 1, 1)
    r = prj.latest_clustering()
    today = datetime.now(timezone.utc).date().isoformat()
    assert f"exported {today}" in page1
    assert f"the saved cohort model, run {r['run_id']}" in page1
    assert "Warnings." in page1 and "Small cohort: 8 patients" in page1
    assert "How to read the numbers" in page1 and "Silhouette" in page1
    for pid in r["medoids"].values():                       # the clusters' typical shapes, named
        assert pid in page1
    assert "Nearest conventional" in page1 and "not computed" not in page1
    assert "metric.a1" not in page1                          # solver parameters: appendix only
    text = pdftext(out)
    assert "Appendix: elastic metric and matching parameters" in text and "metric.a1" in text
    assert "Bend of the main axis" in text and "Lobes" in text


def test_reports_name_the_model_on_screen_and_its_type(prj, tmp_path):
    _, D, _ = prj.distance_matrix(prj.latest_clustering()["key"])
    shown = use_method(dict(prj.latest_clustering()), D, "agglomerative")
    out = build_cohort_report(prj, tmp_path / "s.pdf", result=shown, date="2030-05-06")
    page1 = pdftext(out, 1, 1)
    assert "the clustering shown on screen, not saved" in page1 and "agglomerative" in page1
    assert "exported 2030-05-06" in page1
    p = build_patient_report(prj, "CHI-01", tmp_path / "p.pdf", result=shown)
    text = pdftext(p)
    assert "its agglomerative (average linkage) cluster" in text and "K-means cluster" not in text
    assert "No confidence is given" in text and "Small cohort" in text     # 8 patients: no number
    assert "Nearest conventional morphology:" in text and "not a diagnosis" in text


def test_reports_use_the_labels_of_the_method_they_name(prj, tmp_path):
    """A clustering on screen names its method but keeps the K-means labels (the GUI's dict): the
    reports use the agglomerative labels and medoids all the same."""
    r = dict(prj.latest_clustering())
    r.pop("run_id", None)
    ids = list(r["ids"])
    _, D, _ = prj.distance_matrix(r["key"])
    agg = dict(r["agglomerative"]["labels"])
    moved = next(i for i in ids if i not in r["medoids"].values())   # one patient joins another cluster
    agg[moved] = next(c for c in sorted(set(agg.values())) if c != agg[moved])
    r["agglomerative"] = {**r["agglomerative"], "labels": agg}
    raw = dict(r, method="agglomerative")
    applied = use_method(r, D, "agglomerative")
    assert use_method(applied, D, "agglomerative")["labels"] == agg       # applying it twice changes nothing
    texts = [pdftext(build_cohort_report(prj, tmp_path / f"{n}.pdf", result=res, date="2030-01-01"), 1, 1)
             for n, res in (("raw", raw), ("applied", applied), ("km", r))]
    assert texts[0] == texts[1] != texts[2]
    p_raw = pdftext(build_patient_report(prj, moved, tmp_path / "p1.pdf", result=raw, date="2030-01-01"))
    p_app = pdftext(build_patient_report(prj, moved, tmp_path / "p2.pdf", result=applied, date="2030-01-01"))
    assert p_raw == p_app and f"Cluster {agg[moved]}" in p_raw


def test_patient_report_shows_provenance_plane_on_atrium_and_ct(prj, tmp_path):
    import pyvista as pv
    import SimpleITK as sitk
    from PIL import Image

    from laa_core.io.mesh import TriMesh

    pid = "WIN-02"
    laa = prj.get_mesh(pid, "laa")
    lo = laa.verts.min(axis=0)
    origin = np.array([laa.verts[:, 0].mean(), laa.verts[:, 1].mean(), lo[2]])
    atrium = TriMesh.from_pyvista(pv.Sphere(radius=25, center=tuple(origin - [0, 0, 24])).triangulate())
    arr = np.full((60, 80, 80), -100, dtype=np.int16)
    zz, yy, xx = np.mgrid[:60, :80, :80]
    arr[(xx - 40) ** 2 + (yy - 40) ** 2 < 15 ** 2] = 400              # a bright blood-pool column
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((1.0, 1.0, 1.0))
    img.SetOrigin(tuple(origin - [40, 40, 30]))
    mask = sitk.GetImageFromArray((arr > 0).astype(np.uint8))
    prj.set_mesh(pid, "atrium", atrium)
    prj.set_plane(pid, origin, (0, 0, 1), source="user")
    prj.set_scan(pid, img)
    prj.set_mask(pid, "model", mask)
    prj.set_mask(pid, "user", mask)
    out = build_patient_report(prj, pid, tmp_path / "w.pdf", date="2026-01-02")
    text = pdftext(out)
    assert "CNN segmentation, edited by hand" in text and "placed or moved by hand" in text
    assert "Ostium plane" in text and "CT through the plane" in text
    subprocess.run(["pdftoppm", "-png", "-r", "60", str(out), str(tmp_path / "w")], check=True)
    pages = [np.asarray(Image.open(p).convert("RGB"), dtype=float) for p in sorted(tmp_path.glob("w-*.png"))]
    blue = max(((pg[..., 2] - pg[..., 0] > 40) & (pg[..., 2] > 150)).mean() for pg in pages)
    assert blue > 0.001                                       # the plane disc / plane line is drawn
    grey = max(((np.ptp(pg, axis=2) < 8) & (pg[..., 0] > 150) & (pg[..., 0] < 235)).mean() for pg in pages)
    assert grey > 0.005                                       # the CT window shows the bright column


def test_map_with_ids_writes_them():
    import io

    from PIL import Image

    from laa_core.report import figures

    pos = {f"P{i}": [float(i), float(i % 3)] for i in range(8)}
    labels = {p: 1 + i % 2 for i, p in enumerate(pos)}

    def dark(png):
        a = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
        return (a < 90).mean()

    assert dark(figures.mds_map(pos, labels, show_ids=True)) > dark(figures.mds_map(pos, labels)) + 1e-4
