"""The cohort view as a user drives it: the map renders, a click selects, K and method re-cluster."""
from __future__ import annotations

import numpy as np
import pytest
from PySide6 import QtCore

from tests.app.gui_helpers import actor_points, assert_view_renders, hue_fraction, pixels_at, save_shot, wait_for

pytestmark = pytest.mark.gui


def test_cohort_map_renders_and_click_selects(make_window, cohort_dir, artifacts, qtbot):
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    n = win.patient_list.topLevelItemCount()
    assert n == len(panel.ids) >= 6
    assert set(panel.actors) == set(panel.ids)            # one mesh per patient in the map
    # every mesh is drawn, in its cluster's colour (read back from the rendered pixels)
    from app.views.viewer3d import cluster_colour

    labels = panel.labels()
    img = assert_view_renders(panel.viewer, "cohort map", {
        pid: (actor, cluster_colour(labels[pid] - 1)) for pid, actor in panel.actors.items()})
    for k in set(labels.values()):                  # each cluster's colour covers part of the map
        assert hue_fraction(img, cluster_colour(k - 1)) > 0.002, f"cluster {k} is not drawn"
    # click on a mesh (press + release at its projected centre) selects that patient
    target = panel.ids[-1]
    centre = np.asarray(panel.positions[target])
    x, y = panel.viewer.display_position(centre)
    assert panel.viewer.pick_at(x, y) == target
    iren = panel.viewer.plotter.iren.interactor
    iren.SetEventInformation(x, y, 0, 0, "\0", 0, None)
    iren.InvokeEvent("LeftButtonPressEvent")
    iren.InvokeEvent("LeftButtonReleaseEvent")
    assert win.patient_id == target
    assert win.patient_list.currentItem().text(0) == target
    assert panel.actors[target].GetProperty().GetOpacity() == 1.0
    assert panel.actors[panel.ids[0]].GetProperty().GetOpacity() < 1.0
    # the 2-D map has one labelled dot per patient
    ax = panel.figs["MDS map"].axes[0]
    texts = {t.get_text() for t in ax.texts}
    assert set(panel.ids) <= texts
    save_shot(win, artifacts, "gui_cohort_map")


def test_cohort_k_and_method_rerun_analysis(make_window, cohort_dir, artifacts, qtbot):
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    # a fixed K typed into the spin box (one the elbow did not choose)
    if not panel.auto_k.isChecked():       # start from "K by elbow"
        qtbot.mouseClick(panel.auto_k, QtCore.Qt.LeftButton, pos=QtCore.QPoint(5, 5))
        wait_for(qtbot, lambda: panel.result["k_method"] != "user", 30, "the elbow K")
    assert not panel.k_spin.isEnabled()
    k_user = 3 if panel.result["k"] != 3 else 5
    qtbot.mouseClick(panel.auto_k, QtCore.Qt.LeftButton, pos=QtCore.QPoint(5, 5))
    assert not panel.auto_k.isChecked() and panel.k_spin.isEnabled()
    panel.k_spin.lineEdit().selectAll()
    qtbot.keyClicks(panel.k_spin, str(k_user))
    qtbot.keyClick(panel.k_spin, QtCore.Qt.Key_Enter)
    wait_for(qtbot, lambda: panel.result["k"] == k_user and panel.result["k_method"] == "user", 30,
             f"K = {k_user} (user)")
    assert len(set(panel.labels().values())) == k_user
    # agglomerative labels drive the colours after switching the method
    panel.method_box.setCurrentIndex(1)
    assert panel.method == "agglomerative"
    assert panel.labels() == {k: int(v) for k, v in panel.result["agglomerative"]["labels"].items()}
    # the plots (drawn when their tab is shown): elbow marks K, the dendrogram has its cut
    # line, two heat maps, a score table with intervals
    panel.plot_tabs.setCurrentIndex(1)
    elbow = panel.figs["Elbow"].axes[0]
    assert len(elbow.lines) >= 2
    panel.plot_tabs.setCurrentIndex(2)
    dendro = panel.figs["Dendrogram"].axes[0]
    cut = panel.result["dendrogram"]["cut_height"]
    assert any(np.allclose(line.get_ydata(), cut) for line in dendro.lines)
    save_shot(win, artifacts, "gui_cohort_dendrogram")
    panel.plot_tabs.setCurrentIndex(3)
    heat = [a for a in panel.figs["Heat maps"].axes if a.images]
    assert len(heat) == 2
    D = heat[0].images[0].get_array()
    assert D.shape == (len(panel.ids),) * 2 and np.allclose(np.diag(D), 0)
    save_shot(win, artifacts, "gui_cohort_heatmaps")
    panel.plot_tabs.setCurrentIndex(4)
    rows = [panel.table.item(r, 0).text() for r in range(panel.table.rowCount())]
    assert any(r.startswith("Silhouette") for r in rows) and any(r.startswith("ARI") for r in rows)
    assert " to " in panel.table.item(0, 1).text() and "mean" in panel.table.item(0, 1).text()  # median, 95% of runs, mean
    save_shot(win, artifacts, "gui_cohort_quality")
    # "Save as cohort model" stores this clustering
    qtbot.mouseClick(panel.save_button, QtCore.Qt.LeftButton)
    assert win.project.latest_clustering()["k"] == k_user


def _signature(mesh) -> str:
    return f"{mesh.n_verts}:{float(np.asarray(mesh.verts, dtype=np.float64).sum()):.6e}"


def twin_match(a, b, **_):
    """Stand-in matcher of the placement test (run in the placement's worker process): NEW-1's
    distance to a member is the twin's stored distance to it, read from ``$LAA_TEST_TWIN``."""
    import json
    from types import SimpleNamespace

    from laa_core import env

    spec = json.loads(open(env.get(env.TEST_TWIN)).read())
    other = b if _signature(a) == spec["new"] else a
    return SimpleNamespace(distance=spec["row"][spec["members"][_signature(other)]])


def test_new_patient_placed_is_marked_new(make_window, cohort_dir, artifacts, qtbot, monkeypatch, tmp_path):
    """A patient added after clustering is placed and drawn as new. Its matcher returns the stored
    distances of a cohort member (``twin``, the one nearest its own cluster's centre), so the
    new patient must land in the twin's cluster, next to it."""
    from laa_core.cohort.store import Project

    pr = Project.open(cohort_dir)
    model = pr.latest_clustering()
    members = list(model["mds"])
    X = np.array([model["mds"][i] for i in members])
    lab = np.array([int(model["labels"][i]) for i in members])
    cent = {c: X[lab == c].mean(0) for c in set(lab.tolist())}
    twin = min(members, key=lambda i: np.linalg.norm(np.asarray(model["mds"][i]) - cent[int(model["labels"][i])]))
    ids, D, _ = pr.distance_matrix()
    row = {pid: float(D[ids.index(twin), ids.index(pid)]) for pid in ids}
    sigs = {_signature(pr.get_mesh(pid, "laa")): pid for pid in ids}
    mesh = pr.get_mesh(twin, "laa")
    mesh.verts = mesh.verts * 1.02 + 5.0
    pr.add_patient(patient_id="NEW-1")
    pr.set_mesh("NEW-1", "laa", mesh)
    new_sig = _signature(pr.get_mesh("NEW-1", "laa"))       # as the worker process will read it
    pr.close()

    # the placement runs in a worker process: its matcher is named by the environment and reads
    # the twin's distances from a file
    import json

    twin_file = tmp_path / "twin.json"
    twin_file.write_text(json.dumps({"new": new_sig, "members": sigs, "row": row}))
    monkeypatch.setenv("LAA_TEST_TWIN", str(twin_file))
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", f"{__name__}:twin_match")
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    assert "NEW-1" not in panel.ids                    # no distances yet: not in the map
    win.select_patient("NEW-1")
    assert panel.place_button.isEnabled()
    qtbot.mouseClick(panel.place_button, QtCore.Qt.LeftButton)
    wait_for(qtbot, lambda: "NEW-1" in panel.placed, 60, "the placement")
    placed = panel.placed["NEW-1"]
    assert placed["cluster"] == int(model["labels"][twin])
    assert placed["distances"][twin] == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(placed["position"][:2], model["mds"][twin][:2], atol=0.1 * np.ptp(X[:, 0]))
    assert win.project.get_setting("gui.placements")["NEW-1"]["cluster"] == placed["cluster"]
    ax = panel.figs["MDS map"].axes[0]
    assert any(t.get_text().startswith("NEW-1 (new") for t in ax.texts)   # on the 2-D map ...
    # ... and drawn in the 3-D map, in the "new" colour (dark) where its vertices project
    from app.views.viewer3d import NEW_COLOUR

    actor = panel.actors["NEW-1"]
    img = assert_view_renders(panel.viewer, "cohort map with new patient", {"NEW-1": (actor, None)})
    at = pixels_at(panel.viewer, img, actor_points(actor))
    assert (at.max(axis=1) < 110).mean() >= 0.5, f"NEW-1 is not drawn in {NEW_COLOUR}"
    # no stored pair onto the cohort's centre: the engine's rigid alignment runs once (a worker
    # process) and NEW-1, a scaled copy of its twin, is then drawn in its twin's orientation
    wait_for(qtbot, lambda: panel._motions["motions"].get("NEW-1", {}).get("source") == "computed", 120,
             "the alignment of NEW-1")
    qtbot.wait(100)
    pts = lambda pid: np.asarray(panel.actors[pid].GetMapper().GetInput().GetPoints().GetData())  # noqa: E731
    a, b = pts("NEW-1"), 1.02 * pts(twin)
    a, b = a - a.mean(axis=0), b - b.mean(axis=0)
    assert np.abs(a - b).mean() < 0.03 * np.ptp(b, axis=0).max()
    save_shot(win, artifacts, "gui_cohort_new_patient")


def test_mds_dimension_box_reclusters_and_the_demo_finds_four(make_window, cohort_dir, artifacts, qtbot):
    """The "MDS m" box re-runs the analysis in that dimension; the map keeps two axes. On the
    shipped demo (4 families of 5) the default K rule (the knee) finds the four families in both."""
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    panel = win.panels["Cohort"]
    wait_for(qtbot, lambda: panel.result is not None, 30, "the clustering")
    if not panel.auto_k.isChecked():
        qtbot.mouseClick(panel.auto_k, QtCore.Qt.LeftButton, pos=QtCore.QPoint(5, 5))
    panel.rule_box.setCurrentIndex(panel.rule_box.findData("knee"))     # the default rule
    for m in (2, 3):
        if panel.m_spin.value() != m:
            panel.m_spin.lineEdit().selectAll()
            qtbot.keyClicks(panel.m_spin, str(m))
            qtbot.keyClick(panel.m_spin, QtCore.Qt.Key_Enter)
        wait_for(qtbot, lambda: panel.result["m"] == m, 30, f"the clustering in m = {m}")
        assert all(len(x) == m for x in panel.result["mds"].values())
        assert set(panel.actors) == set(panel.ids)
    panel.plot_tabs.setCurrentIndex(0)
    assert "m = 3" in panel.figs["MDS map"].axes[0].get_title()
    fams = {pid: win.project.get_patient(pid).meta.get("family") for pid in panel.ids}
    if len(panel.ids) == 20 and None not in fams.values():           # the shipped demo
        from sklearn.metrics import adjusted_rand_score

        assert panel.result["k"] == 4 and panel.result["k_method"] == "knee"
        labels = panel.labels()
        assert adjusted_rand_score([fams[i] for i in panel.ids], [labels[i] for i in panel.ids]) >= 0.9
    assert win.panels["Cohort"].session_state()["m"] == 3
    save_shot(win, artifacts, "gui_cohort_m3")
