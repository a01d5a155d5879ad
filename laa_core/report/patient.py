"""The patient report (PDF): the LAA from three views with its ostium, measurements, cluster.

Privacy: the pseudonymous project ID by default; the name only with
``include_name=True`` and only when the user entered one; nothing from
DICOM headers.
"""
from __future__ import annotations

from pathlib import Path


import laa_core
from laa_core import render
from laa_core.analysis import assign
from laa_core.measurements import MEASUREMENTS

from . import figures
from .common import (FORMAT_NOTE, RESEARCH_NOTE, ReportError, array_image, esc, f3,
                     fmt_meas, make_doc, png_image, styles, table)
from .data import cohort_matrix, project_name, report_date, require_clustering

VIEW_PX = 300
VIEW_TITLES = {"front": "Front", "side": "Side", "ostium": "Into the ostium"}


def patient_assignment(project, pid: str, result: dict, placement: dict | None = None) -> dict:
    """Cluster, confidence, MDS position and distance to each medoid of patient ``pid``.

    A member of the clustering: its K-means label, the soft-assignment
    confidence at its MDS position (see :mod:`laa_core.analysis.placement`) and
    its elastic distances to the medoids from the stored matrix. Otherwise
    ``placement`` (the dict of :func:`laa_core.analysis.place`) must be given.
    """
    ids = list(result.get("ids") or result["labels"])
    if pid in result["labels"]:
        a = assign(result, result["mds"][pid])
        D = cohort_matrix(project, result)
        i = ids.index(pid)
        return {"cluster": int(result["labels"][pid]), "confidence": a["confidence"],
                "position": list(result["mds"][pid]), "member": True,
                "medoid_distances": {c: float(D[i, ids.index(m)]) for c, m in result["medoids"].items()}}
    if placement is not None:
        return {"cluster": int(placement["cluster"]), "confidence": float(placement["confidence"]),
                "position": list(placement["position"]), "member": False,
                "medoid_distances": {str(c): float(v) for c, v in placement["medoid_distances"].items()}}
    d = getattr(project, "root", "DIR")
    raise ReportError(f"patient {pid} is not in the latest clustering; re-run `laa-studio cluster {d}` "
                      f"or place it with `laa-studio place {d} MESH --json placement.json` and pass that file")


def build_patient_report(project, patient_id: str, out, include_name: bool = False, date=None,
                         placement: dict | None = None) -> Path:
    """Write the report of one patient of ``project`` to ``out``; returns the path.

    Needs the patient's LAA mesh and the project's latest clustering (or a
    ``placement`` dict for a patient outside it). ``date``: the date printed
    (default: the clustering run's date) for reproducible bytes.
    """
    from reportlab.lib.units import mm
    from reportlab.platypus import KeepTogether, Paragraph, Spacer, Table

    pid = str(patient_id)
    try:
        patient = project.get_patient(pid)
    except ValueError:
        raise ReportError(f"no patient {pid} in the project at {getattr(project, 'root', '')}; "
                          "`laa-studio list` shows the IDs") from None
    mesh = project.get_mesh(pid, "laa")
    if mesh is None:
        raise ReportError(f"patient {pid} has no LAA mesh; clip the LAA first (`laa-studio clip`)")
    result = require_clustering(project)
    asg = patient_assignment(project, pid, result, placement)
    meas = project.get_measurements(pid) or {}
    st = styles()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    name = project_name(project)
    when = report_date(result, date)
    color = figures.cluster_rgb(asg["cluster"])
    views = render.render_views(mesh, views=tuple(VIEW_TITLES), size=(VIEW_PX, VIEW_PX), color=color)

    story = [Paragraph("LAA Studio patient report", st["title"]), Paragraph(RESEARCH_NOTE, st["note"])]
    rows = [["Patient ID", esc(pid)]]
    if include_name and patient.name:
        rows.append(["Name", esc(patient.name)])
    rows += [["Project", esc(name)], ["Date", esc(when)],
             ["Software", f"LAA Studio (laa_core) {laa_core.__version__}"]]
    story += [table(rows, col_widths=[40 * mm, 140 * mm], header=False, font_size=9), Spacer(1, 1 * mm),
              Paragraph(FORMAT_NOTE, st["small"])]

    story.append(Paragraph("Left atrial appendage", st["h1"]))
    story.append(Paragraph("Three views in the appendage's own frame (axis from the ostium centre to the "
                           "appendage's centroid pointing up); the red line is the ostium contour.",
                           st["small"]))
    cells = [[array_image(v, 50 * mm) for v in views],
             [Paragraph(t, st["small"]) for t in VIEW_TITLES.values()]]
    story.append(Table(cells, colWidths=[55 * mm] * 3, hAlign="LEFT"))

    story.append(Paragraph("Ostium and LAA measurements", st["h1"]))
    if meas:
        story.append(table([["Measurement", "Value"]] +
                           [[f"{label} ({unit})", fmt_meas(meas.get(key), dec)] for label, key, unit, dec in MEASUREMENTS],
                           col_widths=[80 * mm, 50 * mm]))
    else:
        story.append(Paragraph("Not measured (no ostium measurements are stored for this LAA, e.g. a mesh-only import).",
                               st["body"]))

    story.append(Paragraph("Cluster assignment", st["h1"]))
    how = ("its K-means cluster in the latest clustering" if asg["member"] else
           "the nearest cluster of its out-of-sample MDS position (placed against the stored cohort)")
    story.append(Paragraph(f"Assigned cluster: <b>Cluster {asg['cluster']}</b>, confidence "
                           f"<b>{f3(asg['confidence'])}</b> ({how}; confidence = the Gaussian soft-assignment "
                           "probability of that cluster in the MDS space). MDS position: "
                           f"({', '.join(f3(v) for v in asg['position'])}).", st["body"]))
    story.append(Spacer(1, 2 * mm))
    med = result["medoids"]
    story.append(table([["Cluster", "Medoid", "Elastic distance to the medoid"]] +
                       [[f"Cluster {c}", esc(med[c]), f3(asg["medoid_distances"][c])]
                        for c in sorted(med, key=int)], col_widths=[35 * mm, 45 * mm, 70 * mm]))
    labels = {i: int(v) for i, v in result["labels"].items()}
    png = figures.mds_map(result["mds"], labels, highlight=pid if asg["member"] else None,
                          highlight_pos=None if asg["member"] else asg["position"],
                          title=f"{pid} on the cohort map", size=(6.0, 4.5))
    story.append(KeepTogether([Paragraph("Position on the cohort map", st["h1"]),
                               Paragraph("The cohort's MDS map in cluster colours; this patient is ringed.",
                                         st["small"]),
                               png_image(png, 160 * mm)]))

    doc, on_page = make_doc(out, f"LAA Studio patient report: {pid}",
                            f"LAA Studio {laa_core.__version__} | patient {pid} | {when} | "
                            "research tool, not a diagnosis")
    doc.build(story, onFirstPage=on_page, onLaterPages=on_page)
    return out
