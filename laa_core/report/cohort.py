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
from laa_core.analysis import use_method
from laa_core.analysis.choose_k import RULE_LABELS, RULE_NAMES
from laa_core.analysis.descriptors import DESCRIPTORS, describe
from laa_core.analysis.references import family_label, nearest, stored_references
from laa_core.analysis.stability import reliability, stability
from laa_core.measurements import MEASUREMENTS

from . import figures
from .common import (DISTANCE_NOTE, FORMAT_NOTE, RESEARCH_NOTE, array_image, display_params, esc, f3,
                     fmt_meas, interval, make_doc, png_image, styles, table)
from .data import (cohort_matrix, export_date, fit_quality, matching_params, most_pairs_poor, project_name,
                   require_clustering)

#: Thumbnails are rendered for every patient up to this cohort size; above, only for the medoids
#: on the map and for the medoid + the first members of each cluster section (half of
#: MAX_SECTION_THUMBS in total per cluster).
MAX_MAP_THUMBS = 60
MAX_SECTION_THUMBS = 24
THUMB_PX = 160

SECTION_TITLES = ("Summary", "Distance matrices", "MDS map", "Elbow", "Dendrogram",
                  "Clustering quality", "Appendix: elastic metric and matching parameters")


def _k_text(result: dict) -> str:
    from laa_core.analysis.choose_k import NO_RULE, k_method_of

    m, note = k_method_of(result)
    if m == "elbow":
        return (f"K = {result['k']}, chosen by the elbow rule (largest |I(K-1) - 2 I(K) + I(K+1)| "
                f"of the K-means inertia, K = 2..{result.get('kmax', len(result['inertia']))})")
    if m == "user":
        text = f"K = {result['k']}, set by the user"
    elif m in RULE_NAMES:
        text = f"K = {result['k']}, chosen by the {RULE_NAMES[m]}"
    elif m == NO_RULE:   # no rule chose K >= 2: say why this K, not 'only possible' beside a K = 1
        text = (f"K = {result['k']}, chosen by no rule: the only K a clustering allows here "
                f"({esc(note) + '; ' if note else ''}at least 2 clusters, fewer than the patients)")
    else:
        text = f"K = {result['k']} ({esc(m)})"
    rules = result.get("k_rules") or {}
    if rules.get("choices"):
        text += ". K by each rule: " + ", ".join(
            f"{RULE_LABELS[r]} " + ("n/a" if k is None else "1 (no clear cluster structure)" if k == 1 else f"{k}")
            for r, k in rules["choices"].items())
    return text


def _range_cell(vals, dec, total) -> str:
    """'mean (min–max), n = k of N' of the measured values (or 'not measured')."""
    vals = [float(v) for v in vals if v is not None]
    if not vals:
        return "not measured"
    if len(vals) == 1:                      # one patient: its value, no range
        text = fmt_meas(vals[0], dec)
    else:
        text = f"{fmt_meas(np.mean(vals), dec)} ({fmt_meas(min(vals), dec)}–{fmt_meas(max(vals), dec)})"
    return text + (f", n = {len(vals)} of {total}" if len(vals) < total else "")


def cluster_measurements(project, members) -> list[list[str]]:
    """Rows ``[label, mean (min–max), n measured]`` of the members' ostium and LAA measurements."""
    meas = {pid: (project.get_measurements(pid) or {}) for pid in members}
    rows = []
    for label, key, unit, dec in MEASUREMENTS:
        vals = [m.get(key) for m in meas.values()]
        rows.append([f"{label} ({unit})", _range_cell(vals, dec, len(members))])
    return rows


def cluster_descriptors(desc: dict, members) -> list[list[str]]:
    """Rows ``[label, mean (min–max)]`` of the shape descriptors of the members."""
    rows = []
    for label, key, unit, dec in DESCRIPTORS:
        vals = [desc[i][key] for i in members if i in desc and desc[i].get(key) is not None]
        rows.append([f"{label}" + (f" ({unit})" if unit else ""), _range_cell(vals, dec, len(members))])
    return rows


def _descriptors(project, ids) -> dict:
    out = {}
    for pid in ids:
        mesh = project.get_mesh(pid, "laa")
        if mesh is None:
            continue
        try:
            out[pid] = describe(mesh)
        except ValueError:                  # a closed or flat mesh: no descriptors, said in the table
            continue
    return out


def model_label(project, result: dict, saved: bool, model_name: str | None = None) -> str:
    """The sentence naming the model a report shows."""
    kind = "agglomerative (average linkage)" if result.get("method") == "agglomerative" else "K-means"
    what = (f"K = {result['k']}, {kind}, MDS in {result.get('m', 2)} dimensions")
    if model_name:
        return f"{esc(model_name)} ({what})"
    if saved:
        created = str(result.get("created") or "")[:10] or "undated"
        return f"the saved cohort model, run {result.get('run_id', '?')} of {created} ({what})"
    return f"the clustering shown on screen, not saved as the cohort model ({what})"


SCORES_IN_WORDS = (
    "<b>How to read the numbers.</b> Each LAA is compared with every other by an elastic shape "
    "distance, from the energy needed to deform one surface into the other (0 = the same shape; the "
    "distances between the clusters' typical shapes are on this page for scale). The map places "
    "patients so that similar shapes lie close together; clusters are groups of similar shapes. "
    "<b>Silhouette</b> (−1 to 1) says how much closer a patient is to its own cluster than to the next: "
    "above 0.7 strong separation, 0.5–0.7 reasonable, 0.25–0.5 weak, below 0.25 no real structure. "
    "<b>Stability</b> (0 to 1) is how often a cluster (Jaccard index) or a patient (its cluster-mates) "
    "is found again when the cohort is resampled (bootstrap) and clustered again: above 0.85 highly "
    "stable, 0.6–0.85 a pattern worth noting, below 0.6 not to be relied on. "
    "<b>Nearest conventional morphology</b> is a reference drawn from synthetic examples of the four "
    "categories, not a diagnosis.")


def silhouette_words(s) -> str:
    """The silhouette's band in words (the thresholds of SCORES_IN_WORDS)."""
    if s is None or not np.isfinite(s):
        return "not computed"
    if s > 0.7:
        return "strong separation"
    if s >= 0.5:
        return "reasonable separation"
    if s >= 0.25:
        return "weak separation"
    return "no real cluster structure"


def quality_line(result: dict, fq: dict) -> str:
    """Page 1's sentence on how well separated the clusters are and which distances were used."""
    km = result.get("kmeans") or {}
    if result.get("method") == "agglomerative":
        sil = (result.get("agglomerative") or {}).get("silhouette")
        text = f"<b>Silhouette</b> {f3(sil)} (agglomerative): {silhouette_words(sil)}. "
    else:
        s = km.get("silhouette") or {}
        med = s.get("median", s.get("mean"))
        text = (f"<b>Silhouette</b> {f3(med)} (median of {km.get('n_runs', '?')} K-means runs; 95 % of runs "
                f"{f3(s.get('lo'))} to {f3(s.get('hi'))}): {silhouette_words(med)}. ")
    text += (f"<b>Distances:</b> elastic preset '{esc(fq['preset'] or 'unknown')}' "
             f"(key {esc(fq['key'] or 'n/a')}), {fq['n_ok']} directed pairs")
    if fq["n_failed"]:
        text += f", {fq['n_failed']} failed"
    text += (f"; {len(fq['poor'])} poor fit{'s' if len(fq['poor']) != 1 else ''} (listed in the appendix)."
             if fq["poor"] else "; no poor fit.")
    return text


#: the poor-fit pairs listed in the appendix (the rest counted)
MAX_POOR_ROWS = 25


def _leaf_colour_text(result: dict) -> str:
    """Whose clusters colour the dendrogram's leaves (the cohort's; K-means ones may differ from the cut)."""
    if result.get("method") == "agglomerative":
        return "Leaves are coloured by the cohort's clusters, which are the agglomerative ones (the cut)."
    ari = (result.get("ari") or {}).get("median", (result.get("ari") or {}).get("mean"))
    return ("Leaves are coloured by the cohort's clusters, the K-means ones; the branches below the cut are the "
            "agglomerative clusters, which can group some patients differently (ARI K-means vs agglomerative "
            f"{f3(ari)}; 1 = the same partition).")


def page1_map_width(k: int) -> float:
    """Width (mm) of page 1's map: narrower with more clusters (one table row each), so that the
    table, the scores in words and the research note stay on page 1 (at K = 4 with warnings the
    note spilled alone onto page 2)."""
    return float(max(90, 135 - 15 * max(0, int(k) - 3)))


def build_cohort_report(project, out, date=None, thumb_px: int = THUMB_PX, covariates: bool = False,
                        result: dict | None = None, model_name: str | None = None,
                        n_boot: int = 50) -> Path:
    """Write the cohort report of ``project`` (a :class:`laa_core.cohort.store.Project`) to ``out``.

    ``result``: the clustering to show (an :func:`laa_core.analysis.analyse` dict, e.g. the one
    on screen); default the project's saved model (its latest clustering run), named as such on
    page 1. Needs the distances; raises :class:`ReportError` naming the missing step.
    ``date``: the export date printed (default today, UTC). The stability is the result's own
    (``result["stability"]``) or computed here with ``n_boot`` bootstrap resamples.
    ``covariates``: add the clinical covariates pages (:mod:`laa_core.report.covariates`;
    sensitive, so only when asked). Returns the output path.

    Page 1 is for a clinician: the map with IDs, the clusters with their medoids, sizes,
    descriptors and stability, warnings and what the scores mean; the detail follows; the
    solver parameters are in the appendix.
    """
    from reportlab.lib.units import mm
    from reportlab.platypus import KeepTogether, PageBreak, Paragraph, Spacer, Table

    saved = result is None
    result = require_clustering(project) if saved else result
    D = cohort_matrix(project, result)
    # a clustering on screen may name its method without its labels (the GUI's): use the method's
    result = use_method(result, D, result.get("method") or "kmeans")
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
    when = export_date(date)
    stab = result.get("stability") or stability(D, result, n_boot=n_boot, seed=int(result.get("seed", 0)))
    rel = reliability(result, stab)
    refs = stored_references(project, result)
    near = nearest(result, refs) if refs else None
    desc = _descriptors(project, ids)
    fq = fit_quality(project, result)
    method_word = "agglomerative" if result.get("method") == "agglomerative" else "K-means"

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
    # --- page 1: the cohort in one picture, for a clinician
    story += [Paragraph("LAA Studio cohort report", st["title"]),
              Paragraph(f"<b>Project</b> {esc(name)} · <b>exported</b> {esc(when)} · <b>{len(ids)} patients</b> · "
                        f"<b>{result['k']} clusters</b>", st["body"]),
              Paragraph(f"<b>Model shown:</b> {model_label(project, result, saved, model_name)}. "
                        f"{_k_text(result)}.", st["small"]),
              Paragraph(quality_line(result, fq), st["small"])]
    # the research note and the warnings in one box, at the top (seen first; and a separate box
    # after the scores in words spilled alone onto page 2 at K = 4)
    box = RESEARCH_NOTE
    if rel["warnings"]:
        box += "<br/><b>Warnings.</b> " + " ".join(esc(w) for w in rel["warnings"])
    if most_pairs_poor(fq):
        box += (f"<br/><b>{esc(most_pairs_poor(fq))}</b> (the deformed source did not reach the target; listed in "
                "the appendix, worst first). "
                "The clusters rest on these distances: check the meshes and the elastic preset first.")
    story.append(Paragraph(box, st["note"]))
    ref_pos = near["positions"] if near else None
    ref_fam = near["families"] if near else None
    story.append(png_image(figures.mds_map(result["mds"], labels, None, show_ids=True, size=(7.0, 3.9),
                                           title="The cohort: each patient at its place on the shape map",
                                           references=ref_pos, reference_families=ref_fam),
                           page1_map_width(len(clusters)) * mm))
    head = ["Cluster", "Medoid (typical shape)", "Patients", "Stability", "Bend (°)", "Lobes", "Length / width",
            "Volume (mL)", "Nearest conventional morphology"]
    rows = [[Paragraph(f"<b>{h}</b>", st["cell"]) for h in head]]
    for c in clusters:
        members = [i for i in ids if labels[i] == c]
        med = medoids[c]
        cell = [array_image(thumbs[med], 13 * mm)] if med in thumbs else []
        cell.append(Paragraph(esc(med), st["small"]))
        js = stab["cluster"].get(str(c)) if stab else None
        vols = [(project.get_measurements(i) or {}).get("volume_ml") for i in members]
        dsc = {key: [desc[i][key] for i in members if i in desc and desc[i].get(key) is not None]
               for key in ("bend_deg", "n_lobes", "length_width")}
        nc = near["clusters"].get(str(c)) if near else None
        rows.append([Paragraph(f"<b>{c}</b>", st["cell"]), cell,
                     f"{len(members)} ({100 * len(members) / len(ids):.0f} %)",
                     (f"{js:.2f}" if js is not None and rel["confident"] else
                      ("not reliable" if js is not None else "n/a")),
                     _range_cell(dsc["bend_deg"], 0, len(members)), _range_cell(dsc["n_lobes"], 0, len(members)),
                     _range_cell(dsc["length_width"], 1, len(members)),
                     Paragraph(_range_cell(vols, 1, len(members)), st["cell"]),
                     Paragraph(f"{family_label(nc['family'])} (distance {f3(nc['mean_distance'])})" if nc
                               else "not computed", st["cell"])])
    t = table(rows, col_widths=[16 * mm, 22 * mm, 18 * mm, 17 * mm, 20 * mm, 14 * mm, 20 * mm, 24 * mm, 29 * mm],
              font_size=7.5)
    from reportlab.lib import colors as rl_colors
    from reportlab.platypus import TableStyle

    t.setStyle(TableStyle([("BACKGROUND", (0, r), (0, r), rl_colors.HexColor(figures.cluster_color(c)))
                           for r, c in enumerate(clusters, start=1)]))
    story += [t, Spacer(1, 2 * mm)]
    med_ids = [medoids[c] for c in clusters]
    if len(med_ids) > 1:
        md = D[np.ix_([ids.index(m) for m in med_ids], [ids.index(m) for m in med_ids])]
        off = md[~np.eye(len(med_ids), dtype=bool)]
        story.append(Paragraph(f"Elastic distance between the clusters' typical shapes: {f3(off.min())} to "
                               f"{f3(off.max())}; median distance between two patients of the same cluster: "
                               f"{f3(_within_median(D, ids, labels))}.", st["small"]))
    story += [Paragraph(SCORES_IN_WORDS, st["small"]), PageBreak()]

    # --- one section per cluster
    med_views = {}
    for c in clusters:
        mesh = project.get_mesh(medoids[c], "laa")
        if mesh is not None:
            med_views[c] = render.render_views(mesh, size=(220, 220), color=figures.cluster_rgb(c))
    for c in clusters:
        members = [i for i in ids if labels[i] == c]
        med = medoids[c]
        js = stab["cluster"].get(str(c)) if stab else None
        section = [Paragraph(f"Cluster {c}", st["h1"]),
                   Paragraph(f"{len(members)} of {len(ids)} patients ({100 * len(members) / len(ids):.0f} %); "
                             + (f"typical shape (medoid) <b>{esc(med)}</b>, the member with the smallest sum of "
                                "elastic distances to the others" if len(members) > 1 else
                                f"one patient, <b>{esc(med)}</b>, which is therefore its typical shape (medoid)")
                             + (f"; bootstrap stability {js:.2f}" if js is not None and rel["confident"] else "")
                             + ".", st["body"])]
        if c in med_views:
            section.append(Table([[array_image(v, 45 * mm) for v in med_views[c]],
                                  [Paragraph(f"{esc(med)}: {t_}", st["small"]) for t_ in ("front", "side",
                                                                                         "into the ostium")]],
                                 colWidths=[55 * mm] * 3, hAlign="LEFT"))
        nc = near["clusters"].get(str(c)) if near else None
        if nc:
            others = ", ".join(f"{family_label(f)} {f3(v)}" for f, v in sorted(nc["by_family"].items(),
                                                                                 key=lambda kv: kv[1]))
            section.append(Paragraph(f"Nearest conventional morphology (a reference, not a diagnosis): "
                                     f"<b>{family_label(nc['family'])}</b>; mean elastic distance of the members "
                                     f"to each category: {others}.", st["small"]))
        story += [KeepTogether(section), Spacer(1, 2 * mm),
                  KeepTogether([Paragraph("Measurements and shape descriptors" + (
                                    ": mean (range)" if len(members) > 1 else f" of {esc(med)} (one patient)"),
                                          st["h2"]),
                                table([["Measurement", "mean (min–max)" if len(members) > 1 else "value"]]
                                      + cluster_measurements(project, members)
                                      + cluster_descriptors(desc, members), col_widths=[70 * mm, 90 * mm])])]
        cells, row = [], []
        shown = [i for i in [med] + [j for j in members if j != med] if i in thumbs][:per_section]
        for pid in shown:
            ps = stab["patient"].get(pid) if stab else None
            cap = f"{esc(pid)}" + (" (medoid)" if pid == med else "") + (
                f"<br/>stability {ps:.2f}" if ps is not None and rel["confident"] else "")
            row.append([array_image(thumbs[pid], 28 * mm), Paragraph(cap, st["small"])])
            if len(row) == 6:
                cells.append(row)
                row = []
        if row:
            cells.append(row + [""] * (6 - len(row)))
        if cells:
            story += [Paragraph("Members", st["h2"]), Table(cells, colWidths=[30 * mm] * 6, hAlign="LEFT")]
        rest = [i for i in members if i not in shown]
        if rest:
            story.append(Paragraph(f"Also in this cluster: {esc(', '.join(rest))}.", st["small"]))
        story.append(PageBreak())

    # --- the detail: matrices, elbow, map with shapes, dendrogram, scores
    story += [Paragraph("Distance matrices", st["h1"]),
              Paragraph("Left: the elastic H2 distances (mean of both matching directions). Right: the "
                        "Euclidean distances between the patients' MDS positions. Rows and columns are "
                        "ordered by cluster; white lines separate the clusters. " + DISTANCE_NOTE, st["body"]),
              png_image(figures.heatmaps(D, Dmds, ids, labels), W)]
    inertia = result["inertia"]
    story += [Paragraph("Elbow", st["h1"]),
              Paragraph(f"{_k_text(result)}. Inertia I(K) is the lowest K-means inertia over repeated runs "
                        "for each K; the markers show the K each rule chooses.", st["body"]),
              png_image(figures.elbow_plot(inertia, result["k"], result.get("k_method", ""),
                                           (result.get("k_rules") or {}).get("choices")), 160 * mm),
              table([["K"] + [str(k) for k in range(1, len(inertia) + 1)],
                     ["I(K)"] + [f3(v) for v in inertia]], font_size=7.5), PageBreak()]
    story += [Paragraph("MDS map", st["h1"]),
              Paragraph("Each LAA at its MDS position, framed in its cluster's colour"
                        + ("" if len(ids) <= MAX_MAP_THUMBS else " (thumbnails of the medoids only)")
                        + f". Metric MDS into R<super>{result.get('m', 2)}</super>, Kruskal stress-1 = "
                        f"{f3(result['stress'])} (0.1 fair, 0.2 poor).", st["body"]),
              png_image(figures.mds_map(result["mds"], labels, map_thumbs), W), PageBreak()]

    dend = result["dendrogram"]
    story += [Paragraph("Dendrogram", st["h1"]),
              Paragraph(f"Agglomerative clustering with average linkage on the MDS-space distances; the "
                        f"dashed line cuts it into K = {result['k']} clusters at height "
                        f"{f3(dend['cut_height'])}. " + _leaf_colour_text(result), st["body"]),
              png_image(figures.dendrogram_plot(dend["linkage"], ids, labels, dend["cut_height"]), W)]

    km, ag = result["kmeans"], result["agglomerative"]
    if result.get("method") == "agglomerative":
        whose = "The cohort's clusters (map, sections) are the agglomerative ones. "
    else:
        whose = (f"The cohort's clusters are those of the most frequent K-means partition "
                 f"({km.get('modal_count', '?')} of {km.get('n_runs', '?')} runs). ")
    stab_rows = [["Cluster", "Members", "Medoid", "Bootstrap Jaccard", "Leave-one-out Jaccard"]]
    for c in clusters:
        b = (stab.get("bootstrap") or {}).get("clusters", {}).get(str(c)) if stab else None
        lo = (stab.get("loo") or {}).get("clusters", {}).get(str(c)) if stab else None
        if not rel["confident"]:     # page 1's warning: no stability numbers for such a cohort
            b = "not reliable" if b is not None else None
            lo = "not reliable" if lo is not None else None
        stab_rows.append([f"Cluster {c}", str(sum(1 for i in ids if labels[i] == c)), esc(medoids[c]),
                          b if isinstance(b, str) else f3(b), lo if isinstance(lo, str) else f3(lo)])
    story += [KeepTogether([Paragraph("Clustering quality", st["h1"]),
              Paragraph(f"K-means: median, 95% of runs (2.5th to 97.5th percentile) and mean over "
                        f"{km.get('n_runs', '?')} runs. " + whose +
                        "Agglomerative: one deterministic result. ARI and NMI compare each K-means run "
                        "with the agglomerative partition. Silhouette and Calinski-Harabasz: higher means "
                        "better separated clusters; Davies-Bouldin: lower is better.", st["body"]),
              Spacer(1, 3 * mm),
              table([["Score", "K-means: median (95% of runs); mean", "Agglomerative"],
                     ["Silhouette", interval(km["silhouette"]), f3(ag["silhouette"])],
                     ["Calinski-Harabasz", interval(km["calinski_harabasz"]), f3(ag["calinski_harabasz"])],
                     ["Davies-Bouldin", interval(km["davies_bouldin"]), f3(ag["davies_bouldin"])]],
                    col_widths=[45 * mm, 90 * mm, 40 * mm]),
              Spacer(1, 3 * mm),
              table([["Agreement K-means vs agglomerative", "median (95% of runs); mean"],
                     ["Adjusted Rand index (ARI)", interval(result["ari"])],
                     ["Normalised mutual information (NMI)", interval(result["nmi"])]],
                    col_widths=[80 * mm, 95 * mm]),
              Spacer(1, 3 * mm),
              Paragraph(f"Stability of the {method_word} clusters: each resample is clustered again (MDS, "
                        f"{method_word}, K = {result['k']}) and compared with these clusters "
                        f"({(stab.get('bootstrap') or {}).get('n_resamples', 0) if stab else 0} bootstrap "
                        "resamples; leave-one-out: each patient left out once).", st["body"]),
              table(stab_rows, col_widths=[30 * mm, 20 * mm, 45 * mm, 35 * mm, 40 * mm])])]

    from laa_core.analysis.reader_robustness import report_lines  # only when a study was stored

    robust = report_lines(project, result)
    if robust:
        story += [Paragraph("Robustness to the reader's ostium plane", st["h2"])] + [
            Paragraph(esc(line), st["body"]) for line in robust]

    if covariates:
        from .covariates import covariate_section

        story += [PageBreak()] + covariate_section(project, result, W)

    # --- appendix: the solver
    story += [PageBreak(), Paragraph("Appendix: elastic metric and matching parameters", st["h1"]),
              table([["Distance key", esc(result.get("key") or "n/a")],
                     ["Elastic preset", esc(fq["preset"] or "unknown")],
                     ["Distance", Paragraph(DISTANCE_NOTE, st["cell"])],
                     ["Pairs", f"{fq['n_ok']} directed pairs computed" + (f", {fq['n_failed']} failed"
                                                                           if fq["n_failed"] else "")],
                     ["Software", f"LAA Studio (laa_core) {laa_core.__version__}"],
                     ["K-means", f"{km.get('n_runs', '?')} runs, seed {result.get('seed', 0)}"]],
                    col_widths=[45 * mm, 135 * mm], header=False, font_size=8)]
    story.append(Paragraph("Fit quality", st["h2"]))
    if fq["poor"]:
        story.append(Paragraph(f"{len(fq['poor'])} of {fq['n_ok']} directed pairs fit poorly (the deformed "
                               "source did not reach the target; their distances are less reliable):",
                               st["body"]))
        story.append(table([["Source", "Target", "Why"]] +
                           [[esc(a), esc(b), Paragraph(esc(w), st["cell"])] for a, b, w in fq["poor"][:MAX_POOR_ROWS]],
                           col_widths=[30 * mm, 30 * mm, 120 * mm], font_size=7.5))
        if len(fq["poor"]) > MAX_POOR_ROWS:
            story.append(Paragraph(f"... and {len(fq['poor']) - MAX_POOR_ROWS} more.", st["small"]))
    else:
        story.append(Paragraph(f"No poor fit among the {fq['n_ok']} directed pairs (pairs stored without a "
                               "fit record are counted as fitted).", st["body"]))
    params = display_params(matching_params(project, result))
    story.append(Paragraph("Elastic metric and matching parameters", st["h2"]))
    if params:
        half = (len(params) + 1) // 2
        left, right = params[:half], params[half:] + [("", "")] * (2 * half - len(params))
        story.append(table([["Parameter", "Value", "Parameter", "Value"]] +
                           [[esc(a), Paragraph(esc(b), st["cell"]), esc(c), Paragraph(esc(d), st["cell"])]
                            for (a, b), (c, d) in zip(left, right)],
                           col_widths=[45 * mm, 45 * mm, 45 * mm, 45 * mm], font_size=7.5))
    else:
        story.append(Paragraph("The stored pair results carry no parameters.", st["body"]))
    story.append(Paragraph(FORMAT_NOTE, st["small"]))

    doc, on_page = make_doc(out, f"LAA Studio cohort report: {name}",
                            f"LAA Studio {laa_core.__version__} | {name} | exported {when} | "
                            "research tool, not a diagnosis")
    doc.build(story, onFirstPage=on_page, onLaterPages=on_page)
    return out


def _within_median(D, ids, labels) -> float:
    vals = [D[a, b] for a in range(len(ids)) for b in range(a + 1, len(ids)) if labels[ids[a]] == labels[ids[b]]]
    return float(np.median(vals)) if vals else float("nan")
