"""The patient report (PDF): the LAA from three views with its ostium, measurements, cluster.

Privacy: the pseudonymous project ID by default; the name only with
``include_name=True`` and only when the user entered one; nothing from
DICOM headers.
"""
from __future__ import annotations

from pathlib import Path


import laa_core
from laa_core import render
from laa_core.analysis import assign, use_method
from laa_core.analysis.references import NOTE as REFERENCE_NOTE
from laa_core.analysis.references import family_label, nearest, stored_references
from laa_core.analysis.stability import UNSTABLE_PATIENT, reliability
from laa_core.measurements import MEASUREMENTS

from . import figures
from .common import (DISTANCE_NOTE, FORMAT_NOTE, RESEARCH_NOTE, ReportError, array_image, esc, f3,
                     fmt_meas, make_doc, png_image, styles, table)
from .data import _steps, cohort_matrix, export_date, fit_quality, project_name, provenance, require_clustering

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
    raise ReportError(f"patient {pid} is not in the latest clustering; "
                      + _steps(project, "cluster", prefix="re-run ")
                      + f" or place it with `laa-studio place {d} MESH --json placement.json` and pass that file")


def stability_verdict(ps: float) -> str:
    """The patient stability in words, with the thresholds of the cohort report and its warnings."""
    if ps < UNSTABLE_PATIENT:
        return (f"<b>Below {UNSTABLE_PATIENT}: this patient's cluster is not to be relied on</b> (it changes "
                "cluster-mates often when the cohort is resampled).")
    if ps <= 0.85:
        return "Between 0.6 and 0.85: a pattern worth noting, not a firm assignment."
    return "Above 0.85: a stable assignment."


def nearer_medoid_note(asg: dict) -> str | None:
    """A sentence when the LAA is nearer another cluster's typical shape than its own's (or None)."""
    d = asg["medoid_distances"]
    own = d.get(str(asg["cluster"]), d.get(asg["cluster"]))
    if own is None or not d:
        return None
    c, v = min(d.items(), key=lambda kv: kv[1])
    if int(c) == int(asg["cluster"]) or not v < own:
        return None
    return (f"Note: this LAA is nearer the typical shape of Cluster {int(c)} ({f3(v)}) than that of its own "
            f"Cluster {asg['cluster']} ({f3(own)}): the clusters are groups in the MDS map, not the regions "
            "nearest each typical shape, and this LAA lies near a border between clusters.")


def distances_text(project, pid: str, result: dict) -> str:
    """The header row naming the distances used and this patient's poor-fit pairs."""
    fq = fit_quality(project, result)
    mine = [(a, b, w) for a, b, w in fq["poor"] if pid in (a, b)]
    text = f"elastic preset '{esc(fq['preset'] or 'unknown')}', key {esc(fq['key'] or 'n/a')}; "
    if not fq["n_ok"]:
        return text + "no stored pair (the patient was placed against the cohort model)"
    if not mine:
        return text + "no poor fit in this patient's pairs"
    shown = ", ".join(f"{esc(a)} → {esc(b)}" for a, b, _ in mine[:6]) + (" …" if len(mine) > 6 else "")
    return text + f"{len(mine)} of this patient's pairs fit poorly (less reliable distances): {shown}"


def build_patient_report(project, patient_id: str, out, include_name: bool = False, date=None,
                         placement: dict | None = None, result: dict | None = None,
                         model_name: str | None = None) -> Path:
    """Write the report of one patient of ``project`` to ``out``; returns the path.

    Needs the patient's LAA mesh and a clustering: ``result`` (e.g. the one on screen) or the
    project's saved model (latest run); a patient outside it needs ``placement``. ``date``:
    the export date printed (default today, UTC). Shows the LAA (three views), the atrium with
    the ostium plane and the CT slices through it when they are stored, the provenance of the
    mask and the plane, the measurements, the cluster with its stability (or a warning where
    the cohort cannot support one) and the nearest conventional morphology when computed.
    """
    from reportlab.lib.units import mm
    from reportlab.platypus import KeepTogether, Paragraph, Spacer, Table

    from .cohort import model_label

    pid = str(patient_id)
    try:
        patient = project.get_patient(pid)
    except ValueError:
        raise ReportError(f"no patient {pid} in the project at {getattr(project, 'root', '')}; "
                          f"'laa-studio project list {getattr(project, 'root', 'DIR')}' shows the IDs") from None
    mesh = project.get_mesh(pid, "laa")
    if mesh is None:
        raise ReportError(f"patient {pid} has no LAA mesh; clip the LAA first (`laa-studio clip`)")
    saved = result is None
    result = require_clustering(project, f"a patient report (patient {pid}'s place among clustered LAAs)") \
        if saved else result
    if result.get("method") == "agglomerative":   # the method's labels and medoids (the GUI's dict names it only)
        result = use_method(result, cohort_matrix(project, result), "agglomerative")
    asg = patient_assignment(project, pid, result, placement)
    meas = project.get_measurements(pid) or {}
    st = styles()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    name = project_name(project)
    when = export_date(date)
    color = figures.cluster_rgb(asg["cluster"])
    views = render.render_views(mesh, views=tuple(VIEW_TITLES), size=(VIEW_PX, VIEW_PX), color=color)
    prov = provenance(project, pid)
    stab = result.get("stability")
    rel = reliability(result, stab)
    agglo = result.get("method") == "agglomerative"
    method_word = "agglomerative (average linkage)" if agglo else "K-means"

    story = [Paragraph("LAA Studio patient report", st["title"]), Paragraph(RESEARCH_NOTE, st["note"])]
    rows = [["Patient ID", esc(pid)]]
    if include_name and patient.name:
        rows.append(["Name", esc(patient.name)])
    rows += [["Project", esc(name)], ["Exported", esc(when)],
             ["Cohort model", Paragraph(model_label(project, result, saved, model_name), st["cell"])],
             ["Distances", Paragraph(distances_text(project, pid, result), st["cell"])],
             ["Segmentation", esc(prov["mask"])], ["Ostium plane", esc(prov["plane"])],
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

    plane = project.get_plane(pid)
    atrium = project.get_mesh(pid, "atrium")
    scan = project.get_scan(pid) if plane is not None else None
    if plane is not None and (atrium is not None or scan is not None):
        story.append(Paragraph("Ostium plane", st["h1"]))
        row, caps = [], []
        if atrium is not None:
            img = render.render_atrium_plane(atrium, mesh, plane["origin"], plane["normal"], laa_color=color)
            row.append(array_image(img, 70 * mm))
            caps.append("The atrium (grey) with the LAA and the ostium plane (blue disc).")
        if scan is not None:
            from laa_core.io.mesh_check import boundary_loops

            loops = boundary_loops(mesh)
            pts = mesh.verts[max(loops, key=len)] if loops else None
            row.append(png_image(figures.ct_plane_slices(scan, plane["origin"], plane["normal"], pts), 105 * mm))
            caps.append("CT through the plane (cardiac window W 600 / L 200).")
        story.append(Table([row, [Paragraph(c, st["small"]) for c in caps]], hAlign="LEFT"))

    story.append(Paragraph("Ostium and LAA measurements", st["h1"]))
    if meas:
        story.append(table([["Measurement", "Value"]] +
                           [[f"{label} ({unit})", fmt_meas(meas.get(key), dec)] for label, key, unit, dec in MEASUREMENTS],
                           col_widths=[80 * mm, 50 * mm]))
    else:
        story.append(Paragraph("Not measured (no ostium measurements are stored for this LAA, e.g. a mesh-only import).",
                               st["body"]))

    story.append(Paragraph("Cluster assignment", st["h1"]))
    how = (f"its {method_word} cluster in the cohort model" if asg["member"] else
           "the nearest cluster of its out-of-sample MDS position (placed against the cohort model)")
    text = f"Assigned cluster: <b>Cluster {asg['cluster']}</b> ({how})."
    if rel["confident"]:
        text += (f" Confidence <b>{f3(asg['confidence'])}</b> (the Gaussian soft-assignment probability of "
                 "that cluster in the MDS space).")
        ps = (stab or {}).get("patient", {}).get(pid) if asg["member"] else None
        cs = (stab or {}).get("cluster", {}).get(str(asg["cluster"]))
        if ps is not None:
            text += (f" Stability: this patient keeps its cluster-mates in <b>{ps:.3f}</b> of bootstrap "
                     f"resamples (Jaccard); the cluster is found again with Jaccard <b>{f3(cs)}</b>. "
                     + stability_verdict(ps))
    else:
        text += " No confidence is given: the cohort cannot support one (see the warnings)."
    story.append(Paragraph(text, st["body"]))
    if rel["warnings"]:
        story.append(Paragraph("<b>Warnings.</b> " + " ".join(esc(w) for w in rel["warnings"]), st["note"]))
    refs = stored_references(project, result) if asg["member"] else None
    if refs:
        nr = nearest(result, refs)["patients"][pid]
        story.append(Paragraph(f"Nearest conventional morphology: <b>{family_label(nr['family'])}</b> "
                               f"(elastic distance {f3(nr['distance'])}). {REFERENCE_NOTE}", st["body"]))
    story.append(Spacer(1, 2 * mm))
    med = result["medoids"]
    story.append(KeepTogether([table([["Cluster", "Medoid", "Elastic distance to the medoid"]] +
                                     [[f"Cluster {c}", esc(med[c]), f3(asg["medoid_distances"][c])]
                                      for c in sorted(med, key=int)], col_widths=[35 * mm, 45 * mm, 70 * mm])]))
    story.append(Paragraph(DISTANCE_NOTE, st["small"]))
    nearer = nearer_medoid_note(asg)
    if nearer:
        story.append(Paragraph(nearer, st["body"]))
    labels = {i: int(v) for i, v in result["labels"].items()}
    png = figures.mds_map(result["mds"], labels, highlight=pid if asg["member"] else None,
                          highlight_pos=None if asg["member"] else asg["position"],
                          title=f"{pid} on the cohort map", size=(6.0, 4.5))
    story.append(KeepTogether([Paragraph("Position on the cohort map", st["h1"]),
                               Paragraph("The cohort's MDS map in cluster colours; this patient is ringed.",
                                         st["small"]),
                               png_image(png, 160 * mm)]))

    doc, on_page = make_doc(out, f"LAA Studio patient report: {pid}",
                            f"LAA Studio {laa_core.__version__} | patient {pid} | exported {when} | "
                            "research tool, not a diagnosis")
    doc.build(story, onFirstPage=on_page, onLaterPages=on_page)
    return out
