"""The geodesic player: the stored path plays, scrubs, loops and exports to a GIF."""
from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
from PySide6 import QtCore

from tests.app.gui_helpers import actor_by_colour, assert_view_renders, save_shot, wait_for

pytestmark = pytest.mark.gui


def test_interpolate_path_is_linear_between_time_points():
    from app.views.geodesic_view import interpolate_path

    path = np.stack([np.zeros((4, 3)), np.ones((4, 3)), 3 * np.ones((4, 3))])  # T = 2
    assert np.allclose(interpolate_path(path, 0.0), 0)
    assert np.allclose(interpolate_path(path, 0.25), 0.5)
    assert np.allclose(interpolate_path(path, 0.75), 2.0)
    assert np.allclose(interpolate_path(path, 1.0), 3.0)
    assert np.allclose(interpolate_path(path, 7.0), 3.0)     # clamped


def test_geodesic_play_scrub_export(make_window, cohort_dir, artifacts, qtbot, tmp_path):
    win = make_window(project=cohort_dir)
    ids = win.project.laa_ids()
    win.select_patient(ids[0])
    win.show_tab("Geodesic")
    panel = win.panels["Geodesic"]
    assert panel.src_box.currentText() == ids[0]          # the selected patient is the source
    assert panel.load_pair(ids[0], ids[-1])
    path = panel.path
    assert path.ndim == 3 and path.shape[2] == 3 and path.shape[0] >= 2
    assert panel.play_button.isEnabled()
    assert np.allclose(panel.moving.points, path[0], atol=1e-4)
    deforming = actor_by_colour(panel.viewer, "#f2b447")
    assert_view_renders(panel.viewer, "geodesic", {"deforming shape": (deforming, "#f2b447"),
                                                   "target": (actor_by_colour(panel.viewer, "#e15759"),
                                                              None)})
    # scrub to the end with the keyboard (End key on the slider)
    panel.slider.setFocus()
    qtbot.keyClick(panel.slider, QtCore.Qt.Key_End)
    assert panel.t == 1.0
    assert np.allclose(panel.moving.points, path[-1], atol=1e-4)
    # the view draws the shape at the path's end (its vertices show the deforming colour)
    assert_view_renders(panel.viewer, "geodesic end", {"deforming shape": (deforming, "#f2b447")})
    panel.slider.setValue(500)
    from app.views.geodesic_view import interpolate_path

    assert np.allclose(panel.moving.points, interpolate_path(path, 0.5), atol=1e-4)
    # play at 4x without looping: it reaches the end and stops by itself
    panel.speed_box.setCurrentIndex(4)
    panel.loop_box.setChecked(False)
    panel.set_time(0.0)
    qtbot.mouseClick(panel.play_button, QtCore.Qt.LeftButton)
    assert panel.playing and panel.play_button.text() == "Pause"
    wait_for(qtbot, lambda: not panel.playing, 20, "the animation to end")
    assert panel.t == 1.0 and panel.play_button.text() == "Play"
    # with loop on, playing keeps going and pause stops it
    panel.loop_box.setChecked(True)
    qtbot.mouseClick(panel.play_button, QtCore.Qt.LeftButton)
    qtbot.wait(1200)
    assert panel.playing
    qtbot.mouseClick(panel.play_button, QtCore.Qt.LeftButton)
    assert not panel.playing
    save_shot(win, artifacts, "gui_geodesic")
    # GIF export: a readable animation with the requested frames, not blank
    out = panel.export(tmp_path / "path.gif", n_frames=8)
    assert out is not None and out.is_file()
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 8
    assert frames[0].std() > 2 and np.abs(frames[0].astype(float) - frames[-1]).mean() > 0.1
    from app.views.geodesic_view import has_mp4

    if has_mp4():  # MP4 through imageio-ffmpeg when installed
        mp4 = panel.export(tmp_path / "path.mp4", n_frames=4)
        assert mp4 is not None and mp4.stat().st_size > 1000


def test_geodesic_explains_missing_path(make_window, tmp_path, qtbot):
    import pyvista as pv

    from laa_core.cohort.store import Project
    from laa_core.io.mesh import TriMesh

    pr = Project.create(tmp_path / "p")
    for pid, r in (("A", 10.0), ("B", 12.0)):
        pr.add_patient(patient_id=pid)
        pr.set_mesh(pid, "laa", TriMesh.from_pyvista(pv.Sphere(radius=r)))
    pr.close()
    win = make_window(project=tmp_path / "p")
    win.show_tab("Geodesic")
    panel = win.panels["Geodesic"]
    assert not panel.load_pair("A", "B")
    assert "compute the distances" in panel.viewer.message.text()
    assert not panel.play_button.isEnabled()


def test_geodesic_shows_the_end_beside_its_target_and_the_fit(make_window, cohort_dir, artifacts):
    """Issue 13: the end of the path and the mesh it was matching are drawn side by side, and
    the info line says how close the end got (a poor fit says so)."""
    import json
    import sqlite3

    from laa_core.cohort.store import Project

    with Project.open(cohort_dir) as p:
        ids, key = p.laa_ids(), p.current_key()
        row = next(r for r in p.pair_results(key) if r["source"] == ids[0] and r["target"] == ids[1])
        params = dict(row["params"], fit={"mean_mm": 2.5, "p95_mm": 6.0}, target_diameter_mm=50.0)
    con = sqlite3.connect(cohort_dir / "project.sqlite")
    with con:
        con.execute("UPDATE pairs SET params = ? WHERE id = ?", (json.dumps(params), row["id"]))
    con.close()
    win = make_window(project=cohort_dir)
    win.show_tab("Geodesic")
    panel = win.panels["Geodesic"]
    assert panel.load_pair(ids[0], ids[1]) and not panel.reversed
    text = panel.info.text()
    assert "poor fit: endpoint 2.50 mm from the target" in text and "p95 6.00 mm" in text
    end = actor_by_colour(panel.viewer, "#e8a33d")
    aim = actor_by_colour(panel.viewer, "#c44e52")
    assert end is not None and aim is not None
    # the copies sit beside the animation, the target to the right of the end of the path
    assert np.allclose(panel.end_mesh.points - panel.path[-1], panel.end_mesh.points[0] - panel.path[-1][0])
    assert aim.GetBounds()[0] > end.GetBounds()[0] > panel.path[-1][:, 0].max()
    assert_view_renders(panel.viewer, "geodesic fit", {"end of the path": (end, "#e8a33d"),
                                                       "its target": (aim, "#c44e52")})
    save_shot(win, artifacts, "gui_geodesic_fit")


def test_centre_to_medoid_paths_play_in_the_player(make_window, cohort_dir, artifacts, qtbot, monkeypatch):
    """Issue 15: "Centre → medoids" on the Cohort tab plays, in the Geodesic player, the path from
    the cohort's centre (its medoid) to each cluster medoid; a path the project lacks is computed
    in the background (stand-in matcher here) and stored, so the next request runs no job."""
    from laa_core.analysis import centre_paths as cp
    from laa_core.cohort.store import Project

    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    win = make_window(project=cohort_dir)
    win.show_tab("Cohort")
    cohort = win.panels["Cohort"]
    wait_for(qtbot, lambda: cohort.result is not None, 30, "the clustering")
    plan = cp.plan(win.project, cohort.result, D=cohort.D)
    centre = plan["centre"]
    assert centre == cohort.ids[int(np.argmin(cohort.D.sum(axis=1)))]
    far = [c for c, v in plan["clusters"].items() if v["stored"] != "centre"]
    assert far, plan
    # drop the stored path of one centre-medoid pair (both directions): it must be computed
    c0 = far[0]
    m0 = plan["clusters"][c0]["medoid"]
    with Project.open(cohort_dir) as p:
        p.drop_paths([(centre, m0), (m0, centre)], plan["key"])
    job = cohort.show_centre_paths()
    assert job is not None and job.kind == "centre_paths"
    geo = win.panels["Geodesic"]
    wait_for(qtbot, lambda: geo.centre_rec is not None, 60, "the centre paths")
    assert win.current_tab() == "Geodesic" and geo.centre_mode() and job.state == "done"
    assert job.result["computed"] == [c0]                 # the worker process computed and stored it
    j = geo.cluster_box.findData(c0)
    geo.cluster_box.setCurrentIndex(j)
    qtbot.wait(100)
    assert "smallest sum of elastic distances" in geo.info.text() and centre in geo.info.text()
    start = win.project.get_mesh(centre, "laa")
    assert np.allclose(geo.path[0], start.verts, atol=1e-3)              # starts at the centre's LAA
    assert geo.play_button.isEnabled()
    deforming = actor_by_colour(geo.viewer, "#f2b447")
    frames = []
    for t in (0.0, 0.5, 1.0):                                           # the player renders its frames
        geo.set_time(t)
        assert_view_renders(geo.viewer, f"centre path t={t}", {"deforming shape": (deforming, "#f2b447")})
        frames.append(np.asarray(geo.viewer.screenshot(), dtype=float))
    assert np.abs(frames[0] - frames[-1]).mean() > 0.1                 # the shape moved
    save_shot(win, artifacts, "gui_geodesic_centre_computed")
    # a stored one (the demo keeps one direction: it may play backwards)
    j = geo.cluster_box.findData(far[-1])
    geo.cluster_box.setCurrentIndex(j)
    qtbot.wait(100)
    from scipy.spatial.distance import pdist

    m1 = geo.centre_rec["clusters"][far[-1]]["medoid"]
    if far[-1] != c0:
        assert geo.centre_rec["clusters"][far[-1]]["source"].startswith("stored")
        # played backwards it ends on the medoid's own LAA (rigidly moved), forwards it starts on the centre's
        end, own = (geo.path[-1], win.project.get_mesh(m1, "laa")) if geo.reversed else (geo.path[0], start)
        assert np.allclose(pdist(end[::7]), pdist(own.verts[::7]), atol=0.05)
    save_shot(win, artifacts, "gui_geodesic_centre_stored")
    # now stored in the project: the next request reads them, no job
    win.show_tab("Cohort")
    assert cohort.show_centre_paths() is None
    assert geo.centre_rec["clusters"][c0]["source"] == "stored" and win.current_tab() == "Geodesic"
