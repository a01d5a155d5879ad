"""Patient tab: what is known about the selected patient and what to do next."""
from __future__ import annotations

import html

from PySide6 import QtCore, QtWidgets

from app.views.covariates_panel import CovariateEditor
from app.views.panel import Panel
from laa_core.measurements import format_measurements

STEPS = (("scan", "CT scan imported", "File > Import CT…"),
         ("mask_model", "CNN segmentation", "Segmentation tab > Run CNN"),
         ("reviewed", "Segmentation reviewed", "Segmentation tab > Accept segmentation"),
         ("atrium", "Atrium surface", "accept the segmentation, or File > Import atrium mesh…"),
         ("plane", "Ostium plane placed", "Ostium tab"),
         ("laa", "LAA mesh ready", "Ostium tab > Accept LAA, or File > Import LAA mesh…"),
         ("distances", "Elastic distances to the cohort", "Jobs > Compute pairwise distances"))



class PatientPanel(Panel):
    title = "Patient"
    shows = frozenset({"scan", "mask", "atrium", "laa", "distances"})

    def __init__(self, window, parent=None):
        super().__init__(window, parent)
        lay = QtWidgets.QVBoxLayout(self)
        self.text = QtWidgets.QLabel()
        self.text.setObjectName("patient-summary")
        self.text.setTextFormat(QtCore.Qt.RichText)
        self.text.setAlignment(QtCore.Qt.AlignTop | QtCore.Qt.AlignLeft)
        self.text.setWordWrap(True)
        self.text.setStyleSheet("font-size:13px; padding:16px;")
        scroll = QtWidgets.QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setWidget(self.text)
        lay.addWidget(scroll, 1)
        self.editor = CovariateEditor(window)   # the patient's clinical fields
        lay.addWidget(self.editor)

    def refresh(self):
        self.editor.load(self.project, self.patient_id)
        if self.project is None:
            self.text.setText("<h2>No project open</h2><p>Use File &gt; Open project…, "
                              "File &gt; New project…, or start with <code>--demo</code>.</p>")
            return
        if not self.patient_id:
            n = len(self.window_.patient_ids())
            self.text.setText(f"<h2>{n} patients</h2><p>Select a patient in the list on the "
                              "left. Drop CT files or meshes on the window to import them.</p>")
            return
        p = self.project.get_patient(self.patient_id)
        state = dict(getattr(p, "state", {}) or {})
        parts = [f"<h2>Patient {html.escape(str(p.id))}</h2>"]
        if getattr(p, "name", None) and p.name != p.id:
            parts.append(f"<p>name: {html.escape(str(p.name))} "
                         "<span style='color:#777'>(shown here only, never in reports)</span></p>")
        if getattr(p, "created", None):
            parts.append(f"<p style='color:#555'>added {html.escape(str(p.created))}</p>")
        scan_warnings = ((getattr(p, "meta", None) or {}).get("scan") or {}).get("warnings") or []
        if scan_warnings and state.get("scan"):
            parts.append("<h3 style='color:#a05a00'>Check the scan</h3><ul>"
                         + "".join(f"<li>{html.escape(str(w))}</li>" for w in scan_warnings) + "</ul>")
        parts.append("<h3>Workflow</h3><table cellpadding='3'>")
        for key, label, how in STEPS:
            ok = bool(state.get(key))
            mark = "<span style='color:#2a7a2a'>✓</span>" if ok else "<span style='color:#999'>○</span>"
            hint = "" if ok else f"<span style='color:#777'> — {html.escape(how)}</span>"
            parts.append(f"<tr><td>{mark}</td><td>{label}{hint}</td></tr>")
        parts.append("</table>")
        try:
            m = self.project.get_measurements(self.patient_id)
        except Exception:
            m = None
        rows = format_measurements(m)
        if rows:
            parts.append("<h3>LAA measurements</h3><table cellpadding='3'>")
            parts += [f"<tr><td>{a}</td><td align='right'><b>{b}</b></td></tr>" for a, b in rows]
            parts.append("</table>")
        plane = None
        try:
            plane = self.project.get_plane(self.patient_id)
        except Exception:
            pass
        if plane:
            o = ", ".join(f"{v:.1f}" for v in plane.get("origin", []))
            n = ", ".join(f"{v:.2f}" for v in plane.get("normal", []))
            parts.append(f"<h3>Ostium plane ({html.escape(str(plane.get('source', '')))})</h3>"
                         f"<p>origin ({o}) mm, normal ({n})</p>")
        self.text.setText("".join(parts))
