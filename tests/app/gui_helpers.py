"""Helpers of the GUI tests: scripted answers, waiting, and checks of what a view really draws.

A 3-D view "renders" when its objects change pixels: :func:`drawn_mask` renders the scene with
and without the objects and keeps the pixels that differ, so a view with only a caption, an
empty scene or a black window fails. :func:`pixels_at` reads the rendered colour where known
vertices project, and :func:`hue_fraction` counts pixels of a colour whatever the shading.
"""
from __future__ import annotations

import colorsys
import time
from pathlib import Path

import numpy as np


BALL_SPACING = (1.2, 1.2, 2.0)     # x, y, z mm of the ``ball_project`` CT: anisotropic
BALL_CENTRE = (20, 32, 28)         # z, y, x voxel of its atrium stand-in (a ball of radius 18 mm)


class Answers:
    """A scripted ``ask(title, text) -> bool`` that records the questions."""

    def __init__(self, answer=True):
        self.answer = answer
        self.asked = []

    def __call__(self, title, text):
        self.asked.append((title, text))
        return self.answer


def wait_for(qtbot, condition, timeout_s=60.0, what="condition"):
    """Process events until ``condition()`` is true (fails after ``timeout_s``)."""
    t0 = time.monotonic()
    while not condition():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        qtbot.wait(50)


def job_result(qtbot, job, timeout_s=60.0):
    """Wait for a background job (an import, ...) to end: its result when it is done, else None
    (failed or cancelled; a ``None`` job, refused before it started, gives None too)."""
    if job is None:
        return None
    wait_for(qtbot, lambda: not job.active, timeout_s, f"the job {job.name!r}")
    return job.result if job.state == "done" else None


def open_ostium_tab(make_window, project, pid, qtbot):
    """A window on ``project`` with patient ``pid`` selected and its Ostium tab shown, once the
    LAA preview of the stored plane is measured: ``(window, ostium_panel)``."""
    win = make_window(project=project)
    win.select_patient(pid)
    win.show_tab("Ostium")
    panel = win.panels["Ostium"]
    wait_for(qtbot, lambda: panel.measurements is not None, 30, "the LAA preview")
    return win, panel


def image_std(img) -> float:
    return float(np.asarray(img, dtype=float).std())


# ---------------------------------------------------------------------------- colours
def rgb(colour) -> np.ndarray:
    """A matplotlib colour ('#4e79a7', 'red', (r, g, b)) as floats in [0, 1]."""
    import matplotlib.colors as mc

    return np.asarray(mc.to_rgb(colour), float)


def hue_of(colour) -> float:
    """Hue in degrees of a colour (shading scales brightness but keeps the hue)."""
    return 360.0 * colorsys.rgb_to_hsv(*rgb(colour))[0]


def _hsv(img: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (..., 3) hue (deg), saturation, value (0..1)."""
    x = np.asarray(img, float)[..., :3] / 255.0
    mx, mn = x.max(-1), x.min(-1)
    d = mx - mn
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    safe = np.where(d > 0, d, 1.0)
    h = np.where(mx == r, ((g - b) / safe) % 6, np.where(mx == g, (b - r) / safe + 2, (r - g) / safe + 4))
    h = np.where(d > 0, 60.0 * h, 0.0)
    s = np.where(mx > 0, d / np.where(mx > 0, mx, 1.0), 0.0)
    return np.stack([h, s, mx], -1)


def hue_match(img: np.ndarray, colour, tol_deg: float = 15.0, min_sat: float = 0.15) -> np.ndarray:
    """Boolean mask of the pixels of ``img`` that have the hue of ``colour`` (saturated ones)."""
    hsv = _hsv(img)
    dh = np.abs(hsv[..., 0] - hue_of(colour))
    dh = np.minimum(dh, 360.0 - dh)
    return (dh <= tol_deg) & (hsv[..., 1] >= min_sat) & (hsv[..., 2] > 0.08)


def hue_fraction(img: np.ndarray, colour, mask=None, **kw) -> float:
    """Fraction of the pixels (of ``mask`` if given) that have the hue of ``colour``."""
    m = hue_match(img, colour, **kw)
    if mask is not None:
        m = m[mask]
    return float(m.mean()) if m.size else 0.0


# ---------------------------------------------------------------------------- 3-D views
def _scene_actors(viewer):
    ren = viewer.plotter.renderer
    col = ren.GetActors()
    col.InitTraversal()
    return [col.GetNextActor() for _ in range(col.GetNumberOfItems())]


def actor_by_colour(viewer, colour):
    """The (first) 3-D actor of the scene whose surface colour is ``colour`` (None if none)."""
    want = rgb(colour)
    for a in _scene_actors(viewer):
        if np.allclose(a.GetProperty().GetColor(), want, atol=2e-3):
            return a
    return None


def drawn_mask(viewer, actors=None, threshold: int = 24):
    """(image, mask): the rendered scene and the pixels that change when ``actors`` (default: every
    3-D actor of the scene) are hidden, i.e. the pixels those objects draw."""
    img = np.asarray(viewer.screenshot())
    actors = _scene_actors(viewer) if actors is None else [a for a in actors if a is not None]
    shown = [a for a in actors if a.GetVisibility()]
    for a in shown:
        a.VisibilityOff()
    try:
        bare = np.asarray(viewer.screenshot())
    finally:
        for a in shown:
            a.VisibilityOn()
    diff = np.abs(img[..., :3].astype(int) - bare[..., :3].astype(int)).max(-1)
    return img, diff > threshold


def actor_points(actor, n: int = 60, seed: int = 0) -> np.ndarray:
    """(k, 3) world positions (mm) of up to ``n`` vertices of ``actor``'s data (its matrix applied)."""
    from vtk.util.numpy_support import vtk_to_numpy

    pts = vtk_to_numpy(actor.GetMapper().GetInput().GetPoints().GetData()).astype(float)
    idx = np.random.default_rng(seed).choice(len(pts), size=min(n, len(pts)), replace=False)
    m = actor.GetMatrix()
    M = np.array([[m.GetElement(i, j) for j in range(4)] for i in range(4)])
    h = np.c_[pts[idx], np.ones(len(idx))] @ M.T
    return h[:, :3]


def pixels_at(viewer, img, points) -> np.ndarray:
    """(k, 3) colours of ``img`` (a screenshot of ``viewer``) where the world ``points`` project."""
    h, w = img.shape[:2]
    rw, rh = viewer.plotter.render_window.GetSize()
    out = []
    for p in np.asarray(points, float):
        x, y = viewer.display_position(p)
        col = int(np.clip(round(x * w / rw), 0, w - 1))
        row = int(np.clip(h - 1 - round(y * h / rh), 0, h - 1))
        out.append(img[row, col, :3])
    return np.array(out)


def assert_view_renders(viewer, name="", objects=None, min_fraction: float = 0.003):
    """A 3-D view must draw its objects: hiding them changes at least ``min_fraction`` of the view.

    objects: ``{label: (actor, colour or None)}``. Each one must draw pixels of its own (a render
    without it differs) and, with a colour, at least half of its projected vertices must show
    that colour's hue and 30 % of the pixels it draws have it. Returns the screenshot.
    """
    assert viewer.has_plotter, f"3-D view {name}: no interactor"
    actors = [a for a in _scene_actors(viewer) if a.GetVisibility()]
    assert actors, f"3-D view {name}: the scene has no visible 3-D object"
    img, mask = drawn_mask(viewer)
    assert mask.mean() >= min_fraction, (
        f"3-D view {name} draws nothing ({100 * mask.mean():.2f} % of its pixels change without its objects)")
    for label, (actor, colour) in (objects or {}).items():
        assert actor is not None and actor.GetVisibility(), f"3-D view {name}: {label} is not shown"
        img, own = drawn_mask(viewer, [actor])
        assert own.sum() >= 20, f"3-D view {name}: {label} draws {int(own.sum())} pixels"
        if colour is not None:
            at = pixels_at(viewer, img, actor_points(actor))
            frac = hue_match(at[None], colour)[0].mean()
            assert frac >= 0.5, (f"3-D view {name}: only {100 * frac:.0f} % of {label}'s vertices show "
                                 f"its colour {colour}")
            drawn = hue_fraction(img, colour, own)
            assert drawn >= 0.3, f"3-D view {name}: {label} draws {100 * drawn:.0f} % of pixels in {colour}"
    return img


# ---------------------------------------------------------------------------- windows
def _grab_array(pix) -> np.ndarray:
    """(h, w, 3) uint8 copy of a QPixmap."""
    img = pix.toImage()
    img = img.convertToFormat(img.Format.Format_RGB888)
    h, w, bpl = img.height(), img.width(), img.bytesPerLine()
    arr = np.frombuffer(img.constBits(), np.uint8, count=h * bpl).reshape(h, bpl)
    return arr[:, : 3 * w].reshape(h, w, 3).copy()


def save_shot(win, artifacts: Path, name: str):
    """Grab the window to test-artifacts/<name>.png and check what it shows.

    The grab must not be blank, and every visible 3-D view in it either shows its overlay
    message or shows its scene: the part of the window it covers is not one flat colour and
    matches the view's own render (so a black or stale GL area fails).
    """
    from PySide6 import QtWidgets

    from app.views.viewer3d import Viewer3D

    QtWidgets.QApplication.processEvents()
    pix = win.grab()
    path = artifacts / f"{name}.png"
    assert pix.save(str(path)), f"could not save {path}"
    arr = _grab_array(pix)
    assert arr.shape[:2] == (win.height(), win.width()) or arr.size > 0
    assert image_std(arr) > 5, f"the window screenshot {name} is blank"
    for v in win.findChildren(Viewer3D):
        if not v.isVisible() or not v.has_plotter or v.message.isVisible():
            continue
        top_left = v.mapTo(win, v.rect().topLeft())
        region = arr[top_left.y(): top_left.y() + v.height(), top_left.x(): top_left.x() + v.width()]
        assert image_std(region) > 2.0, f"{name}: a 3-D view shows a flat area and no message"
        own = np.asarray(v.screenshot())[..., :3]
        if own.shape[:2] == region.shape[:2]:
            bg = (rgb(v._background) * 255).astype(int)
            drawn = np.abs(own.astype(int) - bg).max(-1) > 24
            if drawn.any():
                agree = (np.abs(region.astype(int) - own.astype(int)).max(-1) <= 40)[drawn].mean()
                assert agree >= 0.8, f"{name}: the window shows {100 * agree:.0f} % of its 3-D view's scene"
    return path


# ---------------------------------------------------------------------------- real mouse input
def send_mouse(widget, kind: str, pos, buttons=None):
    """Send one real Qt mouse event (``kind``: press, move, release; left button) at ``pos``
    (x, y) widget pixels, as a user's mouse does (``QTest.mouseMove`` carries no buttons)."""
    from PySide6 import QtCore, QtGui, QtWidgets

    types = {"press": QtCore.QEvent.MouseButtonPress, "move": QtCore.QEvent.MouseMove,
             "release": QtCore.QEvent.MouseButtonRelease}
    left = QtCore.Qt.LeftButton
    button = QtCore.Qt.NoButton if kind == "move" else left
    if buttons is None:
        buttons = QtCore.Qt.NoButton if kind == "release" else left
    p = QtCore.QPointF(float(pos[0]), float(pos[1]))
    g = QtCore.QPointF(widget.mapToGlobal(p.toPoint()))
    QtWidgets.QApplication.sendEvent(widget, QtGui.QMouseEvent(types[kind], p, g, button, buttons,
                                                               QtCore.Qt.NoModifier))


def mouse_drag(widget, start, end, steps: int = 12):
    """A left-button drag from ``start`` to ``end`` (widget pixels) in ``steps`` moves."""
    from PySide6 import QtWidgets

    send_mouse(widget, "press", start)
    QtWidgets.QApplication.processEvents()
    for k in range(1, steps + 1):
        t = k / steps
        send_mouse(widget, "move", (start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1])))
        QtWidgets.QApplication.processEvents()
    send_mouse(widget, "release", end)
    QtWidgets.QApplication.processEvents()


def mouse_click(widget, pos):
    """A left click (press and release, no move) at ``pos`` widget pixels."""
    from PySide6 import QtWidgets

    send_mouse(widget, "press", pos)
    QtWidgets.QApplication.processEvents()
    send_mouse(widget, "release", pos)
    QtWidgets.QApplication.processEvents()


def view_pixel(viewer, point):
    """Qt pixel (x, y) in a Viewer3D's interactor of a world point (mm)."""
    x, y = viewer.display_position(point)
    p = viewer.plotter
    r = p.devicePixelRatioF()
    return x / r, p.height() - y / r
