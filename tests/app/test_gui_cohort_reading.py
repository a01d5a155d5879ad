"""Reading the clusters in the GUI (issue 15): the Elbow panel shows every K rule, stability in
the Quality tab, meshes in a common orientation or the scanner frame, a report that needs a step
first offers it, the cohort report shows the clustering on screen."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from tests.app.gui_helpers import Answers, save_shot, wait_for

pytestmark = pytest.mark.gui


def test_elbow_panel_shows_each_rule_and_stability(make_window, cohort_dir, artifacts, qtbot):
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    panel.rule_box.setCurrentIndex(panel.rule_box.findData("knee"))
    wait_for(qtbot, lambda: panel.result.get("k_method") == "knee", 60, "the knee K")
    panel.plot_tabs.setCurrentIndex(1)                    # Elbow
    qtbot.wait(200)
    ax = panel.figs["Elbow"].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    choices = panel.result["k_rules"]["choices"]
    for rule, label in (("knee", "knee"), ("elbow", "paper's elbow"), ("silhouette", "silhouette")):
        assert f"{label}: K = {choices[rule]}" in labels, labels
    assert any(t.startswith(f"K = {panel.result['k']} used (knee)") for t in labels)
    save_shot(win, artifacts, "gui_cohort_elbow_rules")
    # stability as a background job; its numbers land in the Quality tab
    job = panel.run_stability()
    wait_for(qtbot, lambda: "stability" in panel.result, 120, "the stability job")
    assert job is not None
    panel.plot_tabs.setCurrentIndex(panel.plot_tabs.indexOf(panel.table))
    qtbot.wait(100)
    rows = [panel.table.item(r, 0).text() for r in range(panel.table.rowCount())]
    assert sum(r.startswith("Stability of cluster") for r in rows) == panel.result["k"]
    save_shot(win, artifacts, "gui_cohort_stability")


def test_map_meshes_in_a_common_orientation_or_the_scanner_frame(make_window, cohort_dir, qtbot):
    """Every mesh is moved onto the cohort's centre by the rigid motion the engine stored with
    its pair, and the centre is drawn ostium down, its long axis up the map."""
    from scipy.spatial import cKDTree

    from laa_core.analysis import orientation as ori
    from laa_core.analysis.centre_paths import cohort_centre
    from laa_core.io.mesh_check import boundary_loops
    from laa_core.render import canonical_frame

    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    wait_for(qtbot, lambda: not win.jobs.active("map_alignment"), 60, "the map alignment")
    centre = cohort_centre(panel.D, panel.ids)
    assert panel._motions["centre"] == centre
    points = lambda pid: np.asarray(panel.actors[pid].GetMapper().GetInput().GetPoints().GetData())  # noqa: E731
    cm = panel.meshes[centre]
    pts = points(centre)
    loop = max(boundary_loops(cm), key=len)
    assert pts[loop].mean(axis=0)[1] < pts.mean(axis=0)[1]      # the centre: ostium down
    c, R = canonical_frame(cm)
    assert np.corrcoef(((cm.verts - c) @ R.T)[:, 2], pts[:, 1])[0, 1] > 0.999   # long axis up the map
    # another patient: drawn by the stored pair's motion onto the centre, which does bring it there
    pid = next(p for p in panel.ids if p != centre)
    mot = panel._motions["motions"][pid]
    assert mot["source"] in ("pair", "inverse")
    mesh = panel.meshes[pid]
    moved = ori.map_vertices(mesh, mot, (np.zeros(3), np.eye(3)))     # in the centre's scanner frame
    near = cKDTree(cm.verts).query(moved)[0].mean()
    assert near < 0.3 * cKDTree(cm.verts).query(mesh.verts)[0].mean() or near < 3.0
    got = points(pid) - np.asarray(panel.positions[pid])
    want = ori.map_vertices(mesh, mot, panel._motions["frame"]) @ panel._MAP_FROM_FRAME.T
    assert np.allclose(got, want - want.mean(axis=0), atol=1e-4)
    panel.scanner_frame.setChecked(True)
    qtbot.wait(100)
    pts2 = points(pid)
    d = (pts2 - pts2.mean(axis=0)) - (mesh.verts - mesh.verts.mean(axis=0))
    assert np.abs(d).max() < 1e-4                           # the scanner frame: only moved


def test_cohort_report_shows_the_clustering_on_screen(make_window, cohort_dir, tmp_path, qtbot):
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    panel.method_box.setCurrentIndex(1)                     # agglomerative, not saved
    panel.result.pop("run_id", None)
    out = tmp_path / "c.pdf"
    assert win.export_cohort_report(out, covariates=False)
    text = subprocess.run(["pdftotext", "-f", "1", "-l", "1", str(out), "-"], capture_output=True,
                          text=True, check=True).stdout
    assert "the clustering shown on screen, not saved" in text and "agglomerative" in text


def test_a_report_that_needs_a_step_offers_to_run_it(make_window, tmp_path, qtbot):
    from laa_core.cohort.store import Project
    from laa_core.synthetic import make_laa

    root = tmp_path / "new"
    with Project.create(root) as p:
        for k, fam in enumerate(("windsock", "cactus", "cauliflower")):
            pid = p.add_patient(f"P{k}")
            p.set_mesh(pid, "laa", make_laa(fam, seed=k, n_verts=300))
    answers = Answers(False)
    win = make_window(project=root, ask=answers)
    assert not win.export_cohort_report(tmp_path / "x.pdf", covariates=False)
    assert any("pairwise shape distances" in q[1] for q in answers.asked), answers.asked
    assert win.error_box is None or not win.error_box.isVisible()     # an offer, not an error


def test_reference_morphologies_on_the_map(make_window, cohort_dir, qtbot, monkeypatch, artifacts):
    """The button runs the reference distances as a job (stand-in matcher here) and draws the
    reference shapes on the 2-D map, labelled by family."""
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    panel.plot_tabs.setCurrentIndex(0)
    job = panel.show_references()
    assert job is not None
    wait_for(qtbot, lambda: panel.references is not None, 240, "the reference distances")
    qtbot.wait(200)
    ax = panel.figs["MDS map"].axes[0]
    texts = [t.get_text() for t in ax.texts]
    for fam in ("chicken wing", "windsock", "cactus", "cauliflower"):
        assert f"{fam} (ref.)" in texts
    assert any("reference morphologies" in t.get_text() for t in ax.get_legend().get_texts())
    save_shot(win, artifacts, "gui_cohort_references")
    # stored: a second request draws them without a job
    assert panel.show_references() is None
