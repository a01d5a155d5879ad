"""Base of the tab panels: project/patient context, lazy 3-D view, refresh when shown.

A panel is told ``set_project(project)`` and ``set_patient(pid)``; it only
redraws (``refresh()``) when it is visible, or when it is next shown, so
hidden tabs cost nothing. When a patient's stored data change, the window emits
``patient_changed(pid, what)``; a panel redraws when ``what`` is in its
``shows`` (what it draws). Its 3-D view is created on first use and closed by
``close_views()`` (the window calls it on exit).
"""
from __future__ import annotations

import logging

from PySide6 import QtWidgets

LOG = logging.getLogger("laa_studio.views")


class Panel(QtWidgets.QWidget):
    title = "Panel"
    #: The ``what`` of ``MainWindow.patient_changed`` that this panel draws (see CHANGES there).
    shows: frozenset = frozenset()
    #: True: the panel draws the selected patient only (changes of others are ignored).
    per_patient = True

    def __init__(self, window, parent=None):
        super().__init__(parent)
        self.window_ = window  # the MainWindow: jobs, errors, status bar, selection
        self.project = None
        self.patient_id: str | None = None
        self._dirty = True
        self._held = False
        self._viewers = []
        window.patient_changed.connect(self._on_patient_changed)

    # -- context --------------------------------------------------------------------------
    def set_project(self, project):
        self.project = project
        self.patient_id = None
        self.mark_dirty()

    def set_patient(self, pid):
        if pid != self.patient_id:
            self.patient_id = pid
            self.mark_dirty()

    def _on_patient_changed(self, pid, what: str):
        mine = pid is None or not self.per_patient or pid == self.patient_id
        if what in self.shows and mine:
            self.mark_dirty()

    def hold_refresh(self, on: bool):
        """While held, changes only mark the panel dirty (the window opening a project)."""
        self._held = on

    def mark_dirty(self):
        self._dirty = True
        if self.isVisible() and not self._held:
            self._do_refresh()

    def showEvent(self, event):  # noqa: N802
        super().showEvent(event)
        if self._dirty and not self._held:
            self._do_refresh()

    def refresh_if_dirty(self):
        if self._dirty:
            self._do_refresh()

    def _do_refresh(self):
        self._dirty = False
        try:
            self.refresh()
        except Exception as exc:  # a panel never takes the window down
            LOG.exception("%s panel failed to refresh", self.title)
            self.window_.show_error(f"{self.title}", exc)

    def refresh(self):  # pragma: no cover - overridden
        pass

    # -- 3-D views ------------------------------------------------------------------------
    def make_viewer(self, parent=None):
        from app.views.viewer3d import Viewer3D

        v = Viewer3D(parent or self)
        self._viewers.append(v)
        return v

    def close_views(self):
        for v in self._viewers:
            v.close_viewer()

    # -- session --------------------------------------------------------------------------
    def session_state(self) -> dict:
        return {}

    def restore_state(self, state: dict):
        pass

    # -- helpers --------------------------------------------------------------------------
    def status(self, text: str):
        self.window_.status(text)

    def busy_and_report(self, title: str):
        """The window's wait-cursor / error-box context manager (``MainWindow.busy_and_report``)."""
        return self.window_.busy_and_report(title)
