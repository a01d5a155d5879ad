"""A 2-D slice view of a CT volume with a mask overlay, crosshair and orientation labels.

Volumes are numpy arrays ``(nz, ny, nx)`` of an image re-oriented to LPS
(index x → patient left, y → posterior, z → superior), so the three views
follow the radiological convention:

- axial: rows y (A at the top), columns x (patient's right on the left);
- coronal: rows z flipped (S at the top), columns x (R on the left);
- sagittal: rows z flipped (S at the top), columns y (A on the left).

Pixels are drawn with their physical aspect (spacing, mm).
"""
from __future__ import annotations

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

ORIENTATIONS = ("axial", "coronal", "sagittal")
LABELS = {"axial": ("A", "P", "R", "L"), "coronal": ("S", "I", "R", "L"),
          "sagittal": ("S", "I", "A", "P")}  # top, bottom, left, right
MASK_COLOURS = {1: (220, 60, 60), 2: (255, 190, 40)}  # atrial body red, appendage amber


def window_to_uint8(img: np.ndarray, width: float, level: float) -> np.ndarray:
    """HU → 0..255 grey with window ``width`` and ``level`` (HU)."""
    lo = level - width / 2.0
    out = (np.asarray(img, dtype=np.float32) - lo) * (255.0 / max(width, 1e-6))
    return np.clip(out, 0, 255).astype(np.uint8)


def slice_of(vol: np.ndarray, orientation: str, index: int) -> np.ndarray:
    """The 2-D display slice (rows top→bottom, columns left→right) of ``vol`` (nz, ny, nx)."""
    if orientation == "axial":
        return vol[index]
    if orientation == "coronal":
        return vol[:, index, :][::-1]
    if orientation == "sagittal":
        return vol[:, :, index][::-1]
    raise ValueError(f"unknown orientation {orientation!r}")


def axis_of(orientation: str) -> int:
    """The volume axis (0 z, 1 y, 2 x) that a view's slice index runs along."""
    return {"axial": 0, "coronal": 1, "sagittal": 2}[orientation]


BRUSH_CURSOR_COLOUR = (80, 255, 120)  # the brush outline (green: seen on grey and on the mask)


class SliceView(QtWidgets.QWidget):
    """Shows one orientation. Signals: ``clicked(zyx)`` (voxel index, on press), ``dragged(zyx)``
    (moved with the left button down), ``released()`` (left button up) and ``scrolled(step)``.

    ``brush_radius_mm`` set (not None): a circle of that radius (mm) follows the mouse,
    centred on the voxel under it (the brush's footprint in this slice).
    """

    clicked = QtCore.Signal(tuple)
    dragged = QtCore.Signal(tuple)
    released = QtCore.Signal()
    scrolled = QtCore.Signal(int)

    def __init__(self, orientation: str, parent=None):
        super().__init__(parent)
        self.orientation = orientation
        self.setMinimumSize(220, 220)
        self.setObjectName(f"slice-{orientation}")
        self.vol = None
        self.mask = None
        self.spacing = (1.0, 1.0, 1.0)  # (sz, sy, sx) mm
        self.cursor_zyx = (0, 0, 0)
        self.width_hu, self.level_hu = 600.0, 200.0
        self.opacity = 0.4
        self._image = None
        self._rect = QtCore.QRectF()
        self.brush_radius_mm: float | None = None
        self.hover_zyx = None  # the voxel under the mouse (None: the mouse is not over the image)
        self.setMouseTracking(True)
        self.setFocusPolicy(QtCore.Qt.ClickFocus)

    # ---- data ------------------------------------------------------------------------------
    def set_volume(self, vol, spacing_zyx, mask=None):
        self.vol, self.mask, self.spacing = vol, mask, tuple(float(s) for s in spacing_zyx)
        self.update_image()

    def set_cursor(self, zyx):
        self.cursor_zyx = tuple(int(v) for v in zyx)
        self.update_image()

    def set_brush(self, radius_mm: float | None):
        """Show (radius in mm) or hide (None) the brush cursor."""
        self.brush_radius_mm = None if radius_mm is None else float(radius_mm)
        self.update()

    def slice_index(self) -> int:
        return self.cursor_zyx[axis_of(self.orientation)]

    def update_image(self):
        """Rebuild the displayed picture (grey + coloured mask)."""
        if self.vol is None:
            self._image = None
            self.update()
            return
        grey = window_to_uint8(slice_of(self.vol, self.orientation, self.slice_index()),
                               self.width_hu, self.level_hu)
        rgb = np.repeat(grey[:, :, None], 3, axis=2).astype(np.float32)
        if self.mask is not None and self.opacity > 0:
            m = slice_of(self.mask, self.orientation, self.slice_index())
            for value, colour in MASK_COLOURS.items():
                sel = m == value
                if sel.any():
                    rgb[sel] = (1 - self.opacity) * rgb[sel] + self.opacity * np.array(colour)
        rgb = np.ascontiguousarray(np.clip(rgb, 0, 255).astype(np.uint8))
        h, w, _ = rgb.shape
        self._buf = rgb  # keep the buffer alive while the QImage uses it
        self._image = QtGui.QImage(rgb.data, w, h, 3 * w, QtGui.QImage.Format_RGB888)
        self.update()

    def pixel_size(self) -> tuple[float, float]:
        """(width, height) of one displayed pixel in mm."""
        sz, sy, sx = self.spacing
        return {"axial": (sx, sy), "coronal": (sx, sz), "sagittal": (sy, sz)}[self.orientation]

    # ---- geometry --------------------------------------------------------------------------
    def _layout_rect(self) -> QtCore.QRectF:
        if self._image is None:
            return QtCore.QRectF()
        pw, ph = self.pixel_size()
        w_mm, h_mm = self._image.width() * pw, self._image.height() * ph
        margin = 18
        avail_w, avail_h = self.width() - 2 * margin, self.height() - 2 * margin
        s = min(avail_w / w_mm, avail_h / h_mm)
        w, h = w_mm * s, h_mm * s
        return QtCore.QRectF((self.width() - w) / 2, (self.height() - h) / 2, w, h)

    def voxel_at(self, pos: QtCore.QPointF):
        """Voxel index (z, y, x) under a widget position, or None outside the image."""
        r = self._layout_rect()
        if r.isEmpty() or not r.contains(pos):
            return None
        col = int((pos.x() - r.left()) / r.width() * self._image.width())
        row = int((pos.y() - r.top()) / r.height() * self._image.height())
        col = min(max(col, 0), self._image.width() - 1)
        row = min(max(row, 0), self._image.height() - 1)
        return self.voxel_from_pixel(row, col)

    def voxel_from_pixel(self, row: int, col: int):
        nz, ny, nx = self.vol.shape
        z, y, x = self.cursor_zyx
        if self.orientation == "axial":
            return (z, row, col)
        if self.orientation == "coronal":
            return (nz - 1 - row, y, col)
        return (nz - 1 - row, col, x)

    def pixel_of_voxel(self, zyx) -> tuple[int, int]:
        """(row, col) of a voxel's in-plane position in this view."""
        nz = self.vol.shape[0]
        z, y, x = zyx
        if self.orientation == "axial":
            return y, x
        if self.orientation == "coronal":
            return nz - 1 - z, x
        return nz - 1 - z, y

    def widget_pos_of_voxel(self, zyx) -> QtCore.QPointF:
        """Centre of a voxel in widget coordinates (for tests and the crosshair)."""
        r = self._layout_rect()
        row, col = self.pixel_of_voxel(zyx)
        return QtCore.QPointF(r.left() + (col + 0.5) / self._image.width() * r.width(),
                              r.top() + (row + 0.5) / self._image.height() * r.height())

    # ---- events ----------------------------------------------------------------------------
    def paintEvent(self, _event):  # noqa: N802
        p = QtGui.QPainter(self)
        p.fillRect(self.rect(), QtGui.QColor("#101214"))
        if self._image is None:
            p.setPen(QtGui.QColor("#bbbbbb"))
            p.drawText(self.rect(), QtCore.Qt.AlignCenter, "no scan")
            return
        r = self._layout_rect()
        p.drawImage(r, self._image)
        c = self.widget_pos_of_voxel(self.cursor_zyx)
        pen = QtGui.QPen(QtGui.QColor(60, 200, 255, 170))
        pen.setWidth(1)
        p.setPen(pen)
        p.drawLine(QtCore.QPointF(r.left(), c.y()), QtCore.QPointF(r.right(), c.y()))
        p.drawLine(QtCore.QPointF(c.x(), r.top()), QtCore.QPointF(c.x(), r.bottom()))
        f = p.font()
        f.setPointSize(10)
        f.setBold(True)
        p.setFont(f)
        p.setPen(QtGui.QColor("#ffd24a"))
        top, bottom, left, right = LABELS[self.orientation]
        W, H = self.width(), self.height()
        p.drawText(QtCore.QRectF(0, 0, W, 18), QtCore.Qt.AlignCenter, top)
        p.drawText(QtCore.QRectF(0, H - 18, W, 18), QtCore.Qt.AlignCenter, bottom)
        p.drawText(QtCore.QRectF(2, 0, 16, H), QtCore.Qt.AlignVCenter | QtCore.Qt.AlignLeft, left)
        p.drawText(QtCore.QRectF(W - 18, 0, 16, H), QtCore.Qt.AlignVCenter | QtCore.Qt.AlignRight,
                   right)
        p.setPen(QtGui.QColor("#dddddd"))
        f.setBold(False)
        f.setPointSize(9)
        p.setFont(f)
        n = self.vol.shape[axis_of(self.orientation)]
        p.drawText(QtCore.QRectF(6, H - 17, W, 16), QtCore.Qt.AlignLeft,
                   f"{self.orientation} {self.slice_index() + 1}/{n}  "
                   f"W{self.width_hu:.0f} L{self.level_hu:.0f}")
        self._paint_brush(p, r)

    def brush_outline(self) -> QtCore.QRectF | None:
        """The brush cursor's circle (widget coordinates), None when it is not drawn."""
        if self.brush_radius_mm is None or self.hover_zyx is None or self._image is None:
            return None
        r = self._layout_rect()
        c = self.widget_pos_of_voxel(self.hover_zyx)
        px_per_mm = r.width() / (self._image.width() * self.pixel_size()[0])
        rad = max(self.brush_radius_mm * px_per_mm, 2.0)
        return QtCore.QRectF(c.x() - rad, c.y() - rad, 2 * rad, 2 * rad)

    def _paint_brush(self, p, r):
        ring = self.brush_outline()
        if ring is None:
            return
        p.setClipRect(r)
        p.setRenderHint(QtGui.QPainter.Antialiasing, True)
        pen = QtGui.QPen(QtGui.QColor(*BRUSH_CURSOR_COLOUR))
        pen.setWidthF(1.5)
        p.setPen(pen)
        p.setBrush(QtCore.Qt.NoBrush)
        p.drawEllipse(ring)
        p.setClipping(False)

    def mousePressEvent(self, event):  # noqa: N802
        self.setFocus()
        if event.button() == QtCore.Qt.LeftButton and self.vol is not None:
            v = self.voxel_at(event.position())
            if v is not None:
                self.clicked.emit(v)

    def mouseMoveEvent(self, event):  # noqa: N802
        if self.vol is None:
            return
        v = self.voxel_at(event.position())
        if v != self.hover_zyx:
            self.hover_zyx = v
            if self.brush_radius_mm is not None:
                self.update()
        if event.buttons() & QtCore.Qt.LeftButton and v is not None:
            self.dragged.emit(v)

    def mouseReleaseEvent(self, event):  # noqa: N802
        if event.button() == QtCore.Qt.LeftButton:
            self.released.emit()

    def leaveEvent(self, event):  # noqa: N802
        self.hover_zyx = None
        if self.brush_radius_mm is not None:
            self.update()
        super().leaveEvent(event)

    def wheelEvent(self, event):  # noqa: N802
        step = 1 if event.angleDelta().y() > 0 else -1
        self.scrolled.emit(step)


class ObliqueSliceView(QtWidgets.QWidget):
    """One oblique CT slice (from :func:`laa_core.surface.reslice.ostium_slices`) with the
    atrium's contour (yellow) and the ostium plane's trace (cyan), drawn square, 1 mm =
    the same number of pixels in both directions. Cardiac window (W 600 / L 200).

    ``clicked(point)``: a left click on the image, the world point (3,) mm under it."""

    clicked = QtCore.Signal(object)
    CONTOUR = QtGui.QColor(255, 215, 0)
    TRACE = QtGui.QColor(40, 210, 255)

    def __init__(self, parent=None, width_hu: float = 600.0, level_hu: float = 200.0):
        super().__init__(parent)
        self.width_hu, self.level_hu = width_hu, level_hu
        self.slice = None
        self._image = None
        self.setMinimumSize(160, 160)

    def set_slice(self, sl: dict | None):
        """Show ``sl`` (one dict of ``ostium_slices``) or nothing (None)."""
        self.slice = sl
        self._image = None
        if sl is not None and sl.get("image") is not None:
            img = np.ascontiguousarray(window_to_uint8(sl["image"], self.width_hu, self.level_hu))
            h, w = img.shape
            self._image = QtGui.QImage(img.data, w, h, w, QtGui.QImage.Format_Grayscale8).copy()
        self.update()

    def _square(self) -> QtCore.QRectF:
        s = min(self.width(), self.height() - 16)
        return QtCore.QRectF((self.width() - s) / 2.0, 16.0, s, s)

    def to_widget(self, uv) -> QtCore.QPointF:
        """Widget position of slice coordinates (u, v) mm (from the slice centre, v up)."""
        r, h = self._square(), self.slice["half_mm"]
        return QtCore.QPointF(r.left() + (uv[0] + h) / (2 * h) * r.width(),
                              r.top() + (h - uv[1]) / (2 * h) * r.height())

    def from_widget(self, pos) -> np.ndarray | None:
        """The world point (3,) mm at widget position ``pos`` (QPointF), None off the image."""
        if self.slice is None:
            return None
        r, h = self._square(), self.slice["half_mm"]
        if r.width() <= 0 or not r.contains(pos):
            return None
        u = (pos.x() - r.left()) / r.width() * 2 * h - h
        v = h - (pos.y() - r.top()) / r.height() * 2 * h
        sl = self.slice
        return np.asarray(sl["centre"], float) + u * np.asarray(sl["u"], float) + v * np.asarray(sl["v"], float)

    def mousePressEvent(self, event):  # noqa: N802
        if event.button() == QtCore.Qt.LeftButton:
            point = self.from_widget(event.position())
            if point is not None:
                self.clicked.emit(point)

    def paintEvent(self, _event):  # noqa: N802
        p = QtGui.QPainter(self)
        p.fillRect(self.rect(), QtGui.QColor("#101214"))
        p.setPen(QtGui.QColor("#dddddd"))
        name = self.slice["name"] if self.slice else ""
        p.drawText(QtCore.QRectF(4, 0, self.width() - 8, 16), QtCore.Qt.AlignLeft, name)
        if self.slice is None:
            return
        r = self._square()
        if self._image is not None:
            p.drawImage(r, self._image)
        else:
            p.drawText(r, QtCore.Qt.AlignCenter, "no CT for this patient")
        p.setClipRect(r)
        p.setRenderHint(QtGui.QPainter.Antialiasing)
        pen = QtGui.QPen(self.CONTOUR)
        pen.setWidthF(1.5)
        p.setPen(pen)
        for c in self.slice["contours"]:
            pts = [self.to_widget(q) for q in c]
            p.drawPolyline(QtGui.QPolygonF(pts))
        pen = QtGui.QPen(self.TRACE)
        pen.setWidthF(2.0)
        p.setPen(pen)
        for a, b in self.slice["trace"]:
            p.drawLine(self.to_widget(a), self.to_widget(b))
        if self.slice["name"] == "in the plane":
            c = self.to_widget((0.0, 0.0))
            p.drawEllipse(c, 3.0, 3.0)
        sides = self.side_labels()
        if sides:   # which side of the trace is which (the normal points into the appendage: up)
            p.setPen(self.TRACE)
            p.drawText(r.adjusted(6, 4, -6, -4), QtCore.Qt.AlignLeft | QtCore.Qt.AlignTop, sides[0])
            p.drawText(r.adjusted(6, 4, -6, -4), QtCore.Qt.AlignLeft | QtCore.Qt.AlignBottom, sides[1])

    def side_labels(self) -> tuple[str, str] | None:
        """(top, bottom) words of a slice along the LAA's axis (its rows run along the plane's
        normal, which points into the appendage), None for the plane's own slice."""
        if self.slice is None or not self.slice.get("trace"):
            return None
        return ("LAA side ↑", "atrial body ↓")
