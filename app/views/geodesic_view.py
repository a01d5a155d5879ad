"""Geodesic tab: play the stored optimal deformation path between two patients' LAAs.

``Project.load_path(src, tgt)`` gives the path (T+1, n, 3) mm on the
source's connectivity, in the target's frame. The moving shape is drawn
opaque, the aligned source (path[0]) as a faint wireframe and the target's
stored mesh translucent; beside them, the end of the stored path and the mesh it
was matching, side by side, and the info line says how close the end got
(``laa_core.elastic.result.describe_fit``). Play/pause, scrub, speed and loop; frames between
stored time points are linearly interpolated for a smooth display. Export to
GIF (Pillow) or MP4 (when imageio-ffmpeg is installed).

"Centre to cluster medoid" plays, in the same player, the path from the cohort's centre (its
medoid) to each cluster's medoid (:func:`laa_core.analysis.centre_paths.centre_paths`, started
from the Cohort tab, which computes missing paths in the background and stores them).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
from PySide6 import QtCore, QtWidgets

from app.core_api import user_message
from app.views.panel import Panel

LOG = logging.getLogger("laa_studio.geodesic")
SLIDER_STEPS = 1000
PASS_SECONDS = 3.0  # one pass source -> target at speed 1x
SPEEDS = (("0.25×", 0.25), ("0.5×", 0.5), ("1×", 1.0), ("2×", 2.0), ("4×", 4.0))


def interpolate_path(path: np.ndarray, t: float) -> np.ndarray:
    """Vertices (n, 3) at time ``t`` in [0, 1] along ``path`` (T+1, n, 3), linear between points."""
    T = path.shape[0] - 1
    s = float(np.clip(t, 0.0, 1.0)) * T
    i = min(int(np.floor(s)), T - 1) if T > 0 else 0
    if T == 0:
        return np.asarray(path[0], dtype=float)
    w = s - i
    return (1 - w) * np.asarray(path[i], dtype=float) + w * np.asarray(path[i + 1], dtype=float)


def has_mp4() -> bool:
    try:
        import imageio_ffmpeg  # noqa: F401

        return True
    except ImportError:
        return False


class GeodesicPanel(Panel):
    title = "Geodesic"
    shows = frozenset({"laa", "distances"})
    per_patient = False

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.path = None
        self.faces = None
        self.reversed = False
        self.t = 0.0
        self.playing = False
        self.moving = None
        self.centre_rec = None        # the record of centre_paths (centre mode), or None
        self._last_tick = None
        self._build()
        self.timer = QtCore.QTimer(self)
        self.timer.setInterval(33)
        self.timer.timeout.connect(self._tick)

    def _build(self):
        lay = QtWidgets.QVBoxLayout(self)
        top = QtWidgets.QHBoxLayout()
        self.src_box = QtWidgets.QComboBox()
        self.tgt_box = QtWidgets.QComboBox()
        for b in (self.src_box, self.tgt_box):
            b.setMinimumWidth(160)
            b.currentIndexChanged.connect(lambda _i: self.load_pair())
        self.info = QtWidgets.QLabel("")
        self.info.setWordWrap(True)
        self.mode_box = QtWidgets.QComboBox()
        self.mode_box.addItems(["Two patients", "Cohort centre to cluster medoid"])
        self.mode_box.setToolTip("Two patients: the stored path of a pair.\nCohort centre to cluster medoid: "
                                 "from the cohort's medoid (the patient with the smallest sum of elastic "
                                 "distances to all others) to each cluster's medoid (Cohort tab, "
                                 "\"Centre → medoids\").")
        self.mode_box.currentIndexChanged.connect(self._on_mode)
        self.cluster_box = QtWidgets.QComboBox()
        self.cluster_box.setMinimumWidth(220)
        self.cluster_box.currentIndexChanged.connect(lambda _i: self.load_centre_path())
        top.addWidget(self.mode_box)
        self.pair_widgets = [QtWidgets.QLabel("From:"), self.src_box, QtWidgets.QLabel("to:"), self.tgt_box]
        self.centre_widgets = [QtWidgets.QLabel("From the cohort centre to the medoid of:"), self.cluster_box]
        for w in self.pair_widgets + self.centre_widgets:
            top.addWidget(w)
        for w in self.centre_widgets:
            w.hide()
        top.addSpacing(12)
        top.addWidget(self.info, 1)
        lay.addLayout(top)
        self.viewer = self.make_viewer(self)
        lay.addWidget(self.viewer, 1)
        ctl = QtWidgets.QHBoxLayout()
        self.play_button = QtWidgets.QPushButton("Play")
        self.play_button.setCheckable(True)
        self.play_button.toggled.connect(self.set_playing)
        self.slider = QtWidgets.QSlider(QtCore.Qt.Horizontal)
        self.slider.setRange(0, SLIDER_STEPS)
        self.slider.valueChanged.connect(self._on_slider)
        self.time_label = QtWidgets.QLabel("t = 0.00")
        self.time_label.setMinimumWidth(70)
        self.speed_box = QtWidgets.QComboBox()
        for name, _ in SPEEDS:
            self.speed_box.addItem(name)
        self.speed_box.setCurrentIndex(2)
        self.loop_box = QtWidgets.QCheckBox("Loop")
        self.loop_box.setChecked(True)
        self.gif_button = QtWidgets.QPushButton("Export GIF…")
        self.gif_button.clicked.connect(lambda: self.export_dialog("gif"))
        self.mp4_button = QtWidgets.QPushButton("Export MP4…")
        self.mp4_button.clicked.connect(lambda: self.export_dialog("mp4"))
        if not has_mp4():
            self.mp4_button.setEnabled(False)
            self.mp4_button.setToolTip("MP4 export needs the imageio-ffmpeg package")
        for w in (self.play_button, self.slider, self.time_label, QtWidgets.QLabel("Speed:"),
                  self.speed_box, self.loop_box, self.gif_button, self.mp4_button):
            ctl.addWidget(w)
        ctl.setStretch(1, 1)
        lay.addLayout(ctl)
        self._set_controls(False)

    def _set_controls(self, on: bool):
        for w in (self.play_button, self.slider, self.gif_button):
            w.setEnabled(on)
        self.mp4_button.setEnabled(on and has_mp4())

    # ---- data -----------------------------------------------------------------------------
    def set_project(self, project):
        self.centre_rec = None
        super().set_project(project)

    def centre_mode(self) -> bool:
        return self.mode_box.currentIndex() == 1

    def _on_mode(self, index):
        for w in self.pair_widgets:
            w.setVisible(index == 0)
        for w in self.centre_widgets:
            w.setVisible(index == 1)
        self.refresh()

    def show_centre_paths(self, rec: dict, cluster: str | None = None) -> bool:
        """Show the record of :func:`laa_core.analysis.centre_paths.centre_paths` (centre mode),
        at ``cluster`` (default the first whose medoid is not the centre)."""
        self.centre_rec = rec
        self.cluster_box.blockSignals(True)
        self.cluster_box.clear()
        for c, v in rec["clusters"].items():
            self.cluster_box.addItem(f"cluster {c} (medoid {v['medoid']})", c)
        if cluster is None:
            cluster = next((c for c, v in rec["clusters"].items() if v["source"] != "centre"),
                           next(iter(rec["clusters"]), None))
        j = self.cluster_box.findData(cluster)
        self.cluster_box.setCurrentIndex(max(j, 0))
        self.cluster_box.blockSignals(False)
        self.mode_box.blockSignals(True)
        self.mode_box.setCurrentIndex(1)
        self.mode_box.blockSignals(False)
        self._on_mode(1)
        return self.path is not None

    def load_centre_path(self) -> bool:
        """Load the centre-to-medoid path of the cluster chosen in the cluster box."""
        self.set_playing(False)
        v = self.viewer
        v.clear()
        self.path, self.moving = None, None
        self._set_controls(False)
        rec, c = self.centre_rec, self.cluster_box.currentData()
        if self.project is None or rec is None or c is None:
            v.show_message("Open the Cohort tab and press \"Centre → medoids\" to compute the paths from the "
                           "cohort's centre to each cluster's medoid.")
            self.info.setText("")
            return False
        from laa_core.analysis.centre_paths import CENTRE_NOTE

        cl = rec["clusters"][c]
        centre, medoid = rec["centre"], cl["medoid"]
        self.path = np.asarray(cl["path"], dtype=float)
        self.faces = np.asarray(cl["faces"], dtype=np.int64)
        self.reversed = cl["source"] == "stored, reversed"
        if cl["source"] == "centre":
            self._draw_centre_only(centre, c)
            text = f"The centre {centre} is the medoid of cluster {c} itself: there is no path to show."
        else:
            self._draw(centre, medoid, self.reversed,
                       title=f"Cohort centre {centre} to the medoid of cluster {c}, {medoid}")
            how = {"stored": "stored path", "stored, reversed": f"stored path {medoid} → {centre}, played "
                   "backwards", "computed": "computed now and stored"}[cl["source"]]
            text = (f"centre {centre} → medoid {medoid} of cluster {c} · elastic distance {cl['distance']:.4g} · "
                    f"{how} · {self.path.shape[0] - 1} time steps")
            self._set_controls(True)
        self.info.setText(f"{text}\n{CENTRE_NOTE}")
        self.set_time(0.0)
        return True

    def _draw_centre_only(self, centre, c):
        from app.io_helpers import polydata

        v = self.viewer
        v.show_message("")
        self.moving = polydata(self.path[0].copy(), self.faces)
        v.add_mesh(self.moving, color="#f2b447", specular=0.4, label=centre)
        v.plotter.add_text(f"{centre}: the cohort's centre and the medoid of cluster {c}", font_size=10,
                           color="#222222")
        v.plotter.reset_camera()

    def refresh(self):
        if self.centre_mode():
            self.load_centre_path()
            return
        self.set_playing(False)
        ids = self.window_.patient_ids() if self.project is not None else []
        try:
            laa = set(self.project.laa_ids()) if self.project is not None else set()
            ids = [i for i in ids if i in laa]
        except Exception:
            pass
        keep_s, keep_t = self.src_box.currentText(), self.tgt_box.currentText()
        for b in (self.src_box, self.tgt_box):
            b.blockSignals(True)
            b.clear()
            b.addItems(ids)
        src = self.patient_id if self.patient_id in ids else (keep_s if keep_s in ids else None)
        if src is None and ids:
            src = ids[0]
        if src:
            self.src_box.setCurrentText(src)
        tgt = keep_t if keep_t in ids and keep_t != src else None
        if tgt is None and len(ids) > 1:
            tgt = ids[(ids.index(src) + 1) % len(ids)]
        if tgt:
            self.tgt_box.setCurrentText(tgt)
        for b in (self.src_box, self.tgt_box):
            b.blockSignals(False)
        self.load_pair()

    def load_pair(self, src=None, tgt=None) -> bool:
        """Load and show the path ``src -> tgt`` (default: the two combo boxes)."""
        if src is not None:
            self.src_box.setCurrentText(src)
        if tgt is not None:
            self.tgt_box.setCurrentText(tgt)
        src, tgt = self.src_box.currentText(), self.tgt_box.currentText()
        self.set_playing(False)
        v = self.viewer
        v.clear()
        self.path, self.moving = None, None
        self._set_controls(False)
        if self.project is None:
            v.show_message("No project open.")
            return False
        if not src or not tgt or src == tgt:
            v.show_message("Choose two different patients with LAA meshes.")
            self.info.setText("")
            return False
        reverse = False
        try:
            key = self.project.current_key()
            got = self.project.load_path(src, tgt, key) or self.project.load_path(src, tgt)
            if got is None:  # only one direction stored: play the other one backwards
                got = self.project.load_path(tgt, src, key) or self.project.load_path(tgt, src)
                reverse = got is not None
        except Exception as exc:
            v.show_message(user_message(exc))
            return False
        if got is None:
            v.show_message(f"No stored path from {src} to {tgt}: compute the distances first "
                           "(Jobs > Compute pairwise distances).")
            self.info.setText("")
            return False
        path, faces = got
        self.path = np.asarray(path, dtype=float)[::-1] if reverse else np.asarray(path, float)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.reversed = reverse
        self._draw(src, tgt, reverse)
        self.info.setText(self._pair_text(src, tgt, key))
        self._set_controls(True)
        self.set_time(0.0)
        self.window_.save_session()
        return True

    def _pair_text(self, src, tgt, key) -> str:
        """Distance, how close the stored path's end got to its target, time steps, vertices."""
        from laa_core.elastic.result import describe_fit

        text = f"{self.path.shape[0] - 1} time steps, {self.path.shape[1]} vertices"
        a, b = (tgt, src) if self.reversed else (src, tgt)  # the match whose path is shown
        try:
            for r in self.project.pair_results(key):
                if r.get("source") == a and r.get("target") == b and r.get("distance") is not None:
                    fit = describe_fit(r)
                    if fit and self.reversed:
                        fit = f"{fit} (path {a} → {b}, played backwards)"
                    return f"elastic distance {float(r['distance']):.4g} · " + (f"{fit} · " if fit else "") + text
        except Exception:
            pass
        return text

    def _draw(self, src, tgt, reverse=False, title=None):
        """Exact end shapes: the path's own end (aligned) or the stored mesh in the same frame."""
        from app.io_helpers import polydata

        v = self.viewer
        v.show_message("")
        stored_src = self.project.get_mesh(src, "laa") if reverse else None
        start = stored_src.to_pyvista() if stored_src is not None else polydata(self.path[0],
                                                                                 self.faces)
        v.add_mesh(start, style="wireframe", color="#4e79a7", opacity=0.18, smooth_shading=False)
        target = None if reverse else self.project.get_mesh(tgt, "laa")
        tmesh = target.to_pyvista() if target is not None else polydata(self.path[-1], self.faces)
        v.add_mesh(tmesh, color="#e15759", opacity=0.28, label=tgt)
        self.moving = polydata(self.path[0].copy(), self.faces)
        v.add_mesh(self.moving, color="#f2b447", specular=0.4, label="deforming")
        # beside the animation: where the stored match ended, and the mesh it was matching
        end_pts = self.path[0] if reverse else self.path[-1]
        aim = start if reverse else tmesh
        width = float(np.ptp(np.vstack([self.path[0], self.path[-1]])[:, 0]))
        shift = np.array([1.3 * width + 5.0, 0.0, 0.0])
        self.end_mesh = polydata(end_pts + shift, self.faces)
        aim_mesh = aim.copy()
        aim_mesh.points = np.asarray(aim_mesh.points) + 2 * shift
        v.add_mesh(self.end_mesh, color="#e8a33d", specular=0.4, label="end of the path")
        v.add_mesh(aim_mesh, color="#c44e52", specular=0.4, label="its target")
        v.plotter.add_text(title or f"{src} to {tgt}", font_size=10, color="#222222")
        tips = np.array([np.asarray(self.end_mesh.points).mean(0), np.asarray(aim_mesh.points).mean(0)])
        v.plotter.add_point_labels(tips, ["end of the path", "its target"], font_size=11, text_color="#222222",
                                   shape_opacity=0.6, show_points=False, always_visible=True)
        legend = [[f"{src} (start, wireframe)", "#4e79a7"], [f"{tgt} (target)", "#e15759"],
                  ["deforming shape", "#f2b447"], ["beside: end of the path", "#e8a33d"],
                  ["beside: its target", "#c44e52"]]
        v.plotter.add_legend(legend, bcolor="white", size=(0.28, 0.18), loc="lower left")
        v.plotter.reset_camera()

    # ---- playback -------------------------------------------------------------------------
    def set_time(self, t: float):
        """Show the shape at time ``t`` in [0, 1] and move the slider there."""
        self.t = float(np.clip(t, 0.0, 1.0))
        self.slider.blockSignals(True)
        self.slider.setValue(int(round(self.t * SLIDER_STEPS)))
        self.slider.blockSignals(False)
        self.time_label.setText(f"t = {self.t:.2f}")
        if self.path is not None and self.moving is not None:
            self.moving.points = interpolate_path(self.path, self.t)
            self.viewer.render()

    def _on_slider(self, value):
        self.set_time(value / SLIDER_STEPS)

    def speed(self) -> float:
        return SPEEDS[self.speed_box.currentIndex()][1]

    def set_playing(self, on: bool):
        on = bool(on) and self.path is not None
        self.playing = on
        self.play_button.blockSignals(True)
        self.play_button.setChecked(on)
        self.play_button.setText("Pause" if on else "Play")
        self.play_button.blockSignals(False)
        if on:
            if self.t >= 1.0:
                self.set_time(0.0)
            self._last_tick = time.monotonic()
            self.timer.start()
        else:
            self.timer.stop()

    def _tick(self):
        now = time.monotonic()
        dt = now - (self._last_tick or now)
        self._last_tick = now
        t = self.t + dt * self.speed() / PASS_SECONDS
        if t >= 1.0:
            if self.loop_box.isChecked():
                t = t - 1.0
            else:
                self.set_time(1.0)
                self.set_playing(False)
                return
        self.set_time(t)

    def hideEvent(self, event):  # noqa: N802
        self.set_playing(False)
        super().hideEvent(event)

    # ---- export ---------------------------------------------------------------------------
    def export_dialog(self, fmt: str):
        if self.centre_mode() and self.centre_rec is not None:
            c = self.cluster_box.currentData()
            name = f"centre_{self.centre_rec['centre']}_to_cluster{c}_{self.centre_rec['clusters'][c]['medoid']}.{fmt}"
        else:
            name = f"{self.src_box.currentText()}_to_{self.tgt_box.currentText()}.{fmt}"
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self, f"Export {fmt.upper()}", name,
                                                        f"{fmt.upper()} (*.{fmt})")
        if path:
            self.export(path)

    def export(self, path, n_frames: int = 40, fps: int = 20) -> Path | None:
        """Write the animation (source -> target, then back if looping) to GIF or MP4."""
        import imageio

        path = Path(path)
        if self.path is None:
            self.window_.show_error("Export animation", "Load a path first.")
            return None
        playing = self.playing
        self.set_playing(False)
        frames = []
        with self.busy_and_report("Export animation") as outcome:
            for t in np.linspace(0.0, 1.0, n_frames):
                self.set_time(t)
                frames.append(self.viewer.screenshot())
            from laa_core.cohort.store import protected_paths
            from laa_core.io.files import export_file

            if path.suffix.lower() == ".mp4":
                if not has_mp4():
                    raise ValueError("MP4 export needs the imageio-ffmpeg package; export a GIF.")
                h, w = (d // 2 * 2 for d in frames[0].shape[:2])  # even sizes for yuv420p
                write = lambda tmp: imageio.mimsave(tmp, [f[:h, :w] for f in frames], fps=fps,  # noqa: E731
                                                    macro_block_size=2)
            else:
                if path.suffix.lower() != ".gif":
                    path = path.with_suffix(".gif")
                write = lambda tmp: imageio.mimsave(tmp, frames, duration=1000.0 / fps, loop=0)  # noqa: E731
            # atomic, and never into a project's database or arrays/ (the dialog asked about replacing)
            export_file(path, write, force=True, protected=protected_paths(out=path))
        self.set_playing(playing)
        if not outcome.ok:
            return None
        self.status(f"Animation written to {path}")
        return path

    # ---- session --------------------------------------------------------------------------
    def session_state(self) -> dict:
        return {"source": self.src_box.currentText(), "target": self.tgt_box.currentText(),
                "speed": self.speed_box.currentIndex(), "loop": self.loop_box.isChecked()}

    def restore_state(self, st: dict):
        self.speed_box.setCurrentIndex(int(st.get("speed", 2)))
        self.loop_box.setChecked(bool(st.get("loop", True)))
        for box, key in ((self.src_box, "source"), (self.tgt_box, "target")):
            if st.get(key):
                box.blockSignals(True)
                box.clear()
                box.addItem(st[key])
                box.blockSignals(False)
        self.mark_dirty()
