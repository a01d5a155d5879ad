"""A 3-D view (pyvistaqt ``QtInteractor``) with safe closing, picking and a blank check.

Every 3-D view of the application is a :class:`Viewer3D`. Its ``close()``
closes the interactor exactly once (pyvistaqt leaks or crashes when an
interactor is garbage-collected open); windows call it on exit and tests in
teardown. Panels keep one viewer for their life and ``clear()`` it when the
project or patient changes, rather than building new interactors.
"""
from __future__ import annotations

import logging

import numpy as np
from PySide6 import QtCore, QtWidgets

LOG = logging.getLogger("laa_studio.views")

#: Colours of the clusters (Tableau 10), also used by the 2-D plots.
CLUSTER_COLOURS = ("#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#b07aa1",
                   "#76b7b2", "#edc948", "#ff9da7", "#9c755f", "#bab0ac")
NEW_COLOUR = "#111111"
BACKGROUND = "#f4f5f7"


def cluster_colour(label: int) -> str:
    return CLUSTER_COLOURS[int(label) % len(CLUSTER_COLOURS)]


class Viewer3D(QtWidgets.QWidget):
    """A QtInteractor in a widget, with an overlay message when there is nothing to show.

    ``picked(object)`` is emitted with the key given to ``add_mesh(..., key=)``
    of the mesh under a left click (press and release without dragging).
    """

    picked = QtCore.Signal(object)

    def __init__(self, parent=None, background: str = BACKGROUND):
        super().__init__(parent)
        self._background = background
        self._layout = QtWidgets.QStackedLayout(self)
        self._layout.setStackingMode(QtWidgets.QStackedLayout.StackAll)
        self.message = QtWidgets.QLabel("", self)
        self.message.setAlignment(QtCore.Qt.AlignCenter)
        self.message.setWordWrap(True)
        self.message.setStyleSheet("color:#333; background:rgba(244,245,247,220); font-size:13px;"
                                   "padding:12px;")
        self.message.setAttribute(QtCore.Qt.WA_TransparentForMouseEvents)
        self._layout.addWidget(self.message)
        self.message.hide()
        self._plotter = None  # the QtInteractor, made on first use (fast start-up)
        self._actors: dict = {}  # actor address -> key
        self._press = None
        self._closed = False

    @property
    def plotter(self):
        """The pyvistaqt ``QtInteractor`` (created on first access)."""
        if self._plotter is None:
            if self._closed:
                raise RuntimeError("this 3-D view has been closed")
            from pyvistaqt import QtInteractor

            p = QtInteractor(self, auto_update=False)
            p.setAcceptDrops(False)  # drops go to the main window (it imports them)
            p.set_background(self._background)
            self._layout.addWidget(p)
            self.message.raise_()
            iren = p.iren
            iren.add_observer("LeftButtonPressEvent", self._on_press)
            iren.add_observer("LeftButtonReleaseEvent", self._on_release)
            self._plotter = p
        return self._plotter

    @property
    def has_plotter(self) -> bool:
        return self._plotter is not None and not self._closed

    # -- content --------------------------------------------------------------------------
    def clear(self):
        self._actors.clear()
        if self.has_plotter:
            self._plotter.clear()  # this also removes the lights: put the light kit back
            self._plotter.enable_lightkit()

    def add_mesh(self, mesh, key=None, **kw):
        """Add a TriMesh or pyvista data set; ``key`` makes it pickable."""
        if hasattr(mesh, "to_pyvista"):
            mesh = mesh.to_pyvista()
        kw.setdefault("smooth_shading", True)
        actor = self.plotter.add_mesh(mesh, **kw)
        if key is not None:
            self._actors[actor.GetAddressAsString("vtkActor")] = key
        return actor

    def show_message(self, text: str):
        """An overlay sentence (e.g. 'not available yet'); empty hides it."""
        self.message.setText(text)
        self.message.setVisible(bool(text))

    def render(self):
        if self.has_plotter:
            self._plotter.render()

    # -- picking --------------------------------------------------------------------------
    def _event_position(self):
        return self._plotter.iren.interactor.GetEventPosition()

    def _on_press(self, _obj, _event):
        self._press = self._event_position()

    def _on_release(self, _obj, _event):
        pos = self._event_position()
        if self._press is None or abs(pos[0] - self._press[0]) + abs(pos[1] - self._press[1]) > 4:
            return
        key = self.pick_at(*pos)
        if key is not None:
            self.last_pick_position = tuple(pos)
            self.picked.emit(key)

    def pick_at(self, x: int, y: int):
        """The key of the keyed mesh at display position (x, y) (VTK pixels), or None."""
        import vtk

        picker = vtk.vtkPropPicker()
        if not picker.Pick(x, y, 0, self.plotter.renderer):
            return None
        actor = picker.GetActor()
        if actor is None:
            return None
        return self._actors.get(actor.GetAddressAsString("vtkActor"))

    last_pick_position = None  # display position (x, y) of the last pick that found a keyed mesh

    def pick_point(self, x: int, y: int):
        """The world point (3,) mm on the surface under display position (x, y), or None."""
        import vtk

        picker = vtk.vtkCellPicker()
        picker.SetTolerance(0.002)
        if not picker.Pick(x, y, 0, self.plotter.renderer):
            return None
        return np.asarray(picker.GetPickPosition(), dtype=float)

    def display_position(self, point) -> tuple[int, int]:
        """VTK display coordinates (pixels, origin bottom-left) of a world point (mm)."""
        ren = self.plotter.renderer
        ren.SetWorldPoint(*[float(v) for v in point], 1.0)
        ren.WorldToDisplay()
        x, y, _ = ren.GetDisplayPoint()
        return int(round(x)), int(round(y))

    # -- checks and closing ---------------------------------------------------------------
    def screenshot(self) -> np.ndarray:
        """(h, w, 3) uint8 image of the current scene."""
        self.plotter._render_now() if hasattr(self.plotter, "_render_now") else self.plotter.render()
        return self.plotter.screenshot(return_img=True)

    def is_blank(self) -> bool:
        """True when the rendered image is (almost) a single colour."""
        img = self.screenshot()
        return float(np.asarray(img, dtype=float).std()) < 2.0

    def camera(self) -> list | None:
        """The camera as a JSON-safe list [[pos], [focal], [up]]."""
        if not self.has_plotter:
            return None
        return [list(map(float, v)) for v in self._plotter.camera_position]

    def set_camera(self, cam):
        try:
            self.plotter.camera_position = [tuple(map(float, v)) for v in cam]
        except (TypeError, ValueError):
            LOG.warning("ignored a saved camera that could not be read: %r", cam)

    @property
    def closed(self) -> bool:
        return self._closed

    def close_viewer(self):
        """Close the interactor (once); the widget is unusable afterwards."""
        if self._closed:
            return
        self._closed = True
        if self._plotter is None:
            return
        try:
            self._plotter.close()
        except Exception:  # closing must never raise on exit
            LOG.exception("closing a 3-D view failed")

    def closeEvent(self, event):  # noqa: N802
        self.close_viewer()
        super().closeEvent(event)
