"""Clinical covariates in the GUI (thin: the values and the statistics come from laa_core).

- :class:`CovariateEditor`: the Patient tab's form for the selected patient's fields; Save calls
  :func:`laa_core.cohort.covariates.set_values` (checked, one transaction).
- :class:`CovariateTools`: what the Cohort tab adds: a "Colour by" box (cluster, or any field
  with data) for the map and a "Covariates" page with the per-cluster table and the tests of
  :func:`laa_core.analysis.covariate_stats.project_covariates`, plus CSV import/export.

Values are sensitive: nothing here logs them. Changes are announced with
``window.patient_changed.emit(pid or None, "covariates")``.
"""
from __future__ import annotations

import html

from PySide6 import QtCore, QtWidgets

from laa_core.cohort import covariates as cov

NOT_RECORDED = "not recorded"
YES_COLOUR, NO_COLOUR, MISSING_COLOUR = "#d62728", "#6baed6", "#cfcfcf"
LEVEL_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf")


def value_colours(field, values: dict) -> tuple[dict, list[tuple[str, str]]]:
    """``({pid: colour}, legend [(text, colour)])`` of one field's values (None: not recorded).

    The legend names the values only (the "Colour by" box names the field).

    yes/no: red / blue; categories: one colour per level; numbers: viridis from the lowest to
    the highest value; not recorded: light grey.
    """
    import matplotlib

    colours, legend = {}, []
    present = {pid: v for pid, v in values.items() if v is not None}
    if field.kind == "yesno":
        colours = {pid: YES_COLOUR if v else NO_COLOUR for pid, v in present.items()}
        legend = [("yes", YES_COLOUR), ("no", NO_COLOUR)]
    elif field.kind == "category":
        level_colour = {lv: LEVEL_COLOURS[i % len(LEVEL_COLOURS)] for i, lv in enumerate(field.categories)}
        colours = {pid: level_colour[v] for pid, v in present.items() if v in level_colour}
        legend = [(lv, c) for lv, c in level_colour.items()]
    elif present:
        lo, hi = min(present.values()), max(present.values())
        cmap = matplotlib.colormaps["viridis"]
        span = (hi - lo) or 1.0
        colours = {pid: matplotlib.colors.to_hex(cmap((v - lo) / span)) for pid, v in present.items()}
        unit = f" {field.unit}" if field.unit else ""
        for frac in (0.0, 0.5, 1.0):
            legend.append((f"{lo + frac * (hi - lo):.4g}{unit}", matplotlib.colors.to_hex(cmap(frac))))
    if len(present) < len(values):
        legend.append((NOT_RECORDED, MISSING_COLOUR))
    colours.update({pid: MISSING_COLOUR for pid in values if pid not in colours})
    return colours, legend


def ask_include_covariates(window) -> bool:
    """Ask whether a cohort report gets the covariates pages (False without a question when the
    project has no covariate recorded). They are sensitive, so the default answer is the user's."""
    if window.project is None or not any(cov.counts(window.project).values()):
        return False
    return bool(window.ask("Cohort report", "Add the clinical covariates pages (totals per cluster and the "
                                            "tests of association)? Clinical data are sensitive: include them "
                                            "only if the report may carry them."))


# ---------------------------------------------------------------------------- Patient tab
class CovariateEditor(QtWidgets.QGroupBox):
    """One input per clinical field of the selected patient; Save stores them all at once."""

    def __init__(self, window, parent=None):
        super().__init__("Clinical covariates", parent)
        self.window_ = window
        self.project = None
        self.patient_id = None
        self.inputs: dict = {}
        self.setObjectName("covariate-editor")
        lay = QtWidgets.QVBoxLayout(self)
        self.form = QtWidgets.QFormLayout()
        lay.addLayout(self.form)
        row = QtWidgets.QHBoxLayout()
        self.save_button = QtWidgets.QPushButton("Save covariates")
        self.revert_button = QtWidgets.QPushButton("Revert")
        self.note = QtWidgets.QLabel("")
        self.note.setStyleSheet("color:#8B0000")
        row.addWidget(self.save_button)
        row.addWidget(self.revert_button)
        row.addWidget(self.note, 1)
        lay.addLayout(row)
        self.save_button.clicked.connect(self.save)
        self.revert_button.clicked.connect(lambda: self.load(self.project, self.patient_id, force=True))
        window.patient_changed.connect(self._on_changed)

    def _on_changed(self, pid, what):
        if what == "covariates" and (pid is None or pid == self.patient_id):
            self.load(self.project, self.patient_id, force=True)

    def load(self, project, pid, force: bool = False):
        """Show ``pid``'s stored values (the form is rebuilt when the project's fields change)."""
        if not force and (project, pid) == (self.project, self.patient_id) and self.inputs:
            return
        self.project, self.patient_id = project, pid
        self.setVisible(project is not None and pid is not None)
        if project is None or pid is None:
            return
        fields = cov.fields(project)
        if [f.name for f in fields] != list(self.inputs):
            self._build_form(fields)
        values = cov.get_values(project, pid)
        for f in fields:
            w = self.inputs[f.name]
            v = values.get(f.name)
            if isinstance(w, QtWidgets.QLineEdit):
                w.setText(cov.format_value(f, v))
            else:
                w.setCurrentText(NOT_RECORDED if v is None else cov.format_value(f, v))
        synthetic = project.get_setting(cov.SYNTHETIC_SETTING)
        self.note.setText("synthetic demo values" if synthetic else "")

    def _build_form(self, fields):
        while self.form.rowCount():
            self.form.removeRow(0)
        self.inputs = {}
        for f in fields:
            if f.kind == "number":
                w = QtWidgets.QLineEdit()
                w.setPlaceholderText(f.describe())
            else:
                w = QtWidgets.QComboBox()
                w.addItems([NOT_RECORDED] + (["yes", "no"] if f.kind == "yesno" else list(f.categories)))
            w.setObjectName(f"covariate-{f.name}")
            w.setMaximumWidth(280)
            w.setToolTip(f.describe())
            self.inputs[f.name] = w
            self.form.addRow(f.label + (f" ({f.unit})" if f.unit else ""), w)

    def values(self) -> dict:
        """``{field name: text}`` as entered ("" = not recorded)."""
        out = {}
        for name, w in self.inputs.items():
            text = w.text() if isinstance(w, QtWidgets.QLineEdit) else w.currentText()
            out[name] = "" if text == NOT_RECORDED else text
        return out

    def save(self) -> bool:
        if self.project is None or self.patient_id is None:
            return False
        pid = self.patient_id
        with self.window_.busy_and_report("Save covariates") as outcome:
            cov.set_values(self.project, pid, self.values())
        if outcome.ok:
            self.window_.status(f"Covariates of {pid} saved.")
            self.window_.patient_changed.emit(pid, "covariates")
        return outcome.ok


# ---------------------------------------------------------------------------- Cohort tab
class CovariateTools(QtCore.QObject):
    """The Cohort tab's "Colour by" box and "Covariates" page (``panel``: the CohortPanel)."""

    colour_changed = QtCore.Signal()

    def __init__(self, panel):
        super().__init__(panel)
        self.panel = panel
        self.colour_box = _FieldBox(self)
        self.colour_box.setToolTip("Colour the cohort map by cluster or by a clinical covariate")
        self.colour_box.currentIndexChanged.connect(lambda _i: self.colour_changed.emit())
        self.page = self._build_page()
        self.stats: dict | None = None
        self.legend: list = []              # [(text, colour)] of the covariate colouring, [] by cluster
        self.map_colours: dict | None = None  # {pid: colour} of the covariate colouring, None by cluster
        self._stale = False
        panel.window_.patient_changed.connect(self._on_changed)

    def _on_changed(self, pid, what):
        """Stored covariates changed (an edit, an import): recolour the map, redraw the page."""
        if what != "covariates":
            return
        self.colour_changed.emit()
        self._stale = True
        if self.page.isVisible():
            self.draw(self.panel.project, self.panel.labels())

    def _on_page_shown(self):
        if self._stale:
            self.draw(self.panel.project, self.panel.labels())

    # -- colouring ------------------------------------------------------------------------
    def field_name(self) -> str | None:
        """The field the map is coloured by (None: by cluster)."""
        return self.colour_box.currentData()

    def colours(self, project, cluster_colours: dict) -> dict:
        """``{pid: colour}`` for the map: ``cluster_colours`` unless a field is chosen."""
        name = self.field_name()
        self.legend, self.map_colours = [], None
        if project is None or name is None:
            return dict(cluster_colours)
        try:
            field = cov.get_field(project, name)
        except cov.CovariateError:   # the field was removed meanwhile
            self.colour_box.setCurrentIndex(0)
            return dict(cluster_colours)
        table = cov.table(project, list(cluster_colours))
        colours, self.legend = value_colours(field, {pid: table[pid].get(name) for pid in cluster_colours})
        self.map_colours = colours
        return colours

    def draw_legend(self, viewer):
        """The covariate legend in the 3-D map (removed when colouring by cluster)."""
        if not viewer.has_plotter:
            return
        p = viewer.plotter
        p.remove_legend()
        if self.legend:
            p.add_legend([[text, colour] for text, colour in self.legend], bcolor="white",
                         size=(0.2, 0.045 * len(self.legend)), loc="lower left", face="rectangle")

    # -- the page -------------------------------------------------------------------------
    def _build_page(self):
        page = _Page(self._on_page_shown)
        page.setObjectName("covariates-page")
        lay = QtWidgets.QVBoxLayout(page)
        bar = QtWidgets.QHBoxLayout()
        self.import_button = QtWidgets.QPushButton("Import CSV…")
        self.export_button = QtWidgets.QPushButton("Export CSV…")
        self.import_button.setToolTip("Covariates keyed by patient_id; every row is checked, all or nothing")
        self.field_button = QtWidgets.QPushButton("Add field…")
        self.field_button.setToolTip("A user-defined field: lvef:number:0-100, smoker:yesno, rhythm:category:sinus|af")
        bar.addWidget(self.import_button)
        bar.addWidget(self.export_button)
        bar.addWidget(self.field_button)
        bar.addStretch(1)
        lay.addLayout(bar)
        self.banner = QtWidgets.QLabel("")
        self.banner.setWordWrap(True)
        self.banner.setTextFormat(QtCore.Qt.RichText)
        lay.addWidget(self.banner)
        self.summary = _table()
        self.tests = _table()
        split = QtWidgets.QSplitter(QtCore.Qt.Vertical)
        split.addWidget(self.summary)
        split.addWidget(self.tests)
        lay.addWidget(split, 1)
        self.footer = QtWidgets.QLabel("")
        self.footer.setWordWrap(True)
        self.footer.setTextFormat(QtCore.Qt.RichText)
        self.footer.setStyleSheet("color:#333")
        lay.addWidget(self.footer)
        self.import_button.clicked.connect(self.import_dialog)
        self.export_button.clicked.connect(self.export_dialog)
        self.field_button.clicked.connect(self.field_dialog)
        return page

    def draw(self, project, labels: dict):
        """Fill the page for the clusters ``labels`` ``{pid: cluster}`` of the map."""
        from laa_core.analysis.covariate_stats import project_covariates
        from laa_core.report.covariates import effect_text, fmt_p, measurement_rows, note_text, summary_rows

        self.stats = None
        self._stale = False
        if project is None or not labels:
            self.banner.setText("No clustering to compare the covariates with.")
            self.summary.setRowCount(0)
            self.tests.setRowCount(0)
            return
        with self.panel.busy_and_report("Covariates") as outcome:
            stats = project_covariates(project, {"labels": labels})
        if not outcome.ok:
            return
        self.stats = stats
        clusters = [str(c) for c in stats["clusters"]]
        n = stats["n_patients"]
        rows, empty = summary_rows(stats)
        head = ["Field"] + [f"Cluster {c} (n = {stats['sizes'][c]})" for c in clusters] + [f"All (n = {n})"]
        meas = measurement_rows(stats)
        _fill(self.summary, head, rows + ([["Shape measurements"] + [""] * (len(head) - 1)] if meas else []) + meas)
        test_rows = [[f["label"], f["test"].get("test") or "not tested", fmt_p(f["test"].get("p")),
                      effect_text(f["test"]), f"{f['n_with_data']} of {n}", note_text(f["test"])]
                     for f in stats["fields"] if f["n_with_data"]]
        _fill(self.tests, ["Field", "Test", "p", "Effect size", "Patients with data", "Note"], test_rows)
        parts = []
        if project.get_setting(cov.SYNTHETIC_SETTING):
            parts.append("<b style='color:#8B0000'>SYNTHETIC demo covariates: made up, no real patient.</b>")
        if not rows:
            parts.append("No covariate is recorded for the clustered patients: Import CSV… or edit them in "
                         "the Patient tab.")
        elif empty:
            parts.append("No data for: " + html.escape(", ".join(empty)) + ".")
        self.banner.setText(" ".join(parts))
        lm = stats["logistic"]
        if lm["fitted"]:
            terms = "; ".join(f"{html.escape(t['term'])}: OR {t['odds_ratio']:.2f} "
                              f"({t['ci_low']:.2f}–{t['ci_high']:.2f}), p {fmt_p(t['p'])}" for t in lm["terms"])
            model = (f"<b>Prior stroke/TIA, adjusted for CHA₂DS₂-VASc</b> (reference cluster {lm['reference']}, "
                     f"{lm['n']} patients, {lm['events']} events): {terms}; {lm['cluster_test']}: "
                     f"p {fmt_p(lm['cluster_p'])}.")
        else:
            model = f"<b>Logistic model of prior stroke/TIA not fitted</b>: {html.escape(lm['reason'])}."
        self.footer.setText(f"{model}<br><span style='color:#555'>{html.escape(stats['p_value_sentence'])}</span>")

    # -- fields and CSV -------------------------------------------------------------------
    def field_dialog(self):
        spec, ok = QtWidgets.QInputDialog.getText(
            self.page, "Add a covariate field", "NAME:KIND[:DETAIL], e.g. lvef:number:0-100, nyha:number:1-4:int, "
            "smoker:yesno, rhythm:category:sinus|af")
        if ok and spec.strip():
            self.add_field(spec)

    def add_field(self, spec: str) -> bool:
        """Define a user field from its ``NAME:KIND[:DETAIL]`` text (see laa_core's parse_field_spec)."""
        project = self.panel.project
        if project is None:
            return False
        with self.panel.busy_and_report("Add field") as outcome:
            f = cov.define_field(project, cov.parse_field_spec(spec))
        if outcome.ok:
            self.panel.status(f"Field {f.name} added ({f.describe()}).")
            self.panel.window_.patient_changed.emit(None, "covariates")
        return outcome.ok

    def import_dialog(self):
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self.page, "Import covariates", "", "CSV (*.csv *.txt)")
        if path:
            self.import_csv(path)

    def import_csv(self, path) -> bool:
        project = self.panel.project
        if project is None:
            return False
        with self.panel.busy_and_report("Import covariates") as outcome:
            s = cov.import_csv(project, path)
        if outcome.ok:
            self.panel.status(f"Imported covariates of {s.rows} patients ({s.values_set} values).")
            self.panel.window_.patient_changed.emit(None, "covariates")
        return outcome.ok

    def export_dialog(self):
        path, _ = QtWidgets.QFileDialog.getSaveFileName(self.page, "Export covariates", "covariates.csv",
                                                        "CSV (*.csv)")
        if path:
            with self.panel.busy_and_report("Export covariates") as outcome:
                n = cov.export_csv(self.panel.project, path, force=True)  # the dialog asked about replacing
            if outcome.ok:
                self.panel.status(f"Covariates of {n} patients written to {path}")


class _Page(QtWidgets.QWidget):
    """The Covariates page: calls ``on_show`` whenever it is shown (to redraw when stale)."""

    def __init__(self, on_show):
        super().__init__()
        self._on_show = on_show

    def showEvent(self, event):  # noqa: N802
        super().showEvent(event)
        self._on_show()


class _FieldBox(QtWidgets.QComboBox):
    """'Colour: cluster' plus every field with data; refilled from the project when opened."""

    def __init__(self, tools):
        super().__init__()
        self.tools = tools
        self.setObjectName("colour-by")
        self.addItem("Colour: cluster", None)
        self.setSizeAdjustPolicy(QtWidgets.QComboBox.AdjustToMinimumContentsLengthWithIcon)
        self.setMinimumContentsLength(16)

    def refill(self):
        project = self.tools.panel.project
        current = self.currentData()
        self.blockSignals(True)
        self.clear()
        self.addItem("Colour: cluster", None)
        if project is not None:
            counts = cov.counts(project)
            for f in cov.fields(project):
                if counts.get(f.name):
                    self.addItem(f"Colour: {f.label}", f.name)
        i = self.findData(current)
        self.setCurrentIndex(max(i, 0))
        self.blockSignals(False)
        if self.currentData() != current:
            self.tools.colour_changed.emit()

    def select(self, name):
        """Colour by field ``name`` (None: cluster), as a user picking it would."""
        self.refill()
        self.setCurrentIndex(max(self.findData(name), 0))

    def showPopup(self):  # noqa: N802
        self.refill()
        super().showPopup()


def _table() -> QtWidgets.QTableWidget:
    t = QtWidgets.QTableWidget(0, 0)
    t.verticalHeader().hide()
    t.setEditTriggers(QtWidgets.QAbstractItemView.NoEditTriggers)
    t.horizontalHeader().setSectionResizeMode(QtWidgets.QHeaderView.ResizeToContents)
    return t


def _fill(t: QtWidgets.QTableWidget, header: list[str], rows: list[list[str]]):
    t.setColumnCount(len(header))
    t.setHorizontalHeaderLabels(header)
    t.setRowCount(len(rows))
    for r, row in enumerate(rows):
        for c, text in enumerate(row):
            t.setItem(r, c, QtWidgets.QTableWidgetItem(str(text)))
