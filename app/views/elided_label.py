"""A one-line label that never widens its layout: a long text is elided, the full text is its tooltip."""
from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets


class ElidedLabel(QtWidgets.QLabel):
    """A QLabel for status lines: shows as much of ``text()`` as fits, ending in "…".

    Its minimum width is small, so a long message never pushes the window's docks
    aside; when the text does not fit, the tooltip holds all of it.
    """

    def __init__(self, text: str = "", parent=None):
        super().__init__(text, parent)
        self.setSizePolicy(QtWidgets.QSizePolicy.Preferred, QtWidgets.QSizePolicy.Preferred)
        self.setMinimumWidth(40)
        self._sync_tooltip()

    def setText(self, text: str):  # noqa: N802
        super().setText(text)
        self._sync_tooltip()

    def displayed_text(self) -> str:
        """The text as drawn at the label's current width."""
        return self.fontMetrics().elidedText(self.text(), QtCore.Qt.ElideRight,
                                             max(self.contentsRect().width(), 0))

    def is_elided(self) -> bool:
        return self.displayed_text() != self.text()

    def _sync_tooltip(self):
        self.setToolTip(self.text() if self.is_elided() else "")

    def minimumSizeHint(self):  # noqa: N802
        return QtCore.QSize(max(40, self.minimumWidth()), super().minimumSizeHint().height())

    def sizeHint(self):  # noqa: N802
        return QtCore.QSize(min(super().sizeHint().width(), 400), super().sizeHint().height())

    def resizeEvent(self, event):  # noqa: N802
        super().resizeEvent(event)
        self._sync_tooltip()

    def paintEvent(self, _event):  # noqa: N802
        p = QtGui.QPainter(self)
        p.setPen(self.palette().color(QtGui.QPalette.WindowText))
        p.drawText(self.contentsRect(), int(self.alignment()) | QtCore.Qt.TextSingleLine,
                   self.displayed_text())
