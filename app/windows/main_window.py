"""The main window: menus, patient list, tab panels, jobs dock, status bar, session."""
from __future__ import annotations

import contextlib
import logging
import re
import time
from pathlib import Path
from types import SimpleNamespace

from PySide6 import QtCore, QtGui, QtWidgets

from app import core_api
from app.settings import app_settings
from app.views.jobs_panel import JobsPanel
from app.workers import JobManager, ThreadJob
from laa_core.cohort.store import Project
from laa_core.errors import Cancelled
from laa_core.system import add_recent_project, recent_projects

LOG = logging.getLogger("laa_studio")

STATE_COLUMNS = (("scan", "Scan", "CT scan imported"),
                 ("reviewed", "Seg.", "segmentation reviewed"),
                 ("plane", "Ostium", "ostium plane placed"),
                 ("laa", "LAA", "LAA mesh ready"),
                 ("distances", "Dist.", "elastic distances to the cohort done"))
TAB_NAMES = ("Patient", "Segmentation", "Ostium", "Cohort", "Geodesic")
#: The ``what`` of ``MainWindow.patient_changed``: which stored data of a patient changed.
CHANGES = ("scan", "mask", "atrium", "laa", "distances", "covariates")
SESSION_KEY = "gui.session"
PENDING_KEY = "gui.pending_jobs"


class MainWindow(QtWidgets.QMainWindow):
    """LAA Studio's window. ``open_project(path)`` / ``close_project()`` drive it."""

    project_changed = QtCore.Signal(object)
    patient_selected = QtCore.Signal(object)
    #: (patient id, or None for the whole cohort; one of CHANGES): stored data changed.
    patient_changed = QtCore.Signal(object, str)
    #: (patient id, job): the CNN started on a patient's scan (``start_segmentation``).
    segmentation_started = QtCore.Signal(str, object)

    def __init__(self, parent=None, ask=None):
        super().__init__(parent)
        self.setWindowTitle("LAA Studio")
        self.resize(1400, 900)
        self.setAcceptDrops(True)
        self.project = None
        self.project_dir: Path | None = None
        self.demo = False
        self.patient_id: str | None = None
        self.jobs = JobManager(self)
        self.jobs.job_ended.connect(self._on_job_ended)
        self._interrupted = set()  # jobs stopped by closing the project: still pending
        self._segmenting: dict = {}  # patient id -> its CNN job (while it runs)
        # weights trained in this session, used by 'Run CNN' (None: the installed ones)
        self.segmenter_weights: str | None = None
        self.last_error: str | None = None
        self.error_box: QtWidgets.QMessageBox | None = None
        self.last_warning: str | None = None
        self.warning_box: QtWidgets.QMessageBox | None = None
        # ask(title, text) -> bool: a yes/no question (tests replace it)
        self.ask = ask or self._ask_dialog
        self._closing = False
        self._restoring = False
        self._build_panels()
        self._build_patient_dock()
        self._build_jobs_dock()
        self._build_menus()
        self.statusBar().showMessage("Open a project (File > Open project…) or run with --demo.")
        self._update_title()

    # ---- construction ----------------------------------------------------------------------
    def _build_panels(self):
        from app.views.cohort_view import CohortPanel
        from app.views.geodesic_view import GeodesicPanel
        from app.views.ostium_view import OstiumPanel
        from app.views.patient_view import PatientPanel
        from app.views.segmentation_view import SegmentationPanel

        self.tabs = QtWidgets.QTabWidget()
        self.tabs.setDocumentMode(True)
        self.panels = {
            "Patient": PatientPanel(self), "Segmentation": SegmentationPanel(self),
            "Ostium": OstiumPanel(self), "Cohort": CohortPanel(self),
            "Geodesic": GeodesicPanel(self),
        }
        for name in TAB_NAMES:
            self.tabs.addTab(self.panels[name], name)
        self.tabs.currentChanged.connect(lambda _i: self.save_session())
        self.setCentralWidget(self.tabs)
        self.patient_changed.connect(lambda _pid, _what: self.refresh_patients())

    def _build_patient_dock(self):
        self.patient_list = QtWidgets.QTreeWidget()
        self.patient_list.setObjectName("patient-list")
        self.patient_list.setHeaderLabels(["Patient"] + [c[1] for c in STATE_COLUMNS])
        for k, c in enumerate(STATE_COLUMNS):
            self.patient_list.headerItem().setToolTip(k + 1, c[2])
        self.patient_list.setRootIsDecorated(False)
        self.patient_list.setAlternatingRowColors(True)
        self.patient_list.setUniformRowHeights(True)
        self.patient_list.setTextElideMode(QtCore.Qt.ElideMiddle)  # IDs past the cap
        header = self.patient_list.header()
        header.setStretchLastSection(False)
        header.setSectionResizeMode(QtWidgets.QHeaderView.ResizeToContents)
        header.setSectionResizeMode(0, QtWidgets.QHeaderView.Stretch)
        self._fit_patient_list([])
        self.patient_list.itemSelectionChanged.connect(self._on_list_selection)
        dock = QtWidgets.QDockWidget("Patients", self)
        dock.setObjectName("dock-patients")
        dock.setFeatures(QtWidgets.QDockWidget.DockWidgetMovable)
        dock.setWidget(self.patient_list)
        self.addDockWidget(QtCore.Qt.LeftDockWidgetArea, dock)
        self.resizeDocks([dock], [330], QtCore.Qt.Horizontal)

    def _build_jobs_dock(self):
        self.jobs_panel = JobsPanel(self.jobs)
        dock = QtWidgets.QDockWidget("Jobs", self)
        dock.setObjectName("dock-jobs")
        dock.setFeatures(QtWidgets.QDockWidget.DockWidgetMovable
                         | QtWidgets.QDockWidget.DockWidgetClosable)
        dock.setWidget(self.jobs_panel)
        self.addDockWidget(QtCore.Qt.BottomDockWidgetArea, dock)
        self.jobs_dock = dock
        self.jobs_panel.rows_changed.connect(lambda _n: self._fit_jobs_dock())
        self._fit_jobs_dock()

    def _fit_jobs_dock(self):
        """The jobs dock as tall as its rows need, up to a few (then the rows scroll)."""
        # the dock's own title bar and frame: what its size hint adds to the panel's
        title = max(self.jobs_dock.sizeHint().height() - self.jobs_panel.sizeHint().height(), 0)
        self.resizeDocks([self.jobs_dock], [self.jobs_panel.preferred_height() + title],
                         QtCore.Qt.Vertical)

    def _build_menus(self):
        m = self.menuBar().addMenu("&File")
        self.act_new = m.addAction("&New project…", self.new_project_dialog, QtGui.QKeySequence.New)
        self.act_open = m.addAction("&Open project…", self.open_project_dialog,
                                    QtGui.QKeySequence.Open)
        self.recent_menu = m.addMenu("Recent projects")
        self.recent_menu.aboutToShow.connect(self._fill_recent_menu)
        m.addSeparator()
        self.act_import_ct = m.addAction("Import &CT…", self.import_ct_dialog)
        self.act_import_laa = m.addAction("Import &LAA mesh…", lambda: self.import_mesh_dialog("laa"))
        self.act_import_atrium = m.addAction("Import &atrium mesh…",
                                             lambda: self.import_mesh_dialog("atrium"))
        m.addSeparator()
        self.act_report = m.addAction("&Export patient report…", self.export_report_dialog)
        self.act_cohort_report = m.addAction("Export co&hort report…",
                                             self.export_cohort_report_dialog)
        m.addSeparator()
        self.act_close = m.addAction("Close project", self.close_project)
        m.addAction("&Quit", self.close, QtGui.QKeySequence.Quit)
        j = self.menuBar().addMenu("&Jobs")
        self.act_distances = j.addAction("Compute pairwise &distances", self.start_distances)
        j.addAction("&Train the segmentation network…", self.train_dialog)
        j.addAction("Show jobs panel", lambda: self.jobs_dock.show())
        h = self.menuBar().addMenu("&Help")
        h.addAction("&About LAA Studio", self.show_about)
        h.addAction("Show &log", self.show_log)
        self._update_actions()

    def _fill_recent_menu(self):
        self.recent_menu.clear()
        items = recent_projects()
        if not items:
            a = self.recent_menu.addAction("(none)")
            a.setEnabled(False)
        for p in items:
            self.recent_menu.addAction(p, lambda p=p: self.open_project(p))

    def _update_actions(self):
        has = self.project is not None
        for a in (self.act_import_ct, self.act_import_laa, self.act_import_atrium, self.act_report,
                  self.act_cohort_report, self.act_close, self.act_distances):
            a.setEnabled(has)

    def _update_title(self):
        if self.project_dir is None:
            self.setWindowTitle("LAA Studio")
        else:
            suffix = " (demo)" if self.demo else ""
            if getattr(self.project, "read_only", False):
                suffix += " (read-only)"
            self.setWindowTitle(f"LAA Studio — {self.project_dir.name}{suffix}")

    # ---- messages ---------------------------------------------------------------------------
    def status(self, text: str, ms: int = 8000):
        self.statusBar().showMessage(text, ms)
        LOG.info("status: %s", text)

    def show_error(self, title: str, exc) -> None:
        """A readable, non-blocking message box + the status bar; never a traceback window."""
        text = exc if isinstance(exc, str) else core_api.user_message(exc)
        self.last_error = text
        LOG.error("%s: %s", title, text)
        self.statusBar().showMessage(f"{title}: {text}", 15000)
        self._open_box("error_box", title, text)

    def show_warning(self, title: str, text: str, warnings) -> None:
        """A non-blocking message box listing ``warnings`` (the core's sentences) under ``text``;
        what was done stays done (an import that warns is stored)."""
        body = text + "".join(f"\n\u2022 {w}" for w in warnings)
        self.last_warning = body
        LOG.warning("%s: %s", title, body)
        self.statusBar().showMessage(f"{title}: {text} {'; '.join(warnings)}", 15000)
        self._open_box("warning_box", title, body)

    def _open_box(self, attr: str, title: str, text: str) -> None:
        """Open a non-blocking warning box kept in ``self.<attr>`` (object name ``attr`` with a
        dash), closing the one shown before; nothing while the window closes."""
        if self._closing:
            return
        if getattr(self, attr) is not None:
            getattr(self, attr).close()
        box = QtWidgets.QMessageBox(QtWidgets.QMessageBox.Warning, title, text, QtWidgets.QMessageBox.Ok, self)
        box.setObjectName(attr.replace("_", "-"))
        box.setWindowModality(QtCore.Qt.WindowModal)
        box.open()
        setattr(self, attr, box)

    @contextlib.contextmanager
    def busy_and_report(self, title: str):
        """Wait cursor while the block runs; an exception goes to :meth:`show_error` (not raised).

        Yields an outcome whose ``ok`` is True when the block finished::

            with self.busy_and_report("Import CT") as outcome:
                ...
            if not outcome.ok:
                return None
        """
        outcome = SimpleNamespace(ok=False, error=None)
        QtWidgets.QApplication.setOverrideCursor(QtCore.Qt.WaitCursor)
        try:
            yield outcome
            outcome.ok = True
        except Exception as exc:  # noqa: BLE001 - every failure is shown to the user
            outcome.error = exc
            self.show_error(title, exc)
        finally:
            QtWidgets.QApplication.restoreOverrideCursor()

    def _ask_dialog(self, title: str, text: str) -> bool:
        r = QtWidgets.QMessageBox.question(self, title, text,
                                           QtWidgets.QMessageBox.Yes | QtWidgets.QMessageBox.No)
        return r == QtWidgets.QMessageBox.Yes

    def show_about(self):
        import laa_core

        QtWidgets.QMessageBox.about(
            self, "About LAA Studio",
            f"<b>LAA Studio</b> {laa_core.__version__}<br>Quantitative left atrial appendage "
            "morphology from cardiac CT: CNN segmentation, ostium clipping, elastic H2 shape "
            "distances and cohort clustering.<br><br>Open source (BSD-3-Clause). "
            "Not a medical device: for research use.")

    def show_log(self):
        from app.settings import memory_log

        dlg = QtWidgets.QDialog(self)
        dlg.setWindowTitle("LAA Studio log")
        dlg.resize(900, 500)
        lay = QtWidgets.QVBoxLayout(dlg)
        text = QtWidgets.QPlainTextEdit(memory_log().text() or "(the log is empty)")
        text.setReadOnly(True)
        text.setObjectName("log-text")
        lay.addWidget(text)
        bb = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.Close)
        bb.rejected.connect(dlg.close)
        lay.addWidget(bb)
        dlg.show()
        self.log_dialog = dlg
        return dlg

    # ---- projects ---------------------------------------------------------------------------
    def new_project_dialog(self):
        d = QtWidgets.QFileDialog.getExistingDirectory(self, "Folder for the new project")
        if d:
            self.new_project(d)

    def new_project(self, path) -> bool:
        try:
            path = Path(path)
            if core_api.is_project_dir(path):
                raise ValueError(f"{path} already holds a project: use File > Open project.")
            Project.create(path).close()
        except Exception as exc:
            self.show_error("New project", exc)
            return False
        return self.open_project(path)

    def open_project_dialog(self):
        d = QtWidgets.QFileDialog.getExistingDirectory(self, "Open an LAA Studio project folder")
        if d:
            self.open_project(d)

    def open_project(self, path, demo: bool = False) -> bool:
        """Open a project folder (closing the current one); False with a message on failure."""
        t0 = time.perf_counter()
        try:
            project = Project.open(Path(path))
        except Exception as exc:
            self.show_error("Open project", exc)
            return False
        self.close_project()
        self.project, self.project_dir, self.demo = project, Path(path), demo
        if not demo:
            add_recent_project(path)
        for panel in self.panels.values():  # panels refresh once, after the session is restored
            panel.hold_refresh(True)
        try:
            for panel in self.panels.values():
                panel.set_project(project)
            self.refresh_patients()
            self._update_actions()
            self._update_title()
            self.restore_session()
        finally:
            for panel in self.panels.values():
                panel.hold_refresh(False)
        self.tabs.currentWidget().refresh_if_dirty()
        self.project_changed.emit(project)
        ro = " read-only: the folder cannot be written, nothing can be changed" if project.read_only else ""
        self.status(f"Opened {self.project_dir} ({len(self.patient_ids())} patients) "
                    f"in {time.perf_counter() - t0:.1f} s{';' if ro else ''}{ro}")
        QtCore.QTimer.singleShot(0, self.offer_resume)
        return True

    def close_project(self):
        if self.project is None:
            return
        self.save_session()
        # interrupted, not given up: offered again on reopening
        self._interrupted.update(self.jobs.active())
        self.jobs.cancel_all(wait_s=5.0)
        for panel in self.panels.values():
            panel.set_project(None)
        close = getattr(self.project, "close", None)
        if callable(close):
            try:
                close()
            except Exception:
                LOG.exception("closing the project store failed")
        self.project, self.project_dir, self.patient_id = None, None, None
        self.patient_list.clear()
        self._update_actions()
        self._update_title()
        self.project_changed.emit(None)

    # ---- patients ---------------------------------------------------------------------------
    def patients(self) -> list:
        if self.project is None:
            return []
        try:
            return list(self.project.patients())
        except Exception as exc:
            self.show_error("Patients", exc)
            return []

    def patient_ids(self) -> list[str]:
        return [str(p.id) for p in self.patients()]

    def refresh_patients(self):
        """Rebuild the patient list from ``Project.patients()``, keeping the selection."""
        keep = self.patient_id
        self.patient_list.blockSignals(True)
        self.patient_list.clear()
        for p in self.patients():
            state = dict(getattr(p, "state", {}) or {})
            if "reviewed" not in state and state.get("mask_user"):
                state["reviewed"] = True
            row = [str(p.id)] + ["✓" if state.get(c[0]) else "–" for c in STATE_COLUMNS]
            item = QtWidgets.QTreeWidgetItem(row)
            item.setData(0, QtCore.Qt.UserRole, str(p.id))
            tip = str(p.id)
            if getattr(p, "name", None) and p.name != p.id:
                tip += f" ({p.name})"
            item.setToolTip(0, tip)
            for c in range(1, len(row)):
                item.setTextAlignment(c, QtCore.Qt.AlignCenter)
            self.patient_list.addTopLevelItem(item)
        self.patient_list.blockSignals(False)
        self._fit_patient_list([str(p.id) for p in self.patients()])
        if keep is not None and keep in self.patient_ids():
            self._select_item(keep)

    #: IDs up to this many characters are shown whole; longer ones are elided (full in the tooltip)
    ID_CHARS_SHOWN = 18

    def _fit_patient_list(self, ids):
        """The patient dock at least as wide as the IDs (up to ``ID_CHARS_SHOWN`` characters)
        and the state columns, so the tabs never squeeze it."""
        fm = self.patient_list.fontMetrics()
        cap = fm.horizontalAdvance("M" + "0" * (self.ID_CHARS_SHOWN - 1))
        id_w = max([fm.horizontalAdvance("LAA-0000")] + [fm.horizontalAdvance(i) for i in ids])
        header = self.patient_list.header()
        states = sum(max(header.sectionSizeHint(k), fm.horizontalAdvance("✓") + 12)
                     for k in range(1, len(STATE_COLUMNS) + 1))
        frame = 2 * self.patient_list.frameWidth() + self.patient_list.verticalScrollBar().sizeHint().width()
        self.patient_list.setMinimumWidth(min(id_w, cap) + 24 + states + frame)

    def _select_item(self, pid):
        for i in range(self.patient_list.topLevelItemCount()):
            item = self.patient_list.topLevelItem(i)
            if item.data(0, QtCore.Qt.UserRole) == pid:
                self.patient_list.blockSignals(True)
                self.patient_list.setCurrentItem(item)
                self.patient_list.blockSignals(False)
                return True
        return False

    def _on_list_selection(self):
        items = self.patient_list.selectedItems()
        if items:
            self.select_patient(items[0].data(0, QtCore.Qt.UserRole))

    def select_patient(self, pid):
        """Make ``pid`` the current patient in every panel and the list."""
        if pid is not None:
            pid = str(pid)
        self.patient_id = pid
        self._select_item(pid)
        for panel in self.panels.values():
            panel.set_patient(pid)
        self.patient_selected.emit(pid)
        if pid:
            self.status(f"Patient {pid}")
        self.save_session()

    def show_tab(self, name: str):
        self.tabs.setCurrentWidget(self.panels[name])

    def current_tab(self) -> str:
        w = self.tabs.currentWidget()
        return next((k for k, v in self.panels.items() if v is w), "Patient")

    # ---- session ----------------------------------------------------------------------------
    def save_session(self):
        if self.project is None or self._restoring or getattr(self.project, "read_only", False):
            return
        state = {"patient": self.patient_id, "tab": self.current_tab(),
                 "panels": {k: p.session_state() for k, p in self.panels.items()}}
        try:
            self.project.set_setting(SESSION_KEY, state)
        except Exception:
            LOG.exception("could not save the session")

    def restore_session(self):
        try:
            state = self.project.get_setting(SESSION_KEY, None) or {}
        except Exception:
            LOG.exception("could not read the session")
            state = {}
        self._restoring = True
        try:
            pid = state.get("patient")
            for name, st in (state.get("panels") or {}).items():
                if name in self.panels and st:
                    self.panels[name].restore_state(st)
            if pid and pid in self.patient_ids():
                self.select_patient(pid)
            tab = state.get("tab")
            if tab in self.panels:
                self.show_tab(tab)
            elif self.demo:
                self.show_tab("Cohort")
        finally:
            self._restoring = False

    # ---- imports ----------------------------------------------------------------------------
    def _require_project(self, what: str) -> bool:
        if self.project is None:
            self.show_error(what, "Open or create a project first (File > Open project…).")
            return False
        return True

    def _require_writable(self, what: str) -> bool:
        """An open project that can be written: a read-only one (a read-only folder or medium) is
        refused before a job runs (a CNN or a distance run would compute for minutes, then fail to
        store anything)."""
        if not self._require_project(what):
            return False
        if getattr(self.project, "read_only", False):
            self.show_error(what, f"The project {self.project_dir} is read-only (the folder or its database "
                                  "cannot be written): nothing can be stored in it. Copy it to a writable "
                                  "folder and open the copy.")
            return False
        return True

    def import_ct_dialog(self):
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, "Import CT", "", "CT volumes (*.nii *.nii.gz *.mha *.mhd *.nrrd *.dcm);;All (*)")
        if path:
            if path.lower().endswith(".dcm"):
                path = str(Path(path).parent)  # a DICOM series is its folder
            self.import_ct(path)

    def import_mesh_dialog(self, kind: str):
        label = "LAA" if kind == "laa" else "atrium"
        path, _ = QtWidgets.QFileDialog.getOpenFileName(
            self, f"Import {label} mesh", "", "Meshes (*.ply *.stl *.obj *.vtk *.vtp *.off)")
        if path:
            self.import_mesh(path, kind)

    @staticmethod
    def _file_label(path) -> str:
        """The file or folder name without its suffix (kept as the patient's name, not its ID)."""
        stem = Path(path).name
        for suf in (".nii.gz",) + core_api.MESH_SUFFIXES + core_api.CT_SUFFIXES:
            if stem.lower().endswith(suf):
                stem = stem[: -len(suf)]
                break
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("_") or "patient"

    @classmethod
    def _store_import(cls, project, path, patient_id=None, scan=None, meshes=None, meta=None) -> str:
        """Store what was imported from ``path`` (a worker thread calls it); returns the patient ID.

        ``patient_id`` of an existing patient: its scan / meshes are replaced. Otherwise a new
        patient (``patient_id`` or an automatic ID) is added with them in one transaction
        (``Project.add_patient``), so a failed write leaves no half patient.
        File and folder names often carry a patient's name, so they never become the ID
        (which reports print); a file's name is kept as the patient's ``name``. A DICOM folder
        gives no name: hospital exports name it after the patient (name, birth date).
        ``meta``: entries of the patient's ``meta`` to set (e.g. ``{"scan": {"warnings": [...]}}``).
        """
        if patient_id is not None and str(patient_id) in project.patient_ids():
            pid = str(patient_id)
            if scan is not None:
                project.set_scan(pid, scan)
            if meta:
                project.update_patient(pid, meta={**project.get_patient(pid).meta, **meta})
            for kind, mesh in (meshes or {}).items():
                project.set_mesh(pid, kind, mesh)
            return pid
        label = None if Path(path).is_dir() else cls._file_label(path)
        return str(project.add_patient(patient_id=None if patient_id is None else str(patient_id),
                                       name=label, scan=scan, meshes=meshes, meta=meta))

    def _submit_import(self, title: str, work, on_done) -> ThreadJob:
        """Run an import ``work(progress, cancel) -> patient ID`` as a job of the Jobs dock."""
        project = self.project
        job = ThreadJob(title, work, kind="import")
        # the window moves on only if the project the import was stored into is still open
        job.finished.connect(lambda pid: on_done(pid) if self.project is project else None)
        self.jobs.submit(job)
        self.jobs_dock.show()
        return job

    def import_ct(self, path, patient_id=None) -> ThreadJob | None:
        """Import a CT (file or DICOM folder) as a patient's scan, in a background job.

        The job (Jobs dock: progress, Cancel) reads the scan, then stores it, as a new patient
        or as ``patient_id``'s scan; a cancel before the store stores nothing, and a failure is
        shown as one message. Then the window shows the patient and starts the CNN.
        Returns the job (its result: the patient ID), or None when no project is open.
        """
        if not self._require_writable("Import CT"):
            return None
        project, path = self.project, Path(path)
        told = {}  # the scan's warnings (another modality, intensities that are not HU)

        def work(progress, cancel):
            from laa_core.io.scan import load_scan

            progress(0.05, "reading the scan")
            scan = load_scan(path)
            if not cancel.commit():
                raise Cancelled("the CT import was cancelled")
            progress(0.6, "storing the scan")
            told["warnings"] = warnings = list(scan.meta.get("warnings", []))
            # kept with the patient (its Patient tab lists them), as the CLI's import-ct keeps them
            return self._store_import(project, path, patient_id, scan=scan.image,
                                      meta={"scan": {"warnings": warnings}})

        def done(pid):
            self.patient_changed.emit(pid, "scan")
            self.select_patient(pid)
            self.show_tab("Segmentation")
            self.start_segmentation(pid)  # the CNN starts at once; the user reviews its mask
            # (file names may hold a patient's name: not logged)
            self.status(f"Imported the CT as patient {pid}; the CNN segments it in the background "
                        "(Jobs dock).")
            if told.get("warnings"):
                self.show_warning("Import CT", f"Imported the CT as patient {pid}, but check the scan:",
                                  told["warnings"])

        return self._submit_import("Import CT", work, done)

    def import_mesh(self, path, kind: str | None = None, patient_id=None) -> ThreadJob | None:
        """Import an LAA (open) or atrium (closed) mesh in a background job; ``kind=None``
        guesses from its boundary. Checks, repairs and plausibility run before anything is
        stored; Cancel before the store stores nothing. Returns the job (its result: the
        patient ID), or None when no project is open."""
        if not self._require_writable("Import mesh"):
            return None
        project, path = self.project, Path(path)
        told = {}  # what the work found, for the status line

        def work(progress, cancel):
            from laa_core.io.mesh import load_mesh
            from laa_core.io.mesh_check import check_mesh, fit_face_budget
            from laa_core.surface.plausibility import check_laa, enforce, prepare_atrium

            def step(fraction, message):
                if cancel():
                    raise Cancelled("the mesh import was cancelled")
                progress(fraction, message)

            step(0.05, "reading the mesh")
            mesh = load_mesh(path)
            step(0.2, "checking and repairing the mesh")
            mesh, report = check_mesh(mesh, repair=True)
            mesh, note = fit_face_budget(mesh)
            if note:
                report.repairs.append(note)
            what = kind or ("laa" if report.n_boundary_loops == 1 else "atrium")
            if what not in ("laa", "atrium"):
                raise ValueError(f"unknown mesh kind {what!r}: use 'laa' or 'atrium'.")
            # Plausibility (units, a closed surface or a whole atrium as an LAA, holes): a
            # refusal raises before anything is stored.
            step(0.4, "checking that it is an " + ("LAA" if what == "laa" else "atrium"))
            if what == "laa":
                warnings = enforce(check_laa(mesh), path.name)
            else:
                mesh, warnings = prepare_atrium(mesh, path.name)
            if not cancel.commit():
                raise Cancelled("the mesh import was cancelled")
            progress(0.8, "storing the mesh")
            told.update(kind=what, repairs=report.repairs, warnings=warnings)
            return self._store_import(project, path, patient_id, meshes={what: mesh})

        def done(pid):
            what = told["kind"]
            self.patient_changed.emit(pid, what)
            self.select_patient(pid)
            self.show_tab("Ostium" if what == "atrium" else "Patient")
            fixes = f" (repaired: {', '.join(told['repairs'])})" if told["repairs"] else ""
            warned = f"; warning: {'; '.join(told['warnings'])}" if told["warnings"] else ""
            self.status(f"Imported the {what} mesh for patient {pid}{fixes}{warned}")

        return self._submit_import("Import mesh", work, done)

    def import_paths(self, paths) -> list:
        """Import dropped files/folders: projects open (their path is listed), CTs and meshes
        become patients through import jobs (the jobs are listed)."""
        done = []
        for p in map(Path, paths):
            if p.is_dir() and core_api.is_project_dir(p):
                self.open_project(p)
                done.append(str(p))
            elif core_api.is_mesh_path(p):
                job = self.import_mesh(p)
                done += [job] if job else []
            elif core_api.is_ct_path(p):
                job = self.import_ct(p)
                done += [job] if job else []
            else:
                self.show_error("Import", f"{p.name}: not a CT, mesh or project folder "
                                          f"(meshes: {', '.join(core_api.MESH_SUFFIXES)}; "
                                          f"CT: NIfTI, MHA, NRRD or a DICOM folder).")
        return done

    def dragEnterEvent(self, event):  # noqa: N802
        if event.mimeData().hasUrls():
            event.acceptProposedAction()

    def dropEvent(self, event):  # noqa: N802
        paths = [u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()]
        if paths:
            event.acceptProposedAction()
            QtCore.QTimer.singleShot(0, lambda: self.import_paths(paths))

    # ---- report -----------------------------------------------------------------------------
    def export_report_dialog(self):
        if not self._require_project("Export report"):
            return
        if not self.patient_id:
            self.show_error("Export report", "Select a patient in the list first.")
            return
        path, _ = QtWidgets.QFileDialog.getSaveFileName(
            self, "Export report", f"{self.patient_id}_laa_report.pdf", "PDF (*.pdf)")
        if path:
            self.export_report(path)

    def export_report(self, path) -> bool:
        """Write the selected patient's PDF report (a placed patient carries its placement)."""
        if not self.patient_id:
            self.show_error("Export report", "Select a patient in the list first.")
            return False
        from laa_core.report import build_patient_report

        from laa_core.cohort.store import protected_paths
        from laa_core.io.files import export_file

        placement = core_api.placement_of(self.project, self.patient_id)
        shown = self._report_model()
        if shown is not None and self.patient_id not in shown.get("labels", {}):
            shown = None                         # a placed patient: against the saved model
        if shown is None and not self._offer_clustering("Export report"):
            return False
        with self.busy_and_report("Export report") as outcome:  # the dialog asked before replacing a file
            export_file(Path(path), lambda tmp: build_patient_report(self.project, self.patient_id, tmp,
                                                                     placement=placement, result=shown),
                        force=True, protected=protected_paths(self.project_dir))
        if outcome.ok:
            self.status(f"Report written to {path}")
        return outcome.ok

    def _report_model(self) -> dict | None:
        """The clustering on the Cohort tab when it is not the saved model (reports name it so);
        None: the reports use the saved cohort model."""
        panel = self.panels.get("Cohort")
        shown = getattr(panel, "result", None)
        if not shown or shown.get("run_id") is not None:
            return None
        return shown

    def _offer_clustering(self, title: str) -> bool:
        """A report needs a saved cohort model: offer to make it (or the distances it needs first).
        True when there is one (now) to report on."""
        if self.project.latest_clustering():
            return True
        panel = self.panels.get("Cohort")
        try:
            key, ids, D = self.project.complete_matrix()
        except Exception:                       # noqa: BLE001 - no distances yet: offered below
            ids = []
        n_laa = len(self.project.laa_ids())
        if n_laa < 3:   # no distances would help: it offered to compute them, again and again
            self.show_error(title, f"This report places the patient among at least 3 clustered LAAs; this "
                                   f"project has {n_laa} patient{'s' if n_laa != 1 else ''} with an LAA. Import "
                                   "or clip more LAAs first.")
            return False
        if len(ids) < 3:
            if self.ask(title, "This report needs the pairwise shape distances of the cohort, which are "
                               "not all computed yet.\n\nCompute them now (a background job; export the "
                               "report when it has finished)?"):
                self.start_distances()
            return False
        if not self.ask(title, "This report needs a clustering of the cohort.\n\nCluster the cohort now "
                               "(K chosen by the knee rule) and save it as the cohort model?"):
            return False
        if panel.result is None:
            panel.refresh()
        if panel.result is None:
            return False
        panel.save_model()
        return self.project.latest_clustering() is not None

    def export_cohort_report_dialog(self):
        if not self._require_project("Export cohort report"):
            return
        path, _ = QtWidgets.QFileDialog.getSaveFileName(
            self, "Export cohort report", "cohort_report.pdf", "PDF (*.pdf)")
        if path:
            self.export_cohort_report(path)

    def export_cohort_report(self, path, covariates: bool | None = None) -> bool:
        """``covariates``: add the clinical covariates pages (None: ask, when the project has any)."""
        from app.views.covariates_panel import ask_include_covariates
        from laa_core.report import build_cohort_report

        if covariates is None:
            covariates = ask_include_covariates(self)
        from laa_core.cohort.store import protected_paths
        from laa_core.io.files import export_file

        shown = self._report_model()
        if shown is None and not self._offer_clustering("Export cohort report"):
            return False
        with self.busy_and_report("Export cohort report") as outcome:
            export_file(Path(path), lambda tmp: build_cohort_report(self.project, tmp, covariates=covariates,
                                                                    result=shown),
                        force=True, protected=protected_paths(self.project_dir))
        if outcome.ok:
            self.status(f"Cohort report written to {path}")
        return outcome.ok

    # ---- jobs -------------------------------------------------------------------------------
    def start_distances(self, preset: str | None = None, workers: int = 2):
        """Run ``laa_core.cohort.jobs.run_distances`` as a background job (resumable)."""
        if not self._require_writable("Distances"):
            return None
        if self.jobs.active("distances"):
            self.status("The distance job is already running.")
            return self.jobs.active("distances")[0]
        preset = preset or self.project.get_setting("preset", None) or "laa"
        project_dir = str(self.project_dir)

        def work(progress, cancel):
            from laa_core.cohort.jobs import run_distances

            def cb(done, total, eta, message=""):
                progress(done / total if total else 1.0, f"{done}/{total} pairs {message}".strip(),
                         eta)
            return run_distances(project_dir, workers=workers, preset=preset, progress=cb,
                                 cancel=cancel)

        job = ThreadJob("Pairwise distances", work, kind="distances",
                        resume={"kind": "distances", "preset": preset, "workers": workers})
        project = self.project  # the job's end updates the project it was started for

        def ended(_state):
            if job.active or job in self._interrupted:
                return
            self._forget_pending(job.kind, project)

        job.state_changed.connect(ended)
        self._remember_pending(job.resume)
        self.jobs.submit(job)
        self.jobs_dock.show()
        return job

    def start_segmentation(self, pid: str):
        """Segment patient ``pid``'s scan with the CNN in a worker process (mask kind 'model').

        One job per patient at a time (a second call returns the running one). When it ends
        the window emits ``patient_changed(pid, "mask")``; panels follow its progress through
        ``segmentation_started``.
        """
        from app.workers import ProcessJob

        if not self._require_writable("Run CNN"):
            return None
        pid = str(pid)
        running = self.segmentation_job(pid)
        if running is not None:
            return running
        job = ProcessJob(f"Segment {pid}", "app.job_targets:segment_patient",
                         args=(str(self.project_dir), pid),
                         kwargs={"weights": self.segmenter_weights}, kind="segment")

        def done(summary):
            self.status(f"CNN segmentation of {pid} done "
                        f"({summary.get('atrium_ml', 0):.1f} mL atrium).")
            self.patient_changed.emit(pid, "mask")

        def ended(state):
            if state in ("done", "failed", "cancelled") and self._segmenting.get(pid) is job:
                del self._segmenting[pid]

        job.state_changed.connect(ended)
        job.finished.connect(done)
        self._segmenting[pid] = job
        self.jobs.submit(job)
        self.segmentation_started.emit(pid, job)
        return job

    def segmentation_job(self, pid) -> "ProcessJob | None":
        """The CNN job running on patient ``pid``'s scan, or None."""
        job = self._segmenting.get(str(pid)) if pid is not None else None
        return job if job is not None and job.active else None

    def train_dialog(self):
        minutes, ok = QtWidgets.QInputDialog.getInt(
            self, "Train the segmentation network",
            "Train on synthetic contrast-CT phantoms for at most (minutes):", 30, 1, 24 * 60)
        if ok:
            self.start_training(minutes)

    def start_training(self, minutes: float = 30.0):
        """Train the CNN in a worker process; the weights go to the user's data folder and
        are used by 'Run CNN' for the rest of this session (:attr:`segmenter_weights`)."""
        from app.workers import ProcessJob
        from laa_core.system import user_dir

        if self.jobs.active("train"):
            return self.jobs.active("train")[0]
        out = user_dir("data") / "models" / "la_unet.pt"
        out.parent.mkdir(parents=True, exist_ok=True)
        job = ProcessJob("Train segmentation network", "app.job_targets:train_segmenter",
                         args=(str(out), float(minutes)), kind="train")

        def done(summary):
            self.segmenter_weights = summary.get("weights", str(out))
            self.status(f"Network trained: weights in {summary.get('weights')}")

        job.finished.connect(done)
        self.jobs.submit(job)
        self.jobs_dock.show()
        return job

    def _remember_pending(self, entry):
        if self.project is None:
            return
        pending = [e for e in (self.project.get_setting(PENDING_KEY, []) or [])
                   if e.get("kind") != entry.get("kind")]
        self.project.set_setting(PENDING_KEY, pending + [entry])

    def _forget_pending(self, kind, project=None):
        project = project or self.project
        if project is None:
            return
        try:
            pending = project.get_setting(PENDING_KEY, []) or []
            project.set_setting(PENDING_KEY, [e for e in pending if e.get("kind") != kind])
        except Exception:
            LOG.exception("could not update the pending jobs of the project")

    def _on_job_ended(self, job):
        # a job interrupted by closing the project stays pending (offered again on reopening)
        if job.state == "failed" and not self._closing and job not in self._interrupted:
            self.show_error(job.name, job.error)
        elif job.state == "done":
            self.status(f"{job.name}: done")
            if job.kind == "distances":  # other jobs say what they changed when they finish
                self.patient_changed.emit(None, "distances")

    def offer_resume(self):
        """Offer to resume jobs that were running when the project was last closed."""
        if self.project is None:
            return
        pending = self.project.get_setting(PENDING_KEY, []) or []
        for entry in pending:
            if entry.get("kind") == "distances" and not self.jobs.active("distances"):
                if self.ask("Resume job", "The pairwise distance computation was interrupted "
                                          "when the project was last closed. Resume it now? "
                                          "(Pairs already computed are kept.)"):
                    self.start_distances(entry.get("preset"), entry.get("workers", 2))
                else:
                    self._forget_pending("distances")

    # ---- closing ----------------------------------------------------------------------------
    def closeEvent(self, event):  # noqa: N802
        running = self.jobs.active()
        if running and not self.ask("Quit LAA Studio",
                                    f"{len(running)} job(s) are still running. Quit anyway? "
                                    "You will be offered to resume them when you reopen the "
                                    "project."):
            event.ignore()
            return
        self._closing = True
        self.save_session()
        self.jobs.cancel_all(wait_s=5.0)
        from app.workers import wait_for_threads

        wait_for_threads(5.0)  # the panels' own previews too: a thread left in VTK/pymeshlab aborts the exit
        self.close_project()
        for panel in self.panels.values():
            panel.close_views()
        s = app_settings()
        s.setValue("window/geometry", self.saveGeometry())
        super().closeEvent(event)
