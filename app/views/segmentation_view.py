"""Segmentation tab: review and correct the left-atrium mask on axial/coronal/sagittal slices.

The scan and mask are re-oriented to LPS for display (radiological views,
see ``slice_view``); edits go through ``laa_core.segmentation.editing.MaskEditor``
(brush, erase, fill, region grow, keep largest, undo/redo with sparse diffs); a brush
stroke (press, move, release) is one undo step, and a circle shows the brush's size.
Importing a CT starts the CNN at once (``MainWindow.start_segmentation``, a worker
process; "Run CNN" runs it again); its progress shows in the info line and the
Jobs dock, and editing waits for it. "Accept segmentation" stores the corrected
mask (kind ``user``, in the scan's own geometry), marks it reviewed and meshes the
atrium surface for the Ostium tab (``laa_core.pipeline.accept_mask``).
The 3-D view shows the stored atrium surface while the mask is the stored one, else
a coarse surface of the current mask (``laa_core.segmentation.preview.mask_preview``,
recomputed off the GUI thread after each edit), with the crosshair position.
"""
from __future__ import annotations

import logging

import numpy as np
from PySide6 import QtCore, QtWidgets

from app.views.elided_label import ElidedLabel
from app.views.panel import Panel
from app.views.slice_view import MASK_COLOURS, ORIENTATIONS, SliceView
from app.workers import ThreadJob

LOG = logging.getLogger("laa_studio.segmentation")
PRESETS = (("Cardiac W600/L200", 600, 200), ("Soft tissue W400/L40", 400, 40),
           ("Lung W1500/L-600", 1500, -600))
TOOLS = ("Navigate", "Brush", "Erase", "Fill", "Region grow")
ATRIUM_COLOUR = "#d98880"
PREVIEW_DELAY_MS = 120  # edits closer together than this give one 3-D preview
SOURCES = {"user": "accepted mask", "model": "CNN mask", None: "no mask yet"}


def hex_colour(rgb) -> str:
    return "#%02x%02x%02x" % tuple(int(c) for c in rgb)


class SegmentationPanel(Panel):
    title = "Segmentation"
    shows = frozenset({"scan", "mask", "atrium"})

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        self.image = None        # LPS-oriented sitk image
        self.orig_code = None    # orientation code of the stored scan (to write the mask back)
        self.vol = None          # (nz, ny, nx) HU
        self.editor = None
        self.mask = None         # (nz, ny, nx) uint8, the array shown (editor's when editing)
        self.mask_kind = None
        self.cursor = (0, 0, 0)
        self._marker = None
        self._stroke_last = None   # (zyx, orientation) of the last dab of the stroke being drawn
        self._cnn_job = None       # the CNN job of the shown patient while it runs
        self._cnn_text = ""
        self.preview_actors = {}   # label -> actor of the 3-D mask preview
        self._preview_gen = 0
        self._preview_job = None
        self._preview_again = False
        self._camera_pid = None    # the patient the 3-D camera was last reset for
        self.preview_timer = QtCore.QTimer(self)
        self.preview_timer.setSingleShot(True)
        self.preview_timer.setInterval(PREVIEW_DELAY_MS)
        self.preview_timer.timeout.connect(self.update_preview)
        self._build()
        window.segmentation_started.connect(self._on_segmentation_started)

    # ---- layout ---------------------------------------------------------------------------
    def _build(self):
        lay = QtWidgets.QVBoxLayout(self)
        bar = QtWidgets.QHBoxLayout()
        self.preset_box = QtWidgets.QComboBox()
        self.preset_box.addItems([p[0] for p in PRESETS])
        self.preset_box.currentIndexChanged.connect(self._on_preset)
        self.opacity = QtWidgets.QSlider(QtCore.Qt.Horizontal)
        self.opacity.setRange(0, 100)
        self.opacity.setValue(40)
        self.opacity.setFixedWidth(110)
        self.opacity.valueChanged.connect(self._on_opacity)
        self.tool_box = QtWidgets.QComboBox()
        self.tool_box.addItems(TOOLS)
        self.tool_box.currentTextChanged.connect(lambda _t: self._update_brush_cursor())
        self.radius = QtWidgets.QSpinBox()
        self.radius.setRange(1, 30)
        self.radius.setValue(3)
        self.radius.setPrefix("r = ")
        self.radius.setSuffix(" vox")
        self.radius.valueChanged.connect(lambda _v: self._update_brush_cursor())
        self.label_box = QtWidgets.QComboBox()
        self.label_box.addItems(["1 atrial body", "2 appendage"])
        self.lo = QtWidgets.QSpinBox()
        self.hi = QtWidgets.QSpinBox()
        for s, v in ((self.lo, 150), (self.hi, 700)):
            s.setRange(-1024, 4000)
            s.setValue(v)
            s.setSuffix(" HU")
        self.lo.setToolTip("Region grow: lowest HU")
        self.hi.setToolTip("Region grow: highest HU")
        for w in (QtWidgets.QLabel("Window:"), self.preset_box, QtWidgets.QLabel("Mask opacity:"),
                  self.opacity, QtWidgets.QLabel("Tool:"), self.tool_box, self.radius,
                  self.label_box):
            bar.addWidget(w)
        bar.setSpacing(4)
        bar.addStretch(1)
        lay.addLayout(bar)
        bar2 = QtWidgets.QHBoxLayout()
        self.largest_button = QtWidgets.QPushButton("Keep largest")
        self.largest_button.clicked.connect(self.keep_largest)
        self.undo_button = QtWidgets.QPushButton("Undo")
        self.undo_button.clicked.connect(self.undo)
        self.redo_button = QtWidgets.QPushButton("Redo")
        self.redo_button.clicked.connect(self.redo)
        self.cnn_button = QtWidgets.QPushButton("Run CNN")
        self.cnn_button.clicked.connect(self.run_cnn)
        self.accept_button = QtWidgets.QPushButton("Accept segmentation")
        self.accept_button.setStyleSheet("font-weight:bold")
        self.accept_button.clicked.connect(self.accept)
        self.info = ElidedLabel("")  # long lines never widen the tab (the docks keep their width)
        self.info.setObjectName("segmentation-info")
        self.info.setStyleSheet("color:#444")
        for w in (self.lo, self.hi, self.largest_button, self.undo_button, self.redo_button,
                  self.cnn_button, self.accept_button):
            bar2.addWidget(w)
        bar2.setSpacing(4)
        bar2.addSpacing(10)
        bar2.addWidget(self.info, 1)
        lay.addLayout(bar2)
        grid = QtWidgets.QGridLayout()
        self.views = {}
        for k, o in enumerate(ORIENTATIONS):
            v = SliceView(o, self)
            v.clicked.connect(lambda zyx, v=v: self._on_click(v, zyx))
            v.dragged.connect(lambda zyx, v=v: self._on_drag(v, zyx))
            v.released.connect(self._on_release)
            v.scrolled.connect(lambda step, o=o: self._on_scroll(o, step))
            self.views[o] = v
            grid.addWidget(v, k // 2, k % 2)
        self.viewer = self.make_viewer(self)
        grid.addWidget(self.viewer, 1, 1)
        for k in range(2):
            grid.setColumnStretch(k, 1)
            grid.setRowStretch(k, 1)
        lay.addLayout(grid, 1)
        self._enable_edit(False)

    def keyPressEvent(self, event):  # noqa: N802
        """Ctrl+Z undo, Ctrl+Shift+Z (or Ctrl+Y) redo, from any child without its own use."""
        ctrl = bool(event.modifiers() & QtCore.Qt.ControlModifier)
        shift = bool(event.modifiers() & QtCore.Qt.ShiftModifier)
        if ctrl and event.key() == QtCore.Qt.Key_Z:
            (self.redo if shift else self.undo)()
            event.accept()
        elif ctrl and event.key() == QtCore.Qt.Key_Y:
            self.redo()
            event.accept()
        else:
            super().keyPressEvent(event)

    def _enable_edit(self, on: bool):
        for w in (self.largest_button, self.undo_button, self.redo_button, self.accept_button,
                  self.tool_box):
            w.setEnabled(on)
        self._update_brush_cursor()

    @property
    def editing_allowed(self) -> bool:
        """Edits need a mask and wait for the CNN of this patient to finish."""
        return self.editor is not None and self._cnn_job is None

    def _update_brush_cursor(self):
        """The brush circle on the slices: the brush's radius in mm (the editor's unit)."""
        radius_mm = None
        if self.image is not None and self.tool() in ("Brush", "Erase"):
            radius_mm = self.radius.value() * min(self.image.GetSpacing())
        for v in getattr(self, "views", {}).values():
            v.set_brush(radius_mm)

    # ---- loading --------------------------------------------------------------------------
    def refresh(self):
        import SimpleITK as sitk

        self.viewer.clear()
        self._marker = None
        self.preview_actors = {}
        self._preview_gen += 1
        self.image = self.vol = self.mask = self.editor = None
        self._stroke_last = None
        self._watch_cnn(self.window_.segmentation_job(self.patient_id) if self.patient_id else None)
        self._enable_edit(False)
        self.cnn_button.setEnabled(False)
        for v in self.views.values():
            v.set_volume(None, (1, 1, 1))
        if self.project is None or not self.patient_id:
            self.viewer.show_message("No project open." if self.project is None
                                     else "Select a patient in the list.")
            self.info.setText("")
            return
        scan = self.project.get_scan(self.patient_id)
        if scan is None:
            self.viewer.show_message(f"Patient {self.patient_id} has no CT scan: use File > "
                                     "Import CT… (or drop a CT file on the window).")
            self.info.setText("")
            self._show_surface()
            return
        self.orig_code = sitk.DICOMOrientImageFilter.GetOrientationFromDirectionCosines(
            scan.GetDirection())
        self.image = sitk.DICOMOrient(scan, "LPS")
        self.vol = sitk.GetArrayFromImage(self.image)
        self.cnn_button.setEnabled(self._cnn_job is None)
        mask, kind = None, None
        for k in ("user", "model"):
            m = self.project.get_mask(self.patient_id, k)
            if m is not None:
                mask, kind = m, k
                break
        if mask is not None:
            mask_arr = sitk.GetArrayFromImage(sitk.DICOMOrient(mask, "LPS")).astype(np.uint8)
        else:
            mask_arr = np.zeros(self.vol.shape, np.uint8)
        self.mask_kind = kind
        self._start_editor(mask_arr)
        self.cursor = tuple(int(s // 2) for s in self.vol.shape)
        sp = self.image.GetSpacing()
        for v in self.views.values():
            v.set_volume(self.vol, (sp[2], sp[1], sp[0]), self.mask)
            v.set_cursor(self.cursor)
        self._on_preset(self.preset_box.currentIndex())
        self._on_opacity(self.opacity.value())
        self._update_info()
        self._show_surface()

    def _start_editor(self, mask_arr):
        from laa_core.segmentation.editing import MaskEditor

        self.editor = MaskEditor(mask_arr)
        self.mask = self.editor.mask
        self._enable_edit(self._cnn_job is None)

    def _on_patient_changed(self, pid, what: str):
        if what == "atrium" and pid == self.patient_id and self.image is not None and not self._dirty:
            self._show_surface()  # a new surface: keep the slices, the edits and their history
        else:
            super()._on_patient_changed(pid, what)

    @property
    def edited(self) -> bool:
        """True when the mask shown differs from the stored one (CNN or accepted)."""
        return self.editor is not None and self.editor.modified

    def _update_info(self):
        if self._cnn_job is not None:
            self.info.setText(self._cnn_text or "CNN segmentation starting…")
            return
        if self.mask is None:
            return
        sp = np.prod(self.image.GetSpacing()) / 1000.0
        body = float((self.mask == 1).sum() * sp)
        laa = float((self.mask == 2).sum() * sp)
        src = SOURCES[self.mask_kind]
        if self.edited:
            since = {"model": "since the CNN", "user": "since it was accepted", None: ""}[self.mask_kind]
            src = f"{src}, edited {since} (not accepted yet)".replace("  ", " ").replace(
                "no mask yet, edited", "painted mask")
        self.info.setText(f"{src} · atrial body {body:.1f} mL · appendage {laa:.1f} mL · "
                          f"voxel {self.cursor}")

    def _show_surface(self):
        """The stored atrium surface while the mask is the stored one, else the mask preview."""
        v = self.viewer
        atrium = None
        if self.project is not None and self.patient_id and not self.edited:
            atrium = self.project.get_mesh(self.patient_id, "atrium")
        if atrium is None:
            if self.mask is not None and self.mask.any():
                if not self.preview_actors:
                    self._clear_3d()
                    v.plotter  # noqa: B018 - made now, so it is shown before the preview comes
                    v.show_message("Meshing the current mask for the 3-D view…")
                self.update_preview()
                return
            self._clear_3d()
            if self._cnn_job is not None:
                v.show_message("The CNN is segmenting the scan: its mask shows here when it is done.")
            else:
                v.show_message("No mask yet: run the CNN or paint the atrium; Accept segmentation "
                               "meshes it." if self.image is not None else v.message.text())
            return
        self._preview_gen += 1  # a preview still computing is not shown over the surface
        self.preview_timer.stop()
        self._clear_3d()
        self._has_surface = self._showing_atrium = True
        v.show_message("")
        v.add_mesh(atrium, color=ATRIUM_COLOUR, opacity=0.55, specular=0.4)
        v.plotter.add_text("Atrium surface (accepted)", font_size=9, color="#222222")
        self._reset_camera_once()
        self._update_marker()

    def _clear_3d(self):
        self.viewer.clear()
        self._marker = None
        self.preview_actors = {}
        self._has_surface = self._showing_atrium = False

    _showing_atrium = False  # the stored atrium surface is drawn (the mask is the stored one)

    def _wants_preview(self) -> bool:
        return self.mask is not None and self.image is not None and not self.viewer.closed and (
            self.edited or not self._showing_atrium)

    def _reset_camera_once(self):
        """Frame the scene when the patient changes, not after every edit."""
        if self._camera_pid != self.patient_id:
            self.viewer.plotter.reset_camera()
            self._camera_pid = self.patient_id

    # ---- 3-D preview of the mask ------------------------------------------------------------
    def schedule_preview(self):
        """Recompute the 3-D preview soon (edits in quick succession give one)."""
        self.preview_timer.start()

    def update_preview(self):
        """Mesh the current mask coarsely off the GUI thread; the newest result is drawn."""
        if not self._wants_preview():
            return None
        if self._preview_job is not None and self._preview_job.active:
            self._preview_again = True  # one at a time: the next starts when this one ends
            return self._preview_job
        self._preview_gen += 1
        gen, mask, image = self._preview_gen, self.mask.copy(), self.image

        def work(progress, cancel):
            from laa_core.segmentation.preview import mask_preview

            return mask_preview(mask, image)

        job = ThreadJob("Mask preview", work, kind="mask-preview")
        job.finished.connect(lambda res, g=gen: self._on_preview(g, res))
        job.failed.connect(lambda msg: LOG.warning("mask preview failed: %s", msg))
        job.state_changed.connect(self._on_preview_state)
        self._preview_job = job
        self._preview_again = False
        job.start()
        return job

    def _on_preview_state(self, state):
        if state in ("done", "failed", "cancelled") and self._preview_again:
            self._preview_again = False
            QtCore.QTimer.singleShot(0, self.update_preview)

    def _on_preview(self, gen, surfaces):
        if gen != self._preview_gen or not self._wants_preview():
            return
        self._clear_3d()
        v = self.viewer
        if not surfaces:
            v.show_message("The mask is empty: run the CNN or paint the atrium.")
            return
        v.show_message("")
        for label, mesh in surfaces.items():
            colour = hex_colour(MASK_COLOURS.get(label, (180, 180, 180)))
            self.preview_actors[label] = v.add_mesh(mesh, color=colour, opacity=0.8,
                                                    smooth_shading=False)
        state = "edited, not accepted" if self.edited else "not accepted"
        v.plotter.add_text(f"Current mask ({state}): coarse preview", font_size=9,
                           color="#222222")
        self._has_surface = True
        self._reset_camera_once()
        self._update_marker()
        v.render()

    _has_surface = False

    def _update_marker(self):
        if self.image is None or self.viewer.closed or not self._has_surface:
            return
        import pyvista as pv

        z, y, x = self.cursor
        p = np.array(self.image.TransformIndexToPhysicalPoint((int(x), int(y), int(z))))
        if self._marker is not None:
            self.viewer.plotter.remove_actor(self._marker, render=False)
        self._marker = self.viewer.add_mesh(pv.Sphere(radius=2.5, center=p), color="#1f77b4",
                                            smooth_shading=True)
        self.viewer.render()

    # ---- navigation -----------------------------------------------------------------------
    def set_cursor(self, zyx):
        if self.vol is None:
            return
        zyx = tuple(int(np.clip(c, 0, s - 1)) for c, s in zip(zyx, self.vol.shape))
        self.cursor = zyx
        for v in self.views.values():
            v.set_cursor(zyx)
        self._update_info()
        self._update_marker()

    def _on_scroll(self, orientation, step):
        from app.views.slice_view import axis_of

        c = list(self.cursor)
        c[axis_of(orientation)] += step
        self.set_cursor(c)

    def _on_preset(self, index):
        _, w, lvl = PRESETS[index]
        for v in self.views.values():
            v.width_hu, v.level_hu = float(w), float(lvl)
            v.update_image()

    def _on_opacity(self, value):
        for v in self.views.values():
            v.opacity = value / 100.0
            v.update_image()

    # ---- editing --------------------------------------------------------------------------
    def tool(self) -> str:
        return self.tool_box.currentText() if self.editor is not None else "Navigate"

    def _on_click(self, view, zyx):
        tool = self.tool()
        if tool == "Navigate":
            self.set_cursor(zyx)
            return
        if not self.editing_allowed:
            self.status("Editing waits for the CNN segmentation of this patient to finish.")
            return
        if tool in ("Brush", "Erase"):  # press: a stroke begins (one undo step until release)
            self.editor.begin_stroke(f"{tool} r={self.radius.value()}")
            self._stroke_last = (tuple(int(c) for c in zyx), view.orientation)
        self.apply_tool(tool, zyx, view.orientation)

    def _on_drag(self, view, zyx):
        if self.tool() in ("Brush", "Erase") and self._stroke_last is not None:
            last, orientation = self._stroke_last
            if orientation != view.orientation:
                return
            # dabs along the segment from the last position, every half radius: no gaps
            a, b = np.asarray(last, float), np.asarray(zyx, float)
            n = int(np.ceil(np.abs(b - a).max() / max(self.radius.value() / 2.0, 1.0)))
            for t in np.linspace(0.0, 1.0, n + 1)[1:]:
                self.apply_tool(self.tool(), np.round(a + t * (b - a)), orientation, stroke=True)
            self._stroke_last = (tuple(int(c) for c in zyx), orientation)
            self._refresh_slices()
        elif self.tool() == "Navigate":
            self.set_cursor(zyx)

    def _on_release(self):
        """The end of a brush stroke: its dabs become one undo step; the 3-D preview follows."""
        if self._stroke_last is None or self.editor is None:
            return
        self._stroke_last = None
        self.editor.end_stroke()
        self._mask_changed()

    def label_value(self) -> int:
        return self.label_box.currentIndex() + 1

    def apply_tool(self, tool, zyx, orientation: str | None = None, stroke: bool = False) -> int:
        """Apply an editing tool at voxel ``zyx`` (z, y, x) of the LPS-oriented volume.

        Brush, erase and fill work in the slice of the view clicked (``orientation``);
        region grow in 3-D. Returns the number of voxels changed. ``stroke``: a dab of the
        stroke being drawn (the slices are redrawn by the caller, the rest on release).
        """
        if not self.editing_allowed:
            return 0
        from app.views.slice_view import axis_of

        zyx = tuple(int(v) for v in zyx)
        axis = axis_of(orientation) if orientation else None
        sp = self.image.GetSpacing()
        spacing_zyx = (sp[2], sp[1], sp[0])
        try:
            if tool == "Brush":
                n = self.editor.brush(zyx, self.radius.value(), self.label_value(), axis=axis,
                                      spacing_zyx=spacing_zyx)
            elif tool == "Erase":
                n = self.editor.erase(zyx, self.radius.value(), axis=axis, spacing_zyx=spacing_zyx)
            elif tool == "Fill":
                n = self.editor.fill(zyx, self.label_value(), axis=axis)
            elif tool == "Region grow":
                n = self.editor.region_grow(zyx, self.vol, self.lo.value(), self.hi.value(),
                                            value=self.label_value())
            else:
                return 0
        except Exception as exc:
            self.window_.show_error(f"{tool}", exc)
            return 0
        if not stroke:
            self._refresh_slices() if self.editor.in_stroke else self._mask_changed()
        return int(n or 0)

    def keep_largest(self):
        if self.editing_allowed:
            try:
                self.editor.keep_largest()
            except Exception as exc:
                self.window_.show_error("Keep largest", exc)
            self._mask_changed()

    def undo(self):
        if self.editing_allowed:
            self._stroke_last = None
            self.editor.undo()
            self._mask_changed()

    def redo(self):
        if self.editing_allowed:
            self._stroke_last = None
            self.editor.redo()
            self._mask_changed()

    def _refresh_slices(self):
        self.mask = self.editor.mask
        for v in self.views.values():
            v.mask = self.mask
            v.update_image()

    def _mask_changed(self):
        """After an edit (a stroke's end, a fill, undo...): slices, info line, 3-D preview."""
        self._refresh_slices()
        self._update_info()
        self._show_surface() if not self.edited else self.schedule_preview()

    # ---- jobs -----------------------------------------------------------------------------
    def run_cnn(self):
        """Segment the scan with the CNN in a worker process (stores mask kind 'model')."""
        if self.image is None:
            return None
        if self.edited and not self.window_.ask(
                "Run CNN", "The CNN's mask will replace your edits of this mask. Run it?"):
            return None
        return self.window_.start_segmentation(self.patient_id)

    def _on_segmentation_started(self, pid, job):
        if pid == self.patient_id:
            self._watch_cnn(job)
            self._enable_edit(False)
            self.cnn_button.setEnabled(False)
            self._update_info()
            if self.image is not None and not self.edited and not (self.mask is not None
                                                                     and self.mask.any()):
                self._show_surface()

    def _watch_cnn(self, job):
        """Follow the CNN job of the shown patient in the info line (None: no job)."""
        old, self._cnn_job = self._cnn_job, (job if job is not None and job.active else None)
        if old is not None and old is not job:
            for sig, slot in ((old.progress, self._on_cnn_progress),
                              (old.state_changed, self._on_cnn_state)):
                try:
                    sig.disconnect(slot)
                except (RuntimeError, TypeError):
                    pass
        if self._cnn_job is not None and old is not job:
            self._cnn_text = "CNN segmentation running…"
            self._cnn_job.progress.connect(self._on_cnn_progress)
            self._cnn_job.state_changed.connect(self._on_cnn_state)

    def _on_cnn_progress(self, fraction, eta, message):
        from laa_core.system import format_eta

        parts = [f"CNN segmentation running: {100 * fraction:.0f} %", message, format_eta(eta)]
        self._cnn_text = " · ".join(p for p in parts if p)
        self._update_info()

    def _on_cnn_state(self, state):
        if state in ("done", "failed", "cancelled"):
            self._watch_cnn(None)
            # done: the window's patient_changed(pid, "mask") reloads the mask
            if state != "done":
                self._enable_edit(self.editor is not None)
                self.cnn_button.setEnabled(self.image is not None)
                self._update_info()
            if state == "cancelled":
                self.status("CNN segmentation cancelled: the stored mask is unchanged "
                            "(Run CNN starts it again).")

    def current_mask_image(self):
        """The displayed mask as a uint8 sitk.Image in the stored scan's own geometry."""
        import SimpleITK as sitk

        img = sitk.GetImageFromArray(np.ascontiguousarray(self.mask, dtype=np.uint8))
        img.CopyInformation(self.image)
        return sitk.DICOMOrient(img, self.orig_code) if self.orig_code else img

    def accept(self):
        """Store the mask as reviewed (kind 'user') and mesh the atrium surface (background)."""
        if self.mask is None or self.image is None:
            return None
        if not (self.mask > 0).any():
            self.window_.show_error("Accept segmentation", "The mask is empty: run the CNN or "
                                    "paint the atrium first.")
            return None
        pid, mask_img = self.patient_id, self.current_mask_image()
        project_dir = str(self.window_.project_dir)

        def work(progress, cancel):
            from laa_core.pipeline import accept_mask

            progress(0.3, "storing the mask and meshing the atrium surface")
            return accept_mask(project_dir, pid, mask_img)["atrium"].n_verts

        edits_at = self.editor.revision

        def done(n):
            self.mask_kind = "user"
            if self.editor is not None and self.editor.revision == edits_at:
                self.editor.mark_saved()  # the mask shown is the one stored now
            self._update_info()
            self.status(f"Segmentation of {pid} accepted; atrium surface with {n} vertices.")
            self.window_.patient_changed.emit(pid, "atrium")

        job = ThreadJob(f"Accept segmentation {pid}", work, kind="accept-seg")
        job.finished.connect(done)
        self.window_.jobs.submit(job)
        return job

    def session_state(self) -> dict:
        return {"preset": self.preset_box.currentIndex(), "opacity": self.opacity.value()}

    def restore_state(self, st: dict):
        self.preset_box.setCurrentIndex(int(st.get("preset", 0)))
        self.opacity.setValue(int(st.get("opacity", 40)))
