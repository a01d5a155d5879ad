"""The cohort report (PDF): analysis summary, maps, elbow, dendrogram, scores, one section per cluster.

Privacy: patients appear by their pseudonymous project ID only; names and
anything from DICOM headers never appear in a cohort report.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.distance import cdist

import laa_core
from laa_core import render
from laa_core.analysis.choose_k import RULE_LABELS, RULE_NAMES
from laa_core.measurements import MEASUREMENTS

from . import figures
from .common import (FORMAT_NOTE, RESEARCH_NOTE, array_image, display_params, esc, f3,
                     fmt_meas, interval, make_doc, png_image, styles, table)
from .data import cohort_matrix, matching_params, project_name, report_date, require_clustering

#: Thumbnails are rendered for every patient up to this cohort size; above, only for the medoids
#: on the map and for the medoid + the first members of each cluster section (half of
#: MAX_SECTION_THUMBS in total per cluster).
MAX_MAP_THUMBS = 60
MAX_SECTION_THUMBS = 24
THUMB_PX = 160

SECTION_TITLES = ("Summary", "Distance matrices", "MDS map", "Elbow", "Dendrogram",
                  "Clustering quality")


def _k_text(result: dict) -> str:
    m = result.get("k_method", "")
    if m == "elbow":
        return (f"K = {result['k']}, chosen by the elbow rule (largest |I(K-1) - 2 I(K) + I(K+1)| "
                f"of the K-means inertia, K = 2..{result.get('kmax', len(result['inertia']))})")
    if m == "user":
        text = f"K = {result['k']}, set by the user"
    elif m in RULE_NAMES:
        text = f"K = {result['k']}, chosen by the {RULE_NAMES[m]}"
    else:
        text = f"K = {result['k']} ({esc(m)})"
    rules = result.get("k_rules") or {}
    if rules.get("choices"):
        text += ". K by each rule: " + ", ".join(f"{RULE_LABELS[r]} {k if k is not None else 'n/a'}"
                                              for r, k in rules["choices"].items())
        if rules.get("disagreement"):
            text += ". " + esc(rules["disagreement"])
    return text


def cluster_measurements(project, members) -> list[list[str]]:
    """Rows ``[label, mean ± SD (n measured)]`` of the members' measurements."""
    meas = {pid: (project.get_measurements(pid) or {}) for pid in members}
    rows = []
    for label, key, unit, dec in MEASUREMENTS:
        vals = [float(m[key]) for m in meas.values() if m.get(key) is not None]
        if not vals:
            rows.append([f"{label} ({unit})", "not measured"])
            continue
        sd = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
        rows.append([f"{label} ({unit})",
                     f"{fmt_meas(np.mean(vals), dec)} ± {fmt_meas(sd, dec)} (n = {len(vals)} of {len(members)})"])
    return rows


def build_cohort_report(project, out, date=None, thumb_px: int = THUMB_PX, covariates: bool = False) -> Path:
    """Write the cohort report of ``project`` (a :class:`laa_core.cohort.store.Project`) to ``out``.

    Needs the project's latest clustering (``laa-studio cluster``) and its
    distances; raises :class:`ReportError` naming the missing step. ``date``:
    the date printed (default: the clustering run's date), so two builds of
    the same project give identical bytes. ``covariates``: add the clinical covariates pages
    (:mod:`laa_core.report.covariates`; sensitive, so only when asked). Returns the output path.
    """
    from reportlab.lib.units import mm
    from reportlab.platypus import KeepTogether, PageBreak, Paragraph, Spacer

    result = require_clustering(project)
    D = cohort_matrix(project, result)
    ids = list(result.get("ids") or result["labels"])
    labels = {i: int(result["labels"][i]) for i in ids}
    X = np.array([result["mds"][i] for i in ids], dtype=float)
    Dmds = cdist(X, X)
    clusters = sorted(set(labels.values()))
    medoids = {int(c): pid for c, pid in result["medoids"].items()}
    st = styles()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    name = project_name(project)
    when = report_date(result, date)

    # thumbnails (rendered once, reused on the map and in the sections)
    big = len(ids) > MAX_MAP_THUMBS
    per_section = MAX_SECTION_THUMBS if not big else MAX_SECTION_THUMBS // 2
    want = set(medoids.values()) if big else set(ids)
    for c in clusters:
        members = [i for i in ids if labels[i] == c]
        want |= set([medoids[c]] + [i for i in members if i != medoids[c]][:per_section - 1])
    todo = [(pid, project.get_mesh(pid, "laa")) for pid in ids if pid in want]
    todo = [(pid, m) for pid, m in todo if m is not None]
    imgs = render.thumbnails([m for _, m in todo], size=thumb_px,
                             colors=[figures.cluster_rgb(labels[pid]) for pid, _ in todo])
    thumbs = {pid: img for (pid, _), img in zip(todo, imgs)}
    map_thumbs = {i: t for i, t in thumbs.items() if len(ids) <= MAX_MAP_THUMBS or i in medoids.values()}

    story = []
    W = 180 * mm
    # --- title page
    story += [Spacer(1, 12 * mm), Paragraph("LAA Studio cohort report", st["title"]),
              Paragraph(f"Project: {esc(name)}", st["h2"])]
    rows = [["Project", esc(name)], ["Patients clustered", str(len(ids))], ["Date", esc(when)],
            ["Software", f"LAA Studio (laa_core) {laa_core.__version__}"],
            ["Number of clusters", str(result["k"])],
            ["How K was chosen", Paragraph(_k_text(result), st["cell"])],
            ["MDS", Paragraph(f"metric MDS into R<super>{result.get('m', 2)}</super> (classical start + SMACOF); "
                              f"Kruskal stress-1 = {f3(result['stress'])}", st["cell"])],
            ["K-means", f"{result['kmeans'].get('n_runs', '?')} runs, seed {result.get('seed', 0)}"],
            ["Distance key", esc(result.get("key") or "n/a")]]
    story += [table(rows, col_widths=[45 * mm, 135 * mm], header=False, font_size=9), Spacer(1, 5 * mm)]
    params = display_params(matching_params(project, result))
    story.append(Paragraph("Elastic metric and matching parameters", st["h2"]))
    if params:
        half = (len(params) + 1) // 2        # two column pairs to keep the title page to one page
        left, right = params[:half], params[half:] + [("", "")] * (2 * half - len(params))
        story.append(table([["Parameter", "Value", "Parameter", "Value"]] +
                           [[esc(a), Paragraph(esc(b), st["cell"]), esc(c), Paragraph(esc(d), st["cell"])]
                            for (a, b), (c, d) in zip(left, right)],
                           col_widths=[45 * mm, 45 * mm, 45 * mm, 45 * mm], font_size=7.5))
    else:
        story.append(Paragraph("The stored pair results carry no parameters.", st["body"]))
    story += [Spacer(1, 4 * mm), Paragraph(FORMAT_NOTE, st["small"]), Paragraph(RESEARCH_NOTE, st["note"]),
              PageBreak()]

    # --- matrices, map
    story += [Paragraph("Distance matrices", st["h1"]),
              Paragraph("Left: the elastic H2 distances (mean of both matching directions). Right: the "
                        "Euclidean distances between the patients' MDS positions. Rows and columns are "
                        "ordered by cluster; white lines separate the clusters.", st["body"]),
              png_image(figures.heatmaps(D, Dmds, ids, labels), W)]
    # --- elbow, dendrogram
    inertia = result["inertia"]
    story += [Paragraph("Elbow", st["h1"]),
              Paragraph(f"{_k_text(result)}. Inertia I(K) is the lowest K-means inertia over repeated runs "
                        "for each K.", st["body"]),
              png_image(figures.elbow_plot(inertia, result["k"], result.get("k_method", ""),
                                                   (result.get("k_rules") or {}).get("choices")), 160 * mm),
              table([["K"] + [str(k) for k in range(1, len(inertia) + 1)],
                     ["I(K)"] + [f3(v) for v in inertia]], font_size=7.5), PageBreak()]
    story += [Paragraph("MDS map", st["h1"]),
              Paragraph("Each LAA at its MDS position, framed in its cluster's colour"
                        + ("" if len(ids) <= MAX_MAP_THUMBS else " (thumbnails of the medoids only)")
                        + ".", st["body"]),
              png_image(figures.mds_map(result["mds"], labels, map_thumbs), W), PageBreak()]

    dend = result["dendrogram"]
    story += [Paragraph("Dendrogram", st["h1"]),
              Paragraph(f"Agglomerative clustering with average linkage on the MDS-space distances; the "
                        f"dashed line cuts it into K = {result['k']} clusters at height "
                        f"{f3(dend['cut_height'])}. Leaves are coloured by cluster.", st["body"]),
              png_image(figures.dendrogram_plot(dend["linkage"], ids, labels, dend["cut_height"]), W)]

    # --- scores
    km, ag = result["kmeans"], result["agglomerative"]
    if result.get("method") == "agglomerative":
        whose = ("The cohort's clusters (maps, sections) are the agglomerative ones (chosen with "
                 "--method agglomerative). ")
    else:
        whose = (f"The cohort's clusters are those of the most frequent K-means partition "
                 f"({km.get('modal_count', '?')} of {km.get('n_runs', '?')} runs). ")
    story += [KeepTogether([Paragraph("Clustering quality", st["h1"]),
              Paragraph(f"K-means: mean and 95% interval (2.5th to 97.5th percentile) over "
                        f"{km.get('n_runs', '?')} runs. " + whose +
                        "Agglomerative: one deterministic result. ARI and NMI compare each K-means run "
                        "with the agglomerative partition.", st["body"]), Spacer(1, 3 * mm),
              table([["Score", "K-means mean (95% interval)", "Agglomerative"],
                     ["Silhouette (higher is better)", interval(km["silhouette"]), f3(ag["silhouette"])],
                     ["Calinski-Harabasz (higher is better)", interval(km["calinski_harabasz"]),
                      f3(ag["calinski_harabasz"])],
                     ["Davies-Bouldin (lower is better)", interval(km["davies_bouldin"]), f3(ag["davies_bouldin"])]],
                    col_widths=[65 * mm, 70 * mm, 40 * mm]),
              Spacer(1, 3 * mm),
              table([["Agreement K-means vs agglomerative", "mean (95% interval)"],
                     ["Adjusted Rand index (ARI)", interval(result["ari"])],
                     ["Normalised mutual information (NMI)", interval(result["nmi"])]],
                    col_widths=[95 * mm, 80 * mm]),
              Spacer(1, 3 * mm),
              table([["Cluster", "Members", "Medoid"]] +
                    [[f"Cluster {c}", str(sum(1 for i in ids if labels[i] == c)), esc(medoids[c])] for c in clusters],
                    col_widths=[40 * mm, 30 * mm, 60 * mm])]),
              PageBreak()]

    # --- one section per cluster
    for c in clusters:
        members = [i for i in ids if labels[i] == c]
        med = medoids[c]
        section = [Paragraph(f"Cluster {c}", st["h1"]),
                   Paragraph(f"{len(members)} members; medoid <b>{esc(med)}</b> (the member with the smallest "
                            "sum of elastic distances to the others).", st["body"]), Spacer(1, 2 * mm)]
        cells, row = [], []
        shown = [i for i in [med] + [j for j in members if j != med] if i in thumbs][:per_section]
        for pid in shown:
            cap = f"{esc(pid)}" + (" (medoid)" if pid == med else "")
            row.append([array_image(thumbs[pid], 28 * mm), Paragraph(cap, st["small"])])
            if len(row) == 6:
                cells.append(row)
                row = []
        if row:
            cells.append(row + [""] * (6 - len(row)))
        if cells:
            from reportlab.platypus import Table

            section.append(Table(cells, colWidths=[30 * mm] * 6, hAlign="LEFT"))
        rest = [i for i in members if i not in shown]
        if rest:
            section.append(Paragraph(f"Also in this cluster: {esc(', '.join(rest))}.", st["small"]))
        story += [KeepTogether(section), Spacer(1, 3 * mm),
                  KeepTogether([Paragraph("Mean ostium and LAA measurements", st["h2"]),
                                table([["Measurement", "mean ± SD (n measured)"]] + cluster_measurements(project, members),
                                      col_widths=[70 * mm, 90 * mm])]),
                  Spacer(1, 6 * mm)]

    if covariates:
        from .covariates import covariate_section

        story += [PageBreak()] + covariate_section(project, result, W)
    doc, on_page = make_doc(out, f"LAA Studio cohort report: {name}",
                            f"LAA Studio {laa_core.__version__} | {name} | {when} | research tool, not a diagnosis")
    doc.build(story, onFirstPage=on_page, onLaterPages=on_page)
    return out
