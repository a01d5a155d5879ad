"""Reports read on a cohort the project was not tuned on (session 11): page 1 gives the
silhouette it explains and the distances used, the appendix the fit quality and the poor-fit
pairs, the patient report a stability verdict consistent with the warnings."""
from __future__ import annotations

import subprocess

import pytest

from laa_core.report import build_cohort_report, build_patient_report
from laa_core.report.common import f3

from tests.core.report.report_fixtures import KEY, PARAMS, build_project


def pdftext(path, first=None, last=None) -> str:
    cmd = ["pdftotext", "-layout"] + (["-f", str(first), "-l", str(last)] if first else []) + [str(path), "-"]
    return " ".join(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.split())


@pytest.fixture(scope="module")
def prj(tmp_path_factory):
    p = build_project(tmp_path_factory.mktemp("heldout") / "prj", real_shapes=False)
    ids = p.laa_ids()
    row = [r for r in p.pair_results(KEY) if r["source"] == ids[0] and r["target"] == ids[1]][0]
    bad = {**PARAMS, "fit": {"mean_mm": 2.5, "p95_mm": 6.0}, "target_diameter_mm": 40.0}
    p.save_pair(ids[0], ids[1], KEY, {"distance": row["distance"], "params": bad, "seconds": 1.0})
    return p


def test_cohort_page_one_gives_the_silhouette_and_the_distances_used(prj, tmp_path):
    r = prj.latest_clustering()
    page1 = pdftext(build_cohort_report(prj, tmp_path / "c.pdf"), 1, 1)
    sil = r["kmeans"]["silhouette"]
    assert f"Silhouette {f3(sil['median'])} (median of" in page1
    assert f"95 % of runs {f3(sil['lo'])} to {f3(sil['hi'])}" in page1
    assert f"elastic preset 'test' (key {KEY})" in page1
    assert "1 poor fit (listed in the appendix)" in page1


def test_cohort_appendix_lists_the_poor_fit_pairs(prj, tmp_path):
    ids = prj.laa_ids()
    text = pdftext(build_cohort_report(prj, tmp_path / "c.pdf"))
    appendix = text[text.index("Appendix: elastic metric"):]
    assert "Fit quality" in appendix and "1 of 56 directed pairs fit poorly" in appendix
    assert f"{ids[0]} {ids[1]} endpoint 2.50 mm from the target" in appendix
    assert "Elastic preset test" in appendix


@pytest.fixture(scope="module")
def prj12(tmp_path_factory):
    """12 cheap LAAs (3 per family): enough patients for the report to print stabilities."""
    return build_project(tmp_path_factory.mktemp("heldout12") / "prj", n_per_family=3, real_shapes=False)


def test_patient_stability_is_said_consistently_with_the_warning(prj12, tmp_path):
    """HX-007 of the held-out cohort: stability 0.596 printed as '0.60' beside a warning listing
    it as 'below 0.6', with no verdict; now 3 decimals and the verdict of the thresholds."""
    from laa_core.analysis.stability import reliability, stability
    from laa_core.report.data import cohort_matrix

    r = prj12.latest_clustering()
    pid = r["ids"][0]
    st = stability(cohort_matrix(prj12, r), r, n_boot=10, seed=0)
    r["stability"] = {**st, "patient": {**st["patient"], pid: 0.5964}}
    assert reliability(r, r["stability"])["confident"], "fixture must allow per-patient numbers"
    text = pdftext(build_patient_report(prj12, pid, tmp_path / "p.pdf", result=r))
    assert "cluster-mates in 0.596 of bootstrap resamples" in text and "0.60 of" not in text
    assert "Below 0.6: this patient's cluster is not to be relied on" in text


def test_patient_report_says_when_the_laa_is_nearer_another_typical_shape():
    from laa_core.report.patient import nearer_medoid_note, stability_verdict

    asg = {"cluster": 3, "medoid_distances": {"1": 12.821, "2": 33.882, "3": 13.657}}
    note = nearer_medoid_note(asg)
    assert "nearer the typical shape of Cluster 1 (12.821) than that of its own Cluster 3 (13.657)" in note
    assert nearer_medoid_note({"cluster": 1, "medoid_distances": {"1": 2.0, "2": 5.0}}) is None
    assert "Above 0.85" in stability_verdict(0.9) and "worth noting" in stability_verdict(0.7)


def test_small_cohort_prints_no_stability_numbers_and_no_empty_test_table(tmp_path):
    """3 patients, no covariate: page 1 says stabilities are not shown as numbers, the quality page
    printed 'Bootstrap Jaccard 1.000'; the covariates page printed an empty tests table."""
    from laa_core.analysis.stability import stability
    from laa_core.report.data import cohort_matrix

    p = build_project(tmp_path / "three", n_per_family=1, real_shapes=False, cluster=False)
    from laa_core.analysis import analyse

    ids, D, _ = p.distance_matrix(KEY)
    r = analyse(D, ids, k=2, n_runs=10)
    r["key"] = KEY
    r["stability"] = stability(cohort_matrix(p, r), r, n_boot=10, seed=0)
    assert r["stability"]["bootstrap"]["clusters"]
    text = pdftext(build_cohort_report(p, tmp_path / "c.pdf", result=r, covariates=True))
    assert "they are not shown as numbers" in text
    quality = text[text.index("Stability of the K-means clusters"):text.index("Clinical covariates")]
    assert "not reliable" in quality and "1.000" not in quality
    assert "No test: no clinical covariate is recorded for the clustered patients." in text
    assert "Patients with data Note" not in text


def test_patient_report_names_the_distances_and_its_poor_fits(prj, tmp_path):
    ids = prj.laa_ids()
    text = pdftext(build_patient_report(prj, ids[0], tmp_path / "p0.pdf"))
    assert "Distances" in text and f"elastic preset 'test', key {KEY}; 1 of this patient's pairs fit poorly" in text
    assert f"{ids[0]} → {ids[1]}" in text
    other = pdftext(build_patient_report(prj, ids[5], tmp_path / "p5.pdf"))
    assert "no poor fit in this patient's pairs" in other


def test_page_one_does_not_spill_onto_a_nearly_empty_page(cohort_project, tmp_path):
    """K = 4 with warnings: the research note went alone onto page 2 (a blank page)."""
    out = build_cohort_report(cohort_project, tmp_path / "c.pdf")
    assert "Research tool, not a diagnosis" in pdftext(out, 1, 1)
    assert pdftext(out, 2, 2).startswith("Cluster 1")


def test_dendrogram_says_whose_clusters_colour_the_leaves():
    """Held-out cohort: leaves in K-means colours under a cut giving other (agglomerative) clusters
    (ARI 0.588), captioned only 'coloured by cluster'."""
    from laa_core.report.cohort import _leaf_colour_text

    km = _leaf_colour_text({"method": "kmeans", "ari": {"median": 0.588, "mean": 0.627}})
    assert "the K-means ones" in km and "ARI K-means vs agglomerative 0.588" in km
    assert "agglomerative ones (the cut)" in _leaf_colour_text({"method": "agglomerative"})
