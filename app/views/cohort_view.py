"""Cohort tab: the MDS map with each LAA drawn at its position, clustering controls and plots.

Left: a 3-D view where each patient's LAA mesh (centred, actual size) sits at
its MDS position (scaled to mm so the shapes do not overlap much), coloured by
cluster; click a mesh to select the patient. Right: the 2-D MDS scatter with
labels, the elbow, the dendrogram with its cut, the two heat maps and the
quality table. K (auto/elbow or fixed) and the method re-run
``laa_core.analysis.analyse``; "Place selected patient" runs
``laa_core.analysis.place`` in the background and marks the patient as new.
"""
from __future__ import annotations

import html
import logging

import numpy as np
from PySide6 import QtCore, QtWidgets

from app.core_api import PLACED_KEY, user_message
from app.views import cohort_plots as plots
from app.views.covariates_panel import CovariateTools
from app.views.panel import Panel
from app.views.viewer3d import NEW_COLOUR, cluster_colour

LOG = logging.getLogger("laa_studio.cohort")


def mds_layout(result: dict, sizes: dict) -> tuple[dict, float]:
    """``({id: (x, y, 0) mm}, scale)``: MDS positions scaled so meshes of typical size fit.

    ``sizes``: {id: bounding-box diagonal, mm}. The scale makes the map about
    ``1.4 * sqrt(n)`` mesh sizes wide; patients closer than 0.75 mesh sizes are pushed apart
    until their squares do not overlap (:func:`laa_core.report.figures.spread_boxes`).
    """
    ids = list(result["mds"].keys())
    X = np.array([result["mds"][i] for i in ids], dtype=float)
    if X.shape[1] < 2:
        X = np.column_stack([X[:, 0], np.zeros(len(X))])
    from laa_core.report.figures import spread_boxes

    size = float(np.median(list(sizes.values()))) if sizes else 30.0
    spread = float(np.max(np.ptp(X[:, :2], axis=0))) or 1.0
    scale = 1.4 * np.sqrt(len(ids)) * size / spread
    # shapes drawn upright are as tall as they are wide: nudge apart those that would overlap
    P = spread_boxes(X[:, :2] * scale, 0.75 * size)
    return {i: (float(p[0]), float(p[1]), 0.0) for i, p in zip(ids, P)}, scale


class CohortPanel(Panel):
    title = "Cohort"
    shows = frozenset({"laa", "distances"})
    per_patient = False

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.result: dict | None = None
        self.key = None
        self.ids: list[str] = []
        self.D = None
        self.meshes: dict = {}
        self.actors: dict = {}
        self.placed: dict = {}
        self.method = "kmeans"
        self._restored_camera = None
        self._build()

    # ---- layout ---------------------------------------------------------------------------
    def _build(self):
        from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg
        from matplotlib.figure import Figure

        lay = QtWidgets.QVBoxLayout(self)
        bar = QtWidgets.QHBoxLayout()
        self.auto_k = QtWidgets.QCheckBox("K by")
        self.auto_k.setChecked(True)
        from laa_core.analysis.choose_k import RULE_LABELS, RULES

        self.rule_box = QtWidgets.QComboBox()
        for r in RULES:
            self.rule_box.addItem(RULE_LABELS[r] + (" (default)" if r == RULES[0] else ""), r)
        self.rule_box.setToolTip("The rule that chooses K. Knee: the bend of the inertia curve a person sees "
                                 "(default).\nPaper's elbow: largest |second difference| (reproduces the "
                                 "paper).\nThe Elbow tab shows every rule's choice.")
        self.k_spin = QtWidgets.QSpinBox()
        self.k_spin.setRange(2, 12)
        self.k_spin.setValue(4)
        self.k_spin.setEnabled(False)
        self.k_spin.setPrefix("K = ")
        self.k_spin.setKeyboardTracking(False)  # re-cluster on Enter / arrows, not per key
        self.m_spin = QtWidgets.QSpinBox()
        self.m_spin.setRange(2, 5)
        self.m_spin.setValue(2)
        self.m_spin.setPrefix("MDS m = ")
        self.m_spin.setKeyboardTracking(False)
        self.m_spin.setToolTip("Dimension of the MDS space that K-means and the elbow work in (the paper: 2).\n"
                               "In the plane the elbow rule cannot single out four equal clusters; m = 3 can.\n"
                               "The map shows the first two coordinates.")
        self.method_box = QtWidgets.QComboBox()
        self.method_box.addItems(["K-means", "Agglomerative"])
        self.save_button = QtWidgets.QPushButton("Save as cohort model")
        self.save_button.setToolTip("Store this clustering: new patients are placed against it")
        self.dist_button = QtWidgets.QPushButton("Compute distances")
        self.place_button = QtWidgets.QPushButton("Place selected patient")
        from app.views.elided_label import ElidedLabel

        self.info = ElidedLabel("")  # a long line never widens the window (the docks keep their width)
        self.info.setStyleSheet("color:#444")
        # what the cohort report's page 1 warns of (poor fits, small cohort, a K no rule chose...)
        self.warn = QtWidgets.QLabel("")
        self.warn.setObjectName("cohort-warnings")
        self.warn.setWordWrap(True)
        self.warn.setStyleSheet("background:#fff3cd; color:#5c4400; border:1px solid #e0c36c; padding:4px;")
        self.warn.hide()
        self.stability_button = QtWidgets.QPushButton("Stability")
        self.stability_button.setToolTip("Bootstrap and leave-one-out: how often each cluster and each "
                                         "patient is found again (Quality tab)")
        self.refs_button = QtWidgets.QPushButton("Reference morphologies")
        self.refs_button.setToolTip("Place synthetic examples of the four conventional morphologies on the "
                                    "map (elastic distances to every patient, a background job) and say "
                                    "which each cluster lies nearest: a reference, not a diagnosis")
        self.references = None
        self.centre_button = QtWidgets.QPushButton("Centre → medoids")
        self.centre_button.setToolTip("Play the elastic path from the cohort's centre (its medoid: the patient "
                                      "with the smallest sum of elastic distances to all others) to each "
                                      "cluster's medoid, in the Geodesic tab (missing paths are computed in "
                                      "the background and stored)")
        self.scanner_frame = QtWidgets.QCheckBox("Scanner frame")
        self.scanner_frame.setToolTip("Draw the meshes as scanned; unchecked (default): every mesh moved onto "
                                      "the cohort's centre (its medoid) by the rigid alignment of the elastic "
                                      "matching, the centre ostium down and long axis up, so shapes compare by "
                                      "eye")
        for w in (self.auto_k, self.rule_box, self.k_spin, self.m_spin, QtWidgets.QLabel("Method:"),
                  self.method_box):
            bar.addWidget(w)
        self.covariates = CovariateTools(self)   # "Colour by" box and the Covariates page
        self.covariates.colour_changed.connect(self._recolour)
        bar.addWidget(self.covariates.colour_box)
        bar.addStretch(1)
        lay.addLayout(bar)
        bar2 = QtWidgets.QHBoxLayout()           # a second row keeps the tab narrow enough for a laptop
        for w in (self.save_button, self.dist_button, self.place_button, self.stability_button,
                  self.refs_button, self.centre_button, self.scanner_frame):
            bar2.addWidget(w)
        bar2.addStretch(1)
        bar2.addWidget(self.info, 1)
        lay.addLayout(bar2)
        lay.addWidget(self.warn)
        self.auto_k.toggled.connect(self._on_k_mode)
        self.rule_box.currentIndexChanged.connect(lambda _i: self.rerun() if self.auto_k.isChecked() else None)
        self.stability_button.clicked.connect(self.run_stability)
        self.refs_button.clicked.connect(self.show_references)
        self.centre_button.clicked.connect(self.show_centre_paths)
        self.scanner_frame.toggled.connect(lambda _on: self._draw_3d() if self.result is not None else None)
        self.k_spin.valueChanged.connect(lambda _v: self.rerun())
        self.m_spin.valueChanged.connect(lambda _v: self.rerun())
        self.method_box.currentIndexChanged.connect(self._on_method)
        self.save_button.clicked.connect(self.save_model)
        self.dist_button.clicked.connect(lambda: self.window_.start_distances())
        self.place_button.clicked.connect(self.place_selected)

        split = QtWidgets.QSplitter(QtCore.Qt.Horizontal)
        self.viewer = self.make_viewer(split)
        self.viewer.picked.connect(self._on_pick)
        split.addWidget(self.viewer)
        self.plot_tabs = QtWidgets.QTabWidget()
        self.figs = {}
        for name in ("MDS map", "Elbow", "Dendrogram", "Heat maps"):
            fig = Figure(figsize=(5, 4), dpi=90, layout="constrained")
            canvas = FigureCanvasQTAgg(fig)
            self.figs[name] = fig
            self.plot_tabs.addTab(canvas, name)
        self.table = QtWidgets.QTableWidget(0, 3)
        self.table.setHorizontalHeaderLabels(["Score", "K-means: median (95% of runs); mean",
                                              "Agglomerative"])
        self.table.horizontalHeader().setSectionResizeMode(QtWidgets.QHeaderView.ResizeToContents)
        self.table.verticalHeader().hide()
        self.table.setEditTriggers(QtWidgets.QAbstractItemView.NoEditTriggers)
        self.plot_tabs.addTab(self.table, "Quality")
        self.plot_tabs.addTab(self.covariates.page, "Covariates")
        self._stale: set = set()
        self.plot_tabs.currentChanged.connect(lambda _i: self._draw_current_plot())
        split.addWidget(self.plot_tabs)
        split.setSizes([560, 440])
        lay.addWidget(split, 1)

    # ---- data -----------------------------------------------------------------------------
    def set_project(self, project):
        self.result, self.D, self.ids, self.meshes, self.placed = None, None, [], {}, {}
        self.references = None
        self._motions = None
        self._dirty_params = False
        self._restored_camera = None
        super().set_project(project)

    def set_patient(self, pid):
        old = self.patient_id
        self.patient_id = pid
        if self.result is not None and pid != old:
            self._highlight()
            self._stale.add("MDS map")
            self._draw_current_plot()
        self.place_button.setEnabled(self._can_place())

    def refresh(self):
        self.viewer.clear()
        self.actors = {}
        self._motions = None                    # distances or meshes may have changed
        if self.project is None:
            self.result = None
            self.viewer.show_message("No project open.")
            self._clear_plots()
            return
        try:
            self.key, self.ids, self.D = self.project.complete_matrix()
            if len(self.ids) < 3:
                raise ValueError(f"only {len(self.ids)} patients have all their distances; "
                                 "the cohort map needs at least 3 (Jobs > Compute pairwise "
                                 "distances).")
        except Exception as exc:
            self.result = None
            self.viewer.show_message(user_message(exc))
            self._clear_plots()
            self.info.setText("")
            return
        self.meshes = {}
        for pid in self.ids:
            m = self.project.get_mesh(pid, "laa")
            if m is not None:
                self.meshes[pid] = m
        self.placed = dict(self.project.get_setting(PLACED_KEY, {}) or {})
        stored = None
        try:
            stored = self.project.latest_clustering()
        except Exception:
            LOG.exception("could not read the stored clustering")
        if stored and sorted(stored.get("ids", [])) == sorted(self.ids) and self._matches(stored):
            self.result = stored
            method = self.method
            self._set_controls_from(stored)
            if self._dirty_params:  # the restored method wins over the stored one
                self.method = method
                self.method_box.blockSignals(True)
                self.method_box.setCurrentIndex(1 if method == "agglomerative" else 0)
                self.method_box.blockSignals(False)
            self._draw_all()
        else:
            self.rerun()

    _dirty_params = False

    def _matches(self, stored: dict) -> bool:
        """True when a stored clustering has the K the (restored) controls ask for."""
        if not self._dirty_params:
            return True
        if int(stored.get("m", 2)) != self.m_spin.value():
            return False
        if self.auto_k.isChecked():
            return stored.get("k_method") == self.rule_box.currentData()
        return stored.get("k_method") == "user" and int(stored["k"]) == self.k_spin.value()

    def _block_controls(self, block: bool):
        """Silence (or restore) the clustering controls while they are set from code."""
        for w in (self.auto_k, self.rule_box, self.k_spin, self.m_spin, self.method_box):
            w.blockSignals(block)

    def _set_controls_from(self, result):
        self._block_controls(True)
        self.m_spin.setValue(int(result.get("m", 2)))
        self.auto_k.setChecked(result.get("k_method") != "user")
        j = self.rule_box.findData(result.get("k_method"))
        if j >= 0:
            self.rule_box.setCurrentIndex(j)
        self.k_spin.setEnabled(not self.auto_k.isChecked())
        self.rule_box.setEnabled(self.auto_k.isChecked())
        self.k_spin.setMaximum(max(2, len(self.ids) - 1))
        self.k_spin.setValue(int(result["k"]))
        method = result.get("method", self.method)
        self.method = "agglomerative" if method == "agglomerative" else "kmeans"
        self.method_box.setCurrentIndex(1 if self.method == "agglomerative" else 0)
        self._block_controls(False)

    def _on_k_mode(self, auto):
        self.k_spin.setEnabled(not auto)
        self.rule_box.setEnabled(auto)
        if not auto and self.result is not None and self.k_spin.value() == int(self.result["k"]):
            return  # same K, now fixed by the user: nothing to recompute until it changes
        self.rerun()

    def _on_method(self, index):
        self.method = "agglomerative" if index == 1 else "kmeans"
        if self.result is not None:
            self.result["method"] = self.method
            self._recolour()
            self._stale = {"MDS map", "Elbow", "Dendrogram", "Heat maps", "Quality", "Covariates"}
            self._draw_current_plot()
            self._update_info()
            self.window_.save_session()

    def rerun(self):
        """Re-run ``analyse`` with the K of the controls (fast: MDS + K-means on n points)."""
        if self.D is None or not self.ids:
            return
        from laa_core import analysis

        k = self.rule_box.currentData() if self.auto_k.isChecked() else int(self.k_spin.value())
        with self.busy_and_report("Clustering") as outcome:
            if not isinstance(k, str) and k > len(self.ids) - 1:
                raise ValueError(f"K = {k} is too large for {len(self.ids)} patients.")
            self.k_spin.setMaximum(max(2, len(self.ids) - 1))
            result = analysis.analyse(self.D, self.ids, k=k, m=int(self.m_spin.value()))
            result["key"] = self.key
            result["method"] = self.method
        if not outcome.ok:
            if self.result is None:
                self.viewer.show_message(user_message(outcome.error))
            return
        self.result = result
        if self.auto_k.isChecked():
            self.k_spin.blockSignals(True)
            self.k_spin.setValue(int(result["k"]))
            self.k_spin.blockSignals(False)
        self._draw_all()
        self.window_.save_session()

    def run_stability(self):
        """Bootstrap and leave-one-out stability of the clustering on screen, as a background job;
        the result goes into the clustering (Quality tab, reports)."""
        if self.result is None or self.D is None:
            return None
        result, D = dict(self.result), self.D.copy()

        def work(progress, cancel):
            from laa_core.analysis.stability import stability

            progress(0.0, "resampling the cohort")
            return stability(D, result, n_boot=100, seed=int(result.get("seed", 0)))

        from app.workers import ThreadJob

        job = ThreadJob("Cluster stability", work, kind="stability")
        job.finished.connect(lambda stab, ref=self.result: self._on_stability(ref, stab))
        self.window_.jobs.submit(job)
        return job

    def show_references(self):
        """Draw the reference morphologies on the map: from the project when computed for these
        patients, else computed as a background job (elastic distances, the project's preset)."""
        if self.result is None or self.project is None:
            return None
        from laa_core.analysis.references import stored_references

        rec = stored_references(self.project, self.result)
        if rec is not None:
            self._on_references(self.result, rec)
            return None
        from app.workers import ProcessJob

        # the engine (and the shape generator) use pymeshlab, which must not run in a thread beside
        # the GUI: a worker process builds the shapes, matches them and stores the record
        job = ProcessJob("Reference morphologies", "laa_core.analysis.references:compute_in_project",
                         args=(str(self.window_.project_dir), dict(self.result)), kind="references")
        job.finished.connect(lambda rec, ref=self.result: self._on_references(ref, rec))
        self.window_.jobs.submit(job)
        return job

    def show_centre_paths(self):
        """The paths from the cohort's centre to each cluster medoid in the Geodesic tab: read from
        the project when stored, else computed as a background job (and stored under the key)."""
        if self.result is None or self.project is None:
            return None
        from laa_core.analysis import centre_paths as cp

        result, D, method = dict(self.result), self.D.copy(), self.method
        with self.busy_and_report("Centre → medoids") as outcome:
            plan = cp.plan(self.project, result, method=method, D=D)
            if not plan["to_compute"]:          # every path is stored: read them here
                rec = cp.centre_paths(self.project, result, method=method, D=D)
        if not outcome.ok:
            return None
        if not plan["to_compute"]:
            self._on_centre_paths(rec)
            return None
        from app.workers import ProcessJob

        # the engine decimates with pymeshlab, which must not run in a thread beside the GUI: a process
        job = ProcessJob(f"Centre → medoids ({len(plan['to_compute'])} path(s))",
                         "laa_core.analysis.centre_paths:compute_in_project",
                         args=(str(self.window_.project_dir), result), kwargs={"method": method, "D": D},
                         kind="centre_paths")
        job.finished.connect(lambda _summary, ref=self.result: self._read_centre_paths(ref))
        self.window_.jobs.submit(job)
        self.status(f"Computing {len(plan['to_compute'])} path(s) from the cohort centre {plan['centre']} "
                    "to the cluster medoids (Jobs dock)")
        return job

    def _read_centre_paths(self, ref):
        """The job stored the missing paths: read them all from the project and show them."""
        if self.result is not ref or self.project is None:
            return
        from laa_core.analysis import centre_paths as cp

        with self.busy_and_report("Centre → medoids") as outcome:
            rec = cp.centre_paths(self.project, dict(self.result), method=self.method, D=self.D)
        if outcome.ok:
            self._on_centre_paths(rec)

    def _on_centre_paths(self, rec):
        if not rec:
            return
        panel = self.window_.panels["Geodesic"]
        self.window_.show_tab("Geodesic")
        panel.show_centre_paths(rec)
        self.status(f"Cohort centre {rec['centre']} to the medoid of each cluster: Geodesic tab.")

    def _on_references(self, ref, rec):
        from laa_core.analysis.references import family_label, nearest

        if self.result is not ref or not rec:
            return
        self.references = rec                   # the record: nearest() is redone for each clustering
        self._stale.add("MDS map")
        self._draw_current_plot()
        near = nearest(self._shown(), rec)
        self.status("Nearest conventional morphology (a reference, not a diagnosis): " + "; ".join(
            f"cluster {c} {family_label(v['family'])}" for c, v in near["clusters"].items()))

    def _reference_map(self) -> dict | None:
        """The reference shapes placed in the clustering on screen (None: not computed for it)."""
        if not self.references or self.result is None:
            return None
        if any(set(self.result["ids"]) - set(row) for row in self.references["distances"].values()):
            return None
        from laa_core.analysis.references import nearest

        return nearest(self._shown(), self.references)

    def _shown(self) -> dict:
        """The clustering on screen with the labels and medoids of the method shown."""
        from laa_core.analysis.pipeline import use_method

        return use_method(self.result, self.D, self.method)

    def _on_stability(self, ref, stab):
        if self.result is not ref or not stab:
            return                              # the clustering changed meanwhile: stale
        self.result["stability"] = stab
        self._stale.add("Quality")
        self._draw_current_plot()
        worst = min(stab["cluster"].values()) if stab.get("cluster") else None
        self.status("Stability computed" + (f": lowest cluster Jaccard {worst:.2f}" if worst is not None else "")
                    + " (Quality tab).")

    def save_model(self):
        if self.result is None or self.project is None:
            return
        try:  # saved with the labels and medoids of the method shown (placements and reports use them)
            run_id = self.project.save_clustering(self._shown())
        except Exception as exc:
            self.window_.show_error("Save clustering", exc)
            return
        self.result["run_id"] = run_id          # what is on screen is now the saved model (reports say so)
        self.status(f"Clustering saved as cohort model (run {run_id}, K = {self.result['k']}).")

    # ---- drawing --------------------------------------------------------------------------
    def labels(self) -> dict:
        return plots.labels_for(self.result, self.method) if self.result else {}

    def _clear_plots(self):
        self.warn.hide()
        for fig in self.figs.values():
            fig.clear()
            fig.canvas.draw_idle()
        self.table.setRowCount(0)

    def _draw_all(self):
        """Redraw the 3-D map and the visible plot; the other plots when their tab is shown."""
        self._draw_3d()
        self._stale = {"MDS map", "Elbow", "Dendrogram", "Heat maps", "Quality", "Covariates"}
        self._draw_current_plot()
        self._update_info()

    def current_plot(self) -> str:
        return self.plot_tabs.tabText(self.plot_tabs.currentIndex())

    def _draw_current_plot(self):
        name = self.current_plot()
        if self.result is None or name not in self._stale:
            return
        self._stale.discard(name)
        if name == "MDS map":
            self._draw_scatter()
        elif name == "Elbow":
            plots.draw_elbow(self.figs["Elbow"], self.result)
        elif name == "Dendrogram":
            plots.draw_dendrogram(self.figs["Dendrogram"], self.result)
        elif name == "Heat maps":
            plots.draw_heatmaps(self.figs["Heat maps"], self.result, self.D, self.ids, self.method)
        elif name == "Quality":
            rows = plots.quality_rows(self.result)
            self.table.setRowCount(len(rows))
            for r, row in enumerate(rows):
                for c, text in enumerate(row):
                    self.table.setItem(r, c, QtWidgets.QTableWidgetItem(text))
        elif name == "Covariates":
            self.covariates.draw(self.project, self.labels())

    def _update_info(self):
        from laa_core.analysis.choose_k import k_method_label

        counts = np.bincount(list(self.labels().values()))[1:]
        self.info.setText(f"{len(self.ids)} patients · K = {self.result['k']} "
                          f"({k_method_label(self.result)}) · sizes {', '.join(map(str, counts))}")
        self._update_warnings()
        self.place_button.setEnabled(self._can_place())

    def _update_warnings(self):
        """The warnings of the clustering shown, as the cohort report words them."""
        from laa_core.report.data import cohort_warnings

        warnings = []
        if self.result is not None and self.project is not None:
            try:
                warnings = cohort_warnings(self.project, self.result)
            except Exception:  # noqa: BLE001 - the view still works without its warnings
                LOG.exception("could not gather the clustering's warnings")
        self.warn.setText("<b>Warnings.</b> " + " ".join(html.escape(w) for w in warnings) if warnings else "")
        self.warn.setVisible(bool(warnings))

    def _recolour(self):
        labels = self.labels()
        import matplotlib.colors as mc

        colours = self.covariates.colours(self.project, {p: cluster_colour(c - 1) for p, c in labels.items()})
        for pid, actor in self.actors.items():
            if pid in labels:
                actor.GetProperty().SetColor(mc.to_rgb(colours[pid]))
        self.covariates.draw_legend(self.viewer)
        self.viewer.render()
        self._stale.add("MDS map")
        self._draw_current_plot()

    def _draw_scatter(self):
        if self.result is not None:
            plots.draw_scatter(self.figs["MDS map"], self.result, self.method,
                               selected=self.patient_id, placed=self.placed,
                               colours=self.covariates.map_colours, legend=self.covariates.legend,
                               references=self._reference_map())

    def _draw_3d(self):
        v = self.viewer
        v.clear()
        v.show_message("")
        self.actors = {}
        sizes = {pid: float(np.linalg.norm(np.ptp(m.verts, axis=0)))
                 for pid, m in self.meshes.items()}
        pos, scale = mds_layout(self.result, sizes)
        self.positions = pos
        self._prepare_orientation()
        labels = self.labels()
        colours = self.covariates.colours(self.project, {p: cluster_colour(c - 1) for p, c in labels.items()})
        for pid, m in self.meshes.items():
            if pid not in pos:
                continue
            pd = m.to_pyvista()
            pd.points = self._oriented(m, pid) + np.asarray(pos[pid])
            self.actors[pid] = v.add_mesh(pd, key=pid, color=colours[pid], specular=0.3)
        self.covariates.draw_legend(v)
        for pid, pl in self.placed.items():
            m = self.project.get_mesh(pid, "laa") if self.project else None
            if m is None or "position" not in pl:
                continue
            x = list(pl["position"]) + [0.0]
            centre = np.array([x[0] * scale, x[1] * scale, 0.0])
            pd = m.to_pyvista()
            pd.points = self._oriented(m, pid) + centre
            self.actors[pid] = v.add_mesh(pd, key=pid, color=NEW_COLOUR, specular=0.3)
            v.plotter.add_point_labels([centre + [0, -0.6 * sizes.get(pid, 30), 0]],
                                       [f"NEW {pid}"], font_size=12, text_color="black",
                                       shape_opacity=0.0, show_points=False, always_visible=True)
        v.plotter.add_text("Cohort map: LAA shapes at their MDS positions (click to select)",
                           font_size=9, color="#333333")
        v.plotter.view_xy()
        v.plotter.camera.Elevation(-30.0)  # a tilted look: the map stays readable, shapes get depth
        v.plotter.enable_parallel_projection()
        if self._restored_camera:
            v.set_camera(self._restored_camera)
            self._restored_camera = None
        else:
            v.plotter.reset_camera()
        self._highlight()
        v.render()

    #: the canonical frame's (x, y, z) onto the map's (x, up the screen, out of it): z (ostium ->
    #: centroid, the long axis) points up the map, so the ostium is at the bottom of each shape
    _MAP_FROM_FRAME = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

    def _prepare_orientation(self):
        """The rigid motions onto the cohort's centre (``laa_core.analysis.orientation``) for the
        common orientation: read from the stored pairs; those missing are computed once in the
        background (drawn in their own canonical frame meanwhile)."""
        if self.scanner_frame.isChecked() or self.project is None or self.D is None:
            return
        from laa_core.analysis import orientation as ori
        from laa_core.analysis.centre_paths import cohort_centre

        want = [p for p in self.meshes if p in self.positions] + [p for p in self.placed if p not in self.meshes]
        centre = cohort_centre(self.D, self.ids)
        if self._motions is None or self._motions["centre"] != centre:
            from laa_core.render import canonical_frame

            try:
                mot = ori.stored_motions(self.project, self.key, centre, want)
            except Exception:
                LOG.exception("could not read the stored alignments")
                mot = {}
            self._motions = {"centre": centre, "motions": mot, "frame": canonical_frame(self.meshes[centre])}
        missing = [p for p in want if p not in self._motions["motions"] and p not in self._motions.get("asked", ())]
        if missing and not self.window_.jobs.active("map_alignment"):
            self._motions.setdefault("asked", set()).update(missing)   # once: a failed job is not retried per redraw
            self._start_alignment(centre, missing)

    def _start_alignment(self, centre, missing):
        from app.workers import ProcessJob

        # the alignment decimates with pymeshlab, which must not run in a thread beside the GUI: a process
        job = ProcessJob(f"Align {len(missing)} LAA(s) to the cohort centre",
                         "laa_core.analysis.orientation:compute_in_project",
                         args=(str(self.window_.project_dir), self.key, centre, list(missing)), kind="map_alignment")
        job.finished.connect(lambda mot, c=centre: self._on_aligned(c, mot))
        self.window_.jobs.submit(job)
        return job

    def _on_aligned(self, centre, mot):
        if self._motions is None or self._motions["centre"] != centre or not mot:
            return
        self._motions["motions"].update(mot)
        if self.result is not None and not self.scanner_frame.isChecked():
            self._draw_3d()

    def _oriented(self, mesh, pid=None) -> np.ndarray:
        """Vertex positions (n, 3) mm centred at 0: in the scanner frame, or (default) moved onto
        the cohort's centre by the engine's rigid alignment and turned with the centre's canonical
        frame onto the map (ostium down); a mesh whose alignment is not there yet: its own frame."""
        if self.scanner_frame.isChecked():
            return mesh.verts - mesh.verts.mean(axis=0)
        mot = (self._motions or {}).get("motions", {}).get(pid)
        if mot is not None:
            from laa_core.analysis.orientation import map_vertices

            local = map_vertices(mesh, mot, self._motions["frame"])
        else:
            from laa_core.render import canonical_frame

            c, R = canonical_frame(mesh)
            local = (mesh.verts - c) @ R.T
        out = local @ self._MAP_FROM_FRAME.T
        return out - out.mean(axis=0)

    def _highlight(self):
        """The selected patient's mesh opaque and lit brighter; the others translucent."""
        for pid, actor in self.actors.items():
            prop = actor.GetProperty()
            sel = pid == self.patient_id
            prop.SetOpacity(1.0 if sel or not self.patient_id else 0.45)
            prop.SetAmbient(0.35 if sel else 0.0)
        self.viewer.render()

    # ---- interaction ----------------------------------------------------------------------
    def _on_pick(self, pid):
        self.window_.select_patient(pid)

    def _can_place(self) -> bool:
        if self.result is None or self.project is None or not self.patient_id:
            return False
        if self.patient_id in self.result.get("mds", {}):
            return False
        try:
            return self.project.get_patient(self.patient_id).state.get("laa", False)
        except Exception:
            return False

    def place_selected(self):
        """Place the selected patient (an LAA not in the cohort map) as a background job."""
        pid = self.patient_id
        if not self._can_place():
            self.window_.show_error("Place patient", "Select a patient that has an LAA mesh and is "
                                    "not yet in the cohort map.")
            return None
        if not self.project.latest_clustering():
            self.save_model()
        from app.workers import ProcessJob

        # the engine must not run in a thread beside the GUI (pymeshlab + torch corrupted the heap)
        job = ProcessJob(f"Place {pid}", "laa_core.analysis.placement:place_in_project",
                         args=(str(self.window_.project_dir), pid), kind="place")
        job.finished.connect(lambda res, pid=pid: self._on_placed(pid, res))
        self.window_.jobs.submit(job)
        return job

    def _on_placed(self, pid, result):
        keep = dict(result)  # JSON-safe: kept in the project for the map and the report
        self.placed[pid] = keep
        if self.project is not None:
            self.project.set_setting(PLACED_KEY, self.placed)
        self.status(f"{pid} placed: nearest cluster {keep.get('cluster')} "
                    f"(confidence {keep.get('confidence', 0):.2f})")
        if self.result is not None:
            self._draw_3d()
            self._stale.add("MDS map")
            self._draw_current_plot()

    # ---- session --------------------------------------------------------------------------
    def session_state(self) -> dict:
        st = {"method": self.method, "auto_k": self.auto_k.isChecked(), "rule": self.rule_box.currentData(),
              "scanner_frame": self.scanner_frame.isChecked(),
              "k": int(self.k_spin.value()), "m": int(self.m_spin.value()),
              "plot_tab": self.plot_tabs.currentIndex()}
        if self.result is not None and not self.viewer.closed:
            st["camera"] = self.viewer.camera()
        return st

    def restore_state(self, st: dict):
        self._block_controls(True)
        self.m_spin.setValue(int(st.get("m", 2)))
        self.auto_k.setChecked(bool(st.get("auto_k", True)))
        j = self.rule_box.findData(st.get("rule", "knee"))
        self.rule_box.setCurrentIndex(max(j, 0))
        self.rule_box.setEnabled(self.auto_k.isChecked())
        self.scanner_frame.blockSignals(True)
        self.scanner_frame.setChecked(bool(st.get("scanner_frame", False)))
        self.scanner_frame.blockSignals(False)
        self.k_spin.setEnabled(not self.auto_k.isChecked())
        self.k_spin.setMaximum(64)
        self.k_spin.setValue(int(st.get("k", 4)))
        self.method = "agglomerative" if st.get("method") == "agglomerative" else "kmeans"
        self.method_box.setCurrentIndex(1 if self.method == "agglomerative" else 0)
        self._block_controls(False)
        self.plot_tabs.setCurrentIndex(int(st.get("plot_tab", 0)))
        self._restored_camera = st.get("camera")
        self._dirty_params = True  # re-run with the restored K rather than the stored model
        self.mark_dirty()
