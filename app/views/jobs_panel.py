"""The jobs dock: one row per background job with a progress bar, ETA and Cancel.

The rows sit in a scroll area: the panel asks for room for at most ``VISIBLE_ROWS`` rows
(``preferred_height``) and says when that changes (``rows_changed``), so the window sizes
its dock to fit a few jobs, scrolls past them, and shrinks the dock again when finished
rows are cleared.
"""
from __future__ import annotations

from PySide6 import QtCore, QtWidgets

from app.views.elided_label import ElidedLabel
from app.workers import Job, JobManager
from laa_core.system import format_eta


class JobRow(QtWidgets.QWidget):
    """One job: name, progress bar, message, Cancel. The name and the message have fixed widths
    (elided, the full text in the tooltip), so every row's bar starts and ends at the same x
    (they followed each name's and message's length)."""

    NAME_WIDTH = 200
    INFO_WIDTH = 320

    def __init__(self, job: Job, parent=None):
        super().__init__(parent)
        self.job = job
        lay = QtWidgets.QHBoxLayout(self)
        lay.setContentsMargins(6, 2, 6, 2)
        self.name = ElidedLabel(job.name)
        self.name.setFixedWidth(self.NAME_WIDTH)
        self.bar = QtWidgets.QProgressBar()
        self.bar.setRange(0, 1000)
        self.bar.setFormat("%p%")
        self.bar.setTextVisible(True)
        self.info = ElidedLabel("starting…")
        self.info.setFixedWidth(self.INFO_WIDTH)
        self.cancel_button = QtWidgets.QPushButton("Cancel")
        self.cancel_button.setObjectName(f"cancel-{job.kind}")
        self.cancel_button.clicked.connect(self.cancel)
        for w in (self.name, self.bar, self.info, self.cancel_button):
            lay.addWidget(w)
        lay.setStretch(1, 1)
        job.progress.connect(self._on_progress)
        job.state_changed.connect(self._on_state)

    def cancel(self):
        """The Cancel button: the job stops and stores nothing, unless it is already storing."""
        if self.job.cancel():
            self.info.setText("cancelling…")
            self.cancel_button.setEnabled(False)
        elif self.job.active:
            self.info.setText("storing the result: too late to cancel")
            self.cancel_button.setEnabled(False)

    @QtCore.Slot(float, float, str)
    def _on_progress(self, fraction, eta, message):
        self.bar.setValue(int(round(fraction * 1000)))
        parts = [p for p in (message, format_eta(eta)) if p]
        self.info.setText(" · ".join(parts))

    @QtCore.Slot(str)
    def _on_state(self, state):
        if state == "done":
            self.bar.setValue(1000)
            self.info.setText("done")
        elif state == "failed":
            self.info.setText("failed: " + self.job.error)
        elif state == "cancelled":
            self.info.setText("cancelled")
        self.cancel_button.setEnabled(state in ("queued", "running"))


class JobsPanel(QtWidgets.QWidget):
    """Lists the jobs of a JobManager, newest at the top; finished rows can be cleared.

    ``rows_changed(n)``: rows were added or cleared (the window resizes its dock).
    """

    VISIBLE_ROWS = 3
    rows_changed = QtCore.Signal(int)

    def __init__(self, manager: JobManager, parent=None):
        super().__init__(parent)
        self.manager = manager
        self.rows: list[JobRow] = []
        outer = QtWidgets.QVBoxLayout(self)
        outer.setContentsMargins(2, 2, 2, 2)
        outer.setSpacing(2)
        top = QtWidgets.QHBoxLayout()
        self.empty = QtWidgets.QLabel("No background jobs.")
        self.empty.setStyleSheet("color:#666")
        self.clear_button = QtWidgets.QPushButton("Clear finished")
        self.clear_button.clicked.connect(self.clear_finished)
        top.addWidget(self.empty)
        top.addStretch(1)
        top.addWidget(self.clear_button)
        outer.addLayout(top)
        self._top = top
        holder = QtWidgets.QWidget()
        self.list = QtWidgets.QVBoxLayout(holder)
        self.list.setContentsMargins(0, 0, 0, 0)
        self.list.setSpacing(0)
        self.list.addStretch(1)
        self.scroll = QtWidgets.QScrollArea()
        self.scroll.setObjectName("jobs-scroll")
        self.scroll.setWidgetResizable(True)
        self.scroll.setFrameShape(QtWidgets.QFrame.NoFrame)
        self.scroll.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarAlwaysOff)
        self.scroll.setWidget(holder)
        self.scroll.setMinimumHeight(0)
        self.scroll.hide()
        outer.addWidget(self.scroll, 1)
        manager.job_added.connect(self.add_job)

    def row_height(self) -> int:
        return self.rows[0].sizeHint().height() if self.rows else 0

    def preferred_height(self) -> int:
        """Height (px) that shows the header and up to ``VISIBLE_ROWS`` rows (then it scrolls)."""
        m = self.layout().contentsMargins()
        head = self._top.sizeHint().height() + m.top() + m.bottom()
        n = min(len(self.rows), self.VISIBLE_ROWS)
        return head + (n * self.row_height() + self.layout().spacing() + 2 if n else 0)

    def sizeHint(self):  # noqa: N802
        return QtCore.QSize(super().sizeHint().width(), self.preferred_height())

    def minimumSizeHint(self):  # noqa: N802 - never forces the dock taller than the header
        return QtCore.QSize(super().minimumSizeHint().width(),
                            self._top.sizeHint().height() + 4)

    @QtCore.Slot(object)
    def add_job(self, job: Job):
        row = JobRow(job, self)
        self.rows.insert(0, row)
        self.list.insertWidget(0, row)
        self.empty.hide()
        self.scroll.show()
        self.scroll.verticalScrollBar().setValue(0)
        self.updateGeometry()
        self.rows_changed.emit(len(self.rows))

    def row_for(self, job: Job) -> JobRow | None:
        return next((r for r in self.rows if r.job is job), None)

    def clear_finished(self):
        for row in [r for r in self.rows if not r.job.active]:
            self.rows.remove(row)
            row.setParent(None)
            row.deleteLater()
        self.empty.setVisible(not self.rows)
        self.scroll.setVisible(bool(self.rows))
        self.updateGeometry()
        self.rows_changed.emit(len(self.rows))
