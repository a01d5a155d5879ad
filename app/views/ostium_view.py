"""Ostium tab: place the clipping plane on the atrium, check it on the CT, accept the LAA.

The atrium (translucent) with the plane: it moves only by its handles (the
sphere at the origin moves it, the arrow tilts it); a drag anywhere else turns
the camera. Six numeric fields for origin (mm) and normal (an origin far
outside the atrium is refused). Under the 3-D view, the CT resliced in the
plane (oblique MPR) and in two slices along the LAA's axis, with the atrium's
contour and the plane's trace, follow the plane live. Undo/redo (Ctrl+Z,
Ctrl+Shift+Z) step through the plane's edits; the state line says whether the
plane is the automatic proposal (with its confidence and reason), edited, or
stored. "Propose from the LAA tip" proposes again from one click on the tip.
A live preview of the clipped LAA (orange, off the GUI thread), re-meshed as
"Accept LAA" re-meshes it, so its measurements are the ones Accept stores;
"Accept LAA" stores the plane (source "user"), the re-meshed LAA and its
measurements. Works on an imported atrium mesh (no CT needed).
"""
from __future__ import annotations

import logging

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from app.views.panel import Panel
from app.views.slice_view import ObliqueSliceView
from app.workers import ThreadJob
from laa_core.measurements import MEASUREMENTS, format_measurements

LOG = logging.getLogger("laa_studio.ostium")
DEBOUNCE_MS = 250
WIDGET_HALF_SIZE_MM = 35.0
#: A typed origin farther than this (mm) outside the atrium's bounding box is refused.
MAX_OUTSIDE_MM = 30.0
LAA_COLOUR = "#f28e2b"


def boundary_polyline(laa):
    """The LAA's longest boundary loop as a closed pyvista line (its ostium contour), or None."""
    import pyvista as pv

    from laa_core.io.mesh_check import boundary_loops

    try:
        loops = boundary_loops(laa)
    except Exception:  # noqa: BLE001 - a pinched boundary: no contour drawn
        return None
    if not loops:
        return None
    loop = max(loops, key=len)
    pts = laa.verts[np.asarray(loop)]
    return pv.lines_from_points(np.vstack([pts, pts[:1]]))


class OstiumPanel(Panel):
    title = "Ostium"
    shows = frozenset({"atrium"})

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.atrium = None
        self.plane = None       # (origin (3,), normal (3,)) of the widget now
        self.proposal = None    # the automatic proposal (origin, normal)
        self._proposed = None   # (Plane with the proposal's meta, "automatic" | "from your click ..."): judged on its cut
        self.laa = None         # the previewed LAA (TriMesh)
        self.measurements = None
        self.widget = None
        self.scan = None
        self.history = []       # [(origin, normal, state text)], the plane's edits
        self.hpos = -1
        self.state = ""
        self.picking = False
        self._plane_actor = None
        self._gen = 0
        #: why the current plane's preview cut no LAA ('' when it did): Accept LAA is disabled
        self.no_laa_reason = ""
        self._preview_jobs = []
        self._laa_actor = None
        self._contour_actor = None
        self._build()
        self.debounce = QtCore.QTimer(self)
        self.debounce.setSingleShot(True)
        self.debounce.setInterval(DEBOUNCE_MS)
        self.debounce.timeout.connect(self.update_preview)

    def _build(self):
        lay = QtWidgets.QHBoxLayout(self)
        self.viewer = self.make_viewer(self)
        self.viewer.picked.connect(self._on_picked)
        left = QtWidgets.QVBoxLayout()
        left.addWidget(self.viewer, 3)
        row = QtWidgets.QHBoxLayout()
        self.slice_views = []
        for k in range(3):
            v = ObliqueSliceView(self)
            v.setObjectName(f"oblique-{k}")
            v.clicked.connect(self._on_slice_clicked)
            row.addWidget(v, 1)
            self.slice_views.append(v)
        left.addLayout(row, 2)
        lay.addLayout(left, 1)
        side = QtWidgets.QVBoxLayout()
        box = QtWidgets.QGroupBox("Ostium plane")
        form = QtWidgets.QGridLayout(box)
        self.origin_fields, self.normal_fields = [], []
        for r, name in enumerate("xyz"):
            o = QtWidgets.QDoubleSpinBox()
            o.setRange(-5000, 5000)
            o.setDecimals(1)
            o.setSuffix(" mm")
            o.setObjectName(f"origin-{name}")
            n = QtWidgets.QDoubleSpinBox()
            n.setRange(-1, 1)
            n.setDecimals(3)
            n.setSingleStep(0.05)
            n.setObjectName(f"normal-{name}")
            for f in (o, n):
                f.setKeyboardTracking(False)
                f.valueChanged.connect(self._on_fields)
                f.installEventFilter(self)  # Ctrl+Z in a field undoes the plane, not the field's text
            form.addWidget(QtWidgets.QLabel(f"origin {name}"), r, 0)
            form.addWidget(o, r, 1)
            form.addWidget(QtWidgets.QLabel(f"normal {name}"), r, 2)
            form.addWidget(n, r, 3)
            self.origin_fields.append(o)
            self.normal_fields.append(n)
        side.addWidget(box)
        hist = QtWidgets.QHBoxLayout()
        self.undo_button = QtWidgets.QPushButton("Undo")
        self.undo_button.setToolTip("Undo the last plane edit (Ctrl+Z)")
        self.undo_button.clicked.connect(self.undo)
        self.redo_button = QtWidgets.QPushButton("Redo")
        self.redo_button.setToolTip("Redo (Ctrl+Shift+Z)")
        self.redo_button.clicked.connect(self.redo)
        hist.addWidget(self.undo_button)
        hist.addWidget(self.redo_button)
        side.addLayout(hist)
        for keys, slot in (("Ctrl+Z", self.undo), ("Ctrl+Shift+Z", self.redo)):
            sc = QtGui.QShortcut(QtGui.QKeySequence(keys), self)
            sc.setContext(QtCore.Qt.WidgetWithChildrenShortcut)
            sc.activated.connect(slot)
        self.state_label = QtWidgets.QLabel("")
        self.state_label.setObjectName("plane-state")
        self.state_label.setWordWrap(True)
        self.state_label.setStyleSheet("font-weight:bold")
        side.addWidget(self.state_label)
        self.pick_button = QtWidgets.QPushButton("Propose from the LAA tip…")
        self.pick_button.setCheckable(True)
        self.pick_button.setToolTip("Then click once on the tip of the appendage in the 3-D view or on a CT slice")
        self.pick_button.toggled.connect(self._on_pick_mode)
        side.addWidget(self.pick_button)
        self.source_label = QtWidgets.QLabel("")
        self.source_label.setWordWrap(True)
        side.addWidget(self.source_label)
        mbox = QtWidgets.QGroupBox("LAA measurements (preview)")
        self.mform = QtWidgets.QFormLayout(mbox)
        self.measure_labels = {}
        for label, key, _unit, _nd in MEASUREMENTS:
            w = QtWidgets.QLabel("–")
            w.setObjectName(f"measure-{key}")
            self.measure_labels[label] = w
            self.mform.addRow(label, w)
        side.addWidget(mbox)
        self.preview_status = QtWidgets.QLabel("")
        self.preview_status.setWordWrap(True)
        self.preview_status.setStyleSheet("color:#555")
        side.addWidget(self.preview_status)
        self.reset_button = QtWidgets.QPushButton("Reset to proposal")
        self.reset_button.clicked.connect(self.reset_to_proposal)
        self.accept_button = QtWidgets.QPushButton("Accept LAA")
        self.accept_button.setStyleSheet("font-weight:bold")
        self.accept_button.clicked.connect(self.accept)
        side.addWidget(self.reset_button)
        side.addWidget(self.accept_button)
        side.addStretch(1)
        holder = QtWidgets.QWidget()
        holder.setLayout(side)
        holder.setFixedWidth(360)
        lay.addWidget(holder)
        self._enable(False)

    def eventFilter(self, obj, event):  # noqa: N802
        """In a plane field, Ctrl+Z / Ctrl+Shift+Z go to the plane's undo/redo (the field would take
        them for its own text: after typing a value, Ctrl+Z left the plane where it was)."""
        if event.type() == QtCore.QEvent.ShortcutOverride and obj in self.origin_fields + self.normal_fields:
            mods = event.modifiers() & (QtCore.Qt.ControlModifier | QtCore.Qt.ShiftModifier)
            if event.key() == QtCore.Qt.Key_Z and mods & QtCore.Qt.ControlModifier:
                event.ignore()
                return True   # not overridden: the panel's shortcut runs
        return super().eventFilter(obj, event)

    def _enable(self, on: bool):
        for w in self.origin_fields + self.normal_fields + [self.reset_button, self.accept_button,
                                                            self.pick_button]:
            w.setEnabled(on)
        self._update_accept_button()
        self._update_history_buttons()

    def _update_accept_button(self):
        """Accept LAA only for a plane whose preview cuts an LAA: the reason shows in its tooltip
        (and in the preview line); the accept would be refused with it."""
        on = self.reset_button.isEnabled() and not self.no_laa_reason
        self.accept_button.setEnabled(on)
        self.accept_button.setToolTip(
            f"Disabled: this plane does not cut an LAA ({self.no_laa_reason}). Move the plane onto the "
            "appendage's neck or use 'Propose from the LAA tip…'." if self.no_laa_reason else
            "Store this plane (user), its LAA and its measurements.")

    def _update_history_buttons(self):
        self.undo_button.setEnabled(self.hpos > 0)
        self.redo_button.setEnabled(0 <= self.hpos < len(self.history) - 1)

    # ---- loading --------------------------------------------------------------------------
    _load_gen = 0

    def refresh(self):
        self._gen += 1
        self._load_gen += 1
        v = self.viewer
        v.clear()
        self.widget = None
        self.pick_button.setChecked(False)
        self.plotter_widgets_clear()
        self.atrium, self.laa, self.plane, self.proposal, self._proposed = None, None, None, None, None
        self._laa_actor = self._contour_actor = self._plane_actor = None
        self.history, self.hpos, self.scan = [], -1, None
        self.no_laa_reason = ""
        self._set_state("")
        for sv in self.slice_views:
            sv.set_slice(None)
        self._enable(False)
        self._show_measurements(None)
        if self.project is None:
            v.show_message("No project open.")
            return
        if not self.patient_id:
            v.show_message("Select a patient in the list.")
            return
        atrium = self.project.get_mesh(self.patient_id, "atrium")
        if atrium is None:
            v.show_message(f"Patient {self.patient_id} has no atrium surface: accept a segmentation "
                           "(Segmentation tab) or use File > Import atrium mesh….")
            return
        self.atrium = atrium
        try:
            self.scan = self.project.get_scan(self.patient_id)
        except (OSError, ValueError) as exc:  # a damaged scan file: the 3-D view still works
            LOG.warning("scan of %s not readable: %s", self.patient_id, exc)
            self.scan = None
        v.show_message("")
        v.add_mesh(atrium, key="atrium", color="#c9ccd1", opacity=0.35, smooth_shading=True)
        v.plotter.add_text(f"Patient {self.patient_id}: move the plane by its handles (sphere, arrow); "
                           "the orange part is the LAA",
                           font_size=9, color="#222222")
        v.plotter.reset_camera()
        stored = self.project.get_plane(self.patient_id)
        if stored:
            self.source_label.setText(f"Stored plane ({stored.get('source', '?')}).")
            m = self.project.get_measurements(self.patient_id) or {}
            how = f"stored ({'automatic' if stored.get('source') == 'auto' else 'edited'})"
            if stored.get("source") == "auto" and m.get("plane_confidence") is not None:
                how += f", confidence {m['plane_confidence']:.2f}: {m.get('plane_reason', '')}"
            self.set_plane(stored["origin"], stored["normal"], how=how)
        else:
            self.source_label.setText("Proposing a plane…")
            self.propose()

    def plotter_widgets_clear(self):
        try:
            self.viewer.plotter.clear_plane_widgets()
        except Exception:
            pass

    def propose(self, then_apply: bool = True, apex=None):
        """Run ``propose_plane`` on the atrium in the background (from ``apex`` (3,) mm, a
        click on the LAA tip, when given)."""
        atrium, pid, gen = self.atrium, self.patient_id, self._load_gen

        def work(progress, cancel):
            from laa_core.surface import propose_plane

            progress(0.1, "finding the appendage")
            return propose_plane(atrium, apex=apex)

        def done(plane):
            if gen != self._load_gen or pid != self.patient_id:
                return
            o, n = np.asarray(plane.origin, float), np.asarray(plane.normal, float)
            self.proposal = (o, n)
            where = "from your click on the LAA tip" if apex is not None else "automatic"
            self._proposed = (plane, where)
            conf = (plane.meta or {}).get("confidence", 0.0)
            self.source_label.setText(f"Proposal {where} (confidence {conf:.2f} before its cut is judged): "
                                      f"{(plane.meta or {}).get('reason', '')}.")
            if then_apply:
                self.set_plane(o, n, how=f"automatic ({where}), judging the cut…")

        def failed(msg):
            if gen == self._load_gen and self.atrium is not None:
                self.source_label.setText("No automatic proposal: " + msg + ". Click 'Propose from the LAA "
                                          "tip…' and then the appendage's tip, or place the plane by hand.")
                if self.plane is None:
                    c = self.atrium.verts.mean(axis=0)
                    self.set_plane(c, (1.0, 0.0, 0.0), how="placeholder (no proposal): move it onto the neck")

        job = ThreadJob(f"Ostium proposal {pid}", work, kind="propose")
        job.finished.connect(done)
        job.failed.connect(failed)
        self.window_.jobs.submit(job)
        return job

    # ---- the plane ------------------------------------------------------------------------
    def set_plane(self, origin, normal, preview: bool = True, how: str = "edited (not accepted yet)",
                  record: bool = True):
        """Put the plane (widget, fields, slices) at ``origin`` (3,) mm with ``normal`` (3,);
        ``how`` is its state line ("automatic …", "edited …", "stored …"); ``record`` adds
        it to the undo history."""
        origin = np.asarray(origin, dtype=float).reshape(3)
        normal = np.asarray(normal, dtype=float).reshape(3)
        normal = normal / max(float(np.linalg.norm(normal)), 1e-12)
        self.plane = (origin, normal)
        if record:
            del self.history[self.hpos + 1:]
            self.history.append((origin.copy(), normal.copy(), how))
            self.hpos = len(self.history) - 1
        self._set_state(how)
        self._fields_from_plane()
        if self.widget is None:
            self._make_widget(origin, normal)
        else:
            self._place_widget(origin, normal)
        self._draw_plane(origin, normal)
        self._enable(True)
        self.viewer.render()
        if preview:
            self.debounce.start()

    def _set_state(self, how: str):
        self.state = how
        self.state_label.setText(f"Plane: {how}" if how else "")

    def undo(self):
        """Back to the previous plane of the history (no-op at its start)."""
        if self.hpos > 0:
            self.hpos -= 1
            o, n, how = self.history[self.hpos]
            self.set_plane(o, n, how=how, record=False)

    def redo(self):
        if 0 <= self.hpos < len(self.history) - 1:
            self.hpos += 1
            o, n, how = self.history[self.hpos]
            self.set_plane(o, n, how=how, record=False)

    def _place_widget(self, origin, normal):
        """Move the widget, its handles' box centred on the origin (so any typed origin is drawn)."""
        h = WIDGET_HALF_SIZE_MM
        self.widget.PlaceWidget([origin[0] - h, origin[0] + h, origin[1] - h, origin[1] + h,
                                 origin[2] - h, origin[2] + h])
        self.widget.SetOrigin(*origin)
        self.widget.SetNormal(*normal)

    def _draw_plane(self, origin, normal):
        """The plane as a translucent disc that cannot be grabbed (only the handles move it)."""
        import pyvista as pv

        p = self.viewer.plotter
        if self._plane_actor is not None:
            p.remove_actor(self._plane_actor, render=False)
        disc = pv.Disc(center=origin, inner=0, outer=WIDGET_HALF_SIZE_MM, normal=normal, c_res=64)
        self._plane_actor = p.add_mesh(disc, color="#5a99f2", opacity=0.35, pickable=False)
        self._plane_actor.SetPickable(False)

    def _make_widget(self, origin, normal):
        import vtk

        self._making_widget = True  # pyvista calls the callback once while creating the widget
        h = WIDGET_HALF_SIZE_MM
        bounds = [origin[0] - h, origin[0] + h, origin[1] - h, origin[1] + h,
                  origin[2] - h, origin[2] + h]
        try:
            w = self.viewer.plotter.add_plane_widget(
                self._on_widget, normal=tuple(normal), origin=tuple(origin), bounds=bounds,
                factor=1.0, color="#1f5fa8", interaction_event="end", implicit=True,
                outline_translation=False, normal_rotation=True)
        finally:
            self._making_widget = False
        # Only the handles (origin sphere, normal arrow) move the plane: its face is not drawn
        # by the widget (a drag on it would push the plane) but by a disc that cannot be picked.
        w.SetDrawPlane(False)
        # ... and not picked either: the widget still picks its face when it is not drawn (a
        # plain drag on the plane pushed it along its normal); a transparent face is never picked.
        w.GetPlaneProperty().SetOpacity(0.0)
        w.GetSelectedPlaneProperty().SetOpacity(0.0)
        w.ScaleEnabledOff()
        w.OutlineTranslationOff()
        w.GetOutlineProperty().SetOpacity(0.15)
        w.AddObserver(vtk.vtkCommand.EndInteractionEvent, lambda *_: w.SetDrawPlane(False), -1.0)
        self.widget = w

    _making_widget = False

    def _on_widget(self, normal, origin):
        """The plane widget moved (end of an interaction)."""
        if not self._making_widget and self.widget is not None:
            self.set_plane(origin, normal)

    def _fields_from_plane(self):
        o, n = self.plane
        for f, val in zip(self.origin_fields + self.normal_fields, list(o) + list(n)):
            f.blockSignals(True)
            f.setValue(float(val))
            f.blockSignals(False)

    def _on_fields(self, _value=None):
        o = np.array([f.value() for f in self.origin_fields])
        n = np.array([f.value() for f in self.normal_fields])
        if np.linalg.norm(n) < 1e-6:
            self.preview_status.setText("The normal cannot be zero.")
            return
        if self.atrium is not None:
            lo, hi = self.atrium.verts.min(axis=0), self.atrium.verts.max(axis=0)
            out = float(np.max(np.maximum(lo - o, o - hi)))
            if out > MAX_OUTSIDE_MM:
                self.preview_status.setText(f"That origin is {out:.0f} mm outside the atrium: refused "
                                            "(type a point on the LAA neck).")
                self._fields_from_plane()  # back to the current plane
                return
        self.set_plane(o, n)

    # ---- preview --------------------------------------------------------------------------
    def update_preview(self):
        """Clip and measure in the background with the current plane; newest result wins."""
        if self.atrium is None or self.plane is None:
            return None
        self._gen += 1
        gen, atrium = self._gen, self.atrium
        origin, normal = self.plane
        self.update_slices()
        self.preview_status.setText("clipping…")

        def work(progress, cancel):
            from laa_core.surface import Plane, clip_laa, measure_laa

            plane = Plane(origin, normal)
            laa = clip_laa(atrium, plane)  # re-meshed as Accept stores it: the same numbers
            return laa, measure_laa(laa, plane)

        job = ThreadJob("Ostium preview", work, kind="preview")
        job.finished.connect(lambda res, g=gen, pl=(origin, normal): self._on_preview(g, res, pl))
        job.failed.connect(lambda msg, g=gen: self._on_preview_failed(g, msg))
        self._preview_jobs = [j for j in self._preview_jobs if j.active] + [job]
        job.start()
        return job

    def update_slices(self):
        """Reslice the CT (if any) and the atrium at the current plane into the three views."""
        if self.atrium is None or self.plane is None:
            return
        from laa_core.surface.reslice import ostium_slices

        slices = ostium_slices(self.scan, self.atrium, *self.plane)
        for view, sl in zip(self.slice_views, slices):
            view.set_slice(sl)

    # ---- one click on the LAA tip -----------------------------------------------------------
    def _on_pick_mode(self, on: bool):
        self.picking = bool(on)
        if self.widget is not None:
            # the plane's handles would take a click on the tip (the normal's arrow often lies
            # over the appendage): they sleep while the click is awaited
            self.widget.SetEnabled(0 if on else 1)
        if on:
            self.preview_status.setText("Click once on the tip of the appendage in the 3-D view "
                                        "or on a CT slice.")

    def _on_picked(self, key):
        if not self.picking or key not in ("atrium", "laa") or self.viewer.last_pick_position is None:
            return
        point = self.viewer.pick_point(*self.viewer.last_pick_position)
        if point is not None:
            self.propose_from_tip(point)

    def _on_slice_clicked(self, point):
        """A click on a CT slice: in pick mode, the LAA tip at that point (3,) mm."""
        if self.picking and self.atrium is not None:
            self.propose_from_tip(point)

    def propose_from_tip(self, point):
        """Propose the plane again from a point (3,) mm on the LAA tip (a click)."""
        self.pick_button.setChecked(False)
        self.source_label.setText("Proposing from the LAA tip…")
        return self.propose(apex=np.asarray(point, float))

    def _on_preview(self, gen, res, plane):
        if gen != self._gen:
            return
        laa, m = res
        self.laa, self.measurements = laa, m
        self.no_laa_reason = ""
        self._update_accept_button()
        if self._proposed is not None and np.allclose(plane[0], self._proposed[0].origin) \
                and np.allclose(plane[1], self._proposed[0].normal):
            self._judge_proposal(m)
        p = self.viewer.plotter
        for a in (self._laa_actor, self._contour_actor):
            if a is not None:
                p.remove_actor(a, render=False)
        self._laa_actor = self.viewer.add_mesh(laa, key="laa", color=LAA_COLOUR, specular=0.3)
        line = boundary_polyline(laa)
        self._contour_actor = (p.add_mesh(line, color="#d62728", line_width=4,
                                          render_lines_as_tubes=True) if line is not None else None)
        self._show_measurements(m)
        self.preview_status.setText(f"LAA preview: {laa.n_verts} vertices.")
        self.viewer.render()

    def _judge_proposal(self, m):
        """Say what the import would say of the proposal, now that its cut is measured (``m``):
        :func:`laa_core.surface.ostium.assess_cut`, as ``laa-studio import-atrium`` judges it."""
        from laa_core.surface.ostium import assess_cut

        plane, where = self._proposed
        v = assess_cut(plane, m)
        if v["refused"]:
            what = "The automatic proposal" if where == "automatic" else f"The proposal {where}"
            self.source_label.setText(f"{what} is refused: {v['reason']}. Click 'Propose from the LAA tip…' and "
                                      "then the appendage's tip, or move the plane onto the neck by its handles.")
            how = f"{what[4:]} refused: give the LAA tip or move the plane"
        else:
            self.source_label.setText(f"Proposal {where} (confidence {v['confidence']:.2f}): {v['reason']}."
                                      + (" Unsure: check it on the CT slices, or use 'Propose from the LAA "
                                         "tip'." if v["unsure"] else ""))
            how = f"automatic ({where}, confidence {v['confidence']:.2f})"
        self._set_state(how)
        o, n, old = self.history[self.hpos] if self.hpos >= 0 else (None, None, "")
        if o is not None and np.allclose(o, plane.origin) and np.allclose(n, plane.normal) \
                and old.startswith("automatic"):
            self.history[self.hpos] = (o, n, how)

    def _on_preview_failed(self, gen, msg):
        if gen != self._gen:
            return
        self.laa, self.measurements = None, None
        p = self.viewer.plotter
        for a in (self._laa_actor, self._contour_actor):
            if a is not None:
                p.remove_actor(a, render=False)
        self._laa_actor = self._contour_actor = None
        self._show_measurements(None)
        self.no_laa_reason = str(msg).rstrip(".") or "the clip failed"
        self._update_accept_button()
        self.preview_status.setText(f"This plane does not cut an LAA: {self.no_laa_reason}. "
                                    "Accept LAA is off until it does.")
        self.viewer.render()

    def _show_measurements(self, m):
        rows = dict(format_measurements(m))
        for label, w in self.measure_labels.items():
            w.setText(rows.get(label, "–"))

    # ---- actions --------------------------------------------------------------------------
    def reset_to_proposal(self):
        if self.proposal is not None:
            self.set_plane(*self.proposal, how="automatic (back to the proposal)")
            return None
        self.source_label.setText("Proposing a plane…")
        return self.propose()

    def accept(self):
        """Clip the stored atrium with re-meshing and store plane (user), LAA and measurements
        (:func:`laa_core.pipeline.reclip`, as ``laa-studio clip`` does)."""
        if self.atrium is None or self.plane is None:
            return None
        pid = self.patient_id
        origin, normal = self.plane
        project_dir = str(self.window_.project_dir)

        def work(progress, cancel):
            from laa_core.pipeline import reclip

            progress(0.2, "clipping and re-meshing")
            return reclip(project_dir, pid, origin, normal, source="user")["measurements"]

        def done(m):
            self.status(f"LAA of {pid} accepted (volume {m.get('volume_ml', float('nan')):.2f} mL).")
            self.source_label.setText("Stored plane (user).")
            self._set_state("stored (edited and accepted)")
            self.window_.patient_changed.emit(pid, "laa")

        job = ThreadJob(f"Accept LAA {pid}", work, kind="accept-laa")
        job.finished.connect(done)
        self.window_.jobs.submit(job)
        return job

    def session_state(self) -> dict:
        if self.viewer.closed or self.atrium is None:
            return {}
        return {"camera": self.viewer.camera()}
