"""Report leftovers of the session-11 review (second pass): the map's ID labels, one-member
clusters, K = 1, a cohort of poor fits, the hint on a read-only project."""
from __future__ import annotations

import numpy as np

from laa_core.report import figures


def test_map_id_labels_do_not_overlap_in_a_dense_centre(monkeypatch):
    """Held-out cohort page 1: HX-021/013/014 and HX-001/022 were written over each other."""
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.normal(scale=2.0, size=(16, 2)), rng.normal(loc=(25, 10), scale=8.0, size=(6, 2))])
    pos = {f"HX-{j + 1:03d}": p for j, p in enumerate(pts)}
    labels = {i: 1 + j % 3 for j, i in enumerate(pos)}
    seen = {}
    monkeypatch.setattr(figures, "_png", lambda fig: seen.setdefault("fig", fig) and b"")
    figures.mds_map(pos, labels, show_ids=True, size=(7.0, 3.9))
    fig = seen["fig"]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    r = FigureCanvasAgg(fig).get_renderer()
    fig.draw(r)
    boxes = [Text.get_window_extent(t, r) for t in fig.axes[0].texts if t.get_text() in pos]
    assert len(boxes) == len(pos)
    hits = [(a, b) for k, a in enumerate(boxes) for b in boxes[k + 1:] if a.overlaps(b)]
    assert not hits, f"{len(hits)} overlapping ID labels"


def test_a_one_member_cluster_is_said_plainly(tmp_path):
    """A cluster of one patient printed '6.3 (6.3–6.3)' ranges and its medoid as 'the member with
    the smallest sum of elastic distances to the others' (there are none)."""
    import re

    from laa_core.analysis import analyse
    from laa_core.report import build_cohort_report
    from laa_core.report.covariates import _number_cell

    from tests.core.report.report_fixtures import KEY, build_project
    from tests.core.report.test_reports_heldout import pdftext

    p = build_project(tmp_path / "four", n_per_family=1, real_shapes=False, cluster=False)
    ids, D, _ = p.distance_matrix(KEY)
    r = analyse(D, ids, k=len(ids) - 1, n_runs=10)
    r["key"] = KEY
    labs = list(r["labels"].values()) if isinstance(r["labels"], dict) else list(r["labels"])
    single = [c for c in set(labs) if labs.count(c) == 1]
    assert single, "fixture must give a one-member cluster"
    text = pdftext(build_cohort_report(p, tmp_path / "c.pdf", result=r))
    c = single[0]
    section = text[text.index(f"Cluster {c} 1 of {len(ids)} patients"):]
    section = section[:section.index("Cluster ", 10)]
    assert not re.search(r"(\d+(?:\.\d+)?) \(\1–\1\)", section), section
    assert "mean (min–max)" not in section and "Measurements and shape descriptors of" in section
    assert "which is therefore its typical shape (medoid)" in section[:300]
    assert "smallest sum" not in section[:300]
    assert _number_cell({"n": 1, "median": 5.0, "q1": 5.0, "q3": 5.0}, 1) == "5.0"


def test_k_forced_by_a_tiny_cohort_is_not_called_the_only_possible_k_beside_a_k_of_one():
    """3-patient held-out cohort: 'K = 2 (only possible K (3 patients, 3 distinct shapes)). K by
    each rule: knee n/a, paper's elbow n/a, silhouette 2, gap statistic 1' (only possible, yet 1)."""
    from laa_core.report.cohort import _k_text

    r = {"k": 2, "k_method": "only possible K (3 patients, 3 distinct shapes)",
         "k_rules": {"choices": {"knee": None, "elbow": None, "silhouette": 2, "gap": 1}}}
    text = _k_text(r)
    assert "only possible" not in text
    assert "K = 2, chosen by no rule: the only K a clustering allows here (3 patients, 3 distinct shapes" in text
    assert "gap statistic 1 (no clear cluster structure)" in text and "silhouette 2," in text


def test_most_pairs_poor_is_said_on_page_one_and_the_list_is_worst_first(tmp_path):
    """3-patient held-out cohort, stand-in matcher: 6 poor fits of 6 pairs said only as '6 poor fits
    (listed in the appendix)', listed in storage order."""
    from laa_core.analysis import analyse
    from laa_core.report import build_cohort_report

    from tests.core.report.report_fixtures import KEY, PARAMS, build_project
    from tests.core.report.test_reports_heldout import pdftext

    p = build_project(tmp_path / "poor", n_per_family=1, real_shapes=False, cluster=False)
    rows = [r for r in p.pair_results(KEY) if r["source"] != r["target"]]
    for j, row in enumerate(rows):          # the last stored pair is the worst
        bad = {**PARAMS, "fit": {"mean_mm": 1.0 + j, "p95_mm": 9.0}, "target_diameter_mm": 40.0}
        p.save_pair(row["source"], row["target"], KEY, {"distance": row["distance"], "params": bad, "seconds": 1.0})
    ids, D, _ = p.distance_matrix(KEY)
    r = analyse(D, ids, k=2, n_runs=10)
    r["key"] = KEY
    out = build_cohort_report(p, tmp_path / "c.pdf", result=r)
    n = len(rows)
    assert f"Most distances are unreliable: {n} of {n} directed pairs fit poorly" in pdftext(out, 1, 1)
    appendix = pdftext(out)
    appendix = appendix[appendix.index("Fit quality"):]
    worst, best = rows[-1], rows[0]
    assert appendix.index(f"{worst['source']} {worst['target']} endpoint {n:.2f} mm") < \
        appendix.index(f"{best['source']} {best['target']} endpoint 1.00 mm")


def test_report_hint_on_a_read_only_project_says_to_copy_it_first(tmp_path, monkeypatch):
    """A read-only project without clustering: the hint said 'run `laa-studio distances DIR`',
    which is then refused ('the project ... is read-only')."""
    import pytest

    from laa_core.cohort import store
    from laa_core.report import build_cohort_report
    from laa_core.report.common import ReportError

    from tests.core.report.report_fixtures import build_project

    build_project(tmp_path / "ro", n_per_family=1, real_shapes=False, distances=False).close()
    monkeypatch.setattr(store, "_writable", lambda root: False)
    p = store.Project.open(tmp_path / "ro")
    assert p.read_only
    with pytest.raises(ReportError) as e:
        build_cohort_report(p, tmp_path / "c.pdf")
    msg = str(e.value)
    assert "copy it to a writable folder first" in msg
    assert "`laa-studio distances COPY`, then `laa-studio cluster COPY` on the copy" in msg
    assert f"laa-studio distances {tmp_path / 'ro'}" not in msg
