"""The cohort report's clinical covariates pages (only when asked: ``--covariates``).

Shows per-cluster summaries of every recorded field next to the shape measurements, the tests
of association with their p-values, effect sizes and numbers of patients with data, and the
logistic model of prior stroke/TIA (or why it was not fitted). Only aggregates per cluster are
printed, never one patient's values. The statistics are those of
:mod:`laa_core.analysis.covariate_stats`.
"""
from __future__ import annotations

from laa_core.cohort.covariates import SYNTHETIC_SETTING
from laa_core.measurements import MEASUREMENTS

from .common import esc, fmt_meas, styles, table


def fmt_p(p) -> str:
    """A p-value as printed: 3 decimals, '< 0.001' below that, 'n/a' for none."""
    if p is None:
        return "n/a"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def _number_cell(s: dict, size: int, decimals: int = 1) -> str:
    if not s["n"]:
        return "no data"
    text = (fmt_meas(s['median'], decimals) if s["n"] == 1 else     # one patient: its value, no range
            f"{fmt_meas(s['median'], decimals)} ({fmt_meas(s['q1'], decimals)}–{fmt_meas(s['q3'], decimals)})")
    return text + (f", n = {s['n']}" if s["n"] < size else "")


def _count_cell(s: dict, level: str) -> str:
    if not s["n"]:
        return "no data"
    return f"{s['counts'][level]}/{s['n']} ({s['percent'][level]:.0f}%)"


def note_text(test: dict) -> str:
    """The short method note of a test (the page's footnote explains them)."""
    if not test.get("test"):
        return test.get("reason", "")
    shape = "×".join(str(x) for x in test.get("shape", []))
    return {"exact": "exact p (2×2 table)", "chi2": f"chi-square ({shape} table, expected counts ≥ 5)",
            "monte_carlo": f"Monte Carlo p ({shape} table)"}.get(test.get("method"), test.get("note", ""))


def effect_text(test: dict) -> str:
    if not test.get("test"):
        return ""
    name = "ε²" if test["effect_name"] == "epsilon²" else test["effect_name"]
    text = f"{name} = {test['effect']:.2f}"
    if test.get("odds_ratio") is not None:
        text += f"; odds ratio {test['odds_ratio']:.2f}" if test["odds_ratio"] < 1e6 else "; odds ratio ∞"
    return text


def summary_rows(stats: dict) -> tuple[list[list[str]], list[str]]:
    """Rows of the per-cluster table (label, one cell per cluster, all) and the fields without data."""
    clusters = [str(c) for c in stats["clusters"]]
    sizes = stats["sizes"]
    rows, empty = [], []
    for f in stats["fields"]:
        if not f["n_with_data"]:
            empty.append(f["label"])
            continue
        if f["kind"] == "number":
            unit = f" ({f['unit']})" if f["unit"] else ""
            rows.append([f"{f['label']}{unit}"]
                        + [_number_cell(f["per_cluster"][c], sizes[c]) for c in clusters]
                        + [_number_cell(f["all"], stats["n_patients"])])
        elif f["kind"] == "yesno":
            rows.append([f"{f['label']}: yes"] + [_count_cell(f["per_cluster"][c], "yes") for c in clusters]
                        + [_count_cell(f["all"], "yes")])
        else:
            for level in f["levels"]:
                rows.append([f"{f['label']}: {level}"]
                            + [_count_cell(f["per_cluster"][c], level) for c in clusters]
                            + [_count_cell(f["all"], level)])
    return rows, empty


def measurement_rows(stats: dict) -> list[list[str]]:
    decimals = {key: dec for _, key, _, dec in MEASUREMENTS}
    clusters = [str(c) for c in stats["clusters"]]
    rows = []
    for m in stats["measurements"]:
        if not m["n_with_data"]:
            continue
        dec = decimals.get(m["name"], 1)
        rows.append([f"{m['label']} ({m['unit']})"]
                    + [_number_cell(m["per_cluster"][c], stats["sizes"][c], dec) for c in clusters]
                    + [_number_cell(m["all"], stats["n_patients"], dec)])
    return rows


def covariate_section(project, run: dict, width) -> list:
    """The flowables of the covariates pages for clustering ``run`` of ``project``."""
    from reportlab.lib.units import mm
    from reportlab.platypus import KeepTogether, Paragraph, Spacer

    from laa_core.analysis.covariate_stats import FISHER_RESAMPLES, project_covariates

    st = styles()
    stats = project_covariates(project, run)
    clusters = [str(c) for c in stats["clusters"]]
    n = stats["n_patients"]
    story = [Paragraph("Clinical covariates", st["h1"])]
    if project.get_setting(SYNTHETIC_SETTING):
        story.append(Paragraph("SYNTHETIC DATA: these covariates were made up for the demo cohort "
                               "(covariates_synthetic.csv); they describe no patient.", st["note"]))
    story.append(Paragraph(
        f"Per cluster, for the {n} clustered patients: yes/no and category fields as count/patients with "
        f"data (percentage); numbers as median (interquartile range), with 'n =' where not every member "
        f"has the field recorded. Only totals per cluster are shown, no patient's values.",
        st["body"]))
    rows, empty = summary_rows(stats)
    meas = measurement_rows(stats)
    label_w = 52 * mm
    col_w = (width - label_w) / (len(clusters) + 1)
    font = 7.5 if len(clusters) <= 5 else 6.5
    header = ["Field"] + [f"Cluster {c} (n = {stats['sizes'][c]})" for c in clusters] + [f"All (n = {n})"]
    cell = st["cell"].clone("cv", fontSize=font, leading=font + 1.5)
    wrap = lambda r: [Paragraph(esc(x), cell) for x in r]   # noqa: E731
    if rows:
        story += [Spacer(1, 2 * mm), table([wrap(header)] + [wrap(r) for r in rows],
                                          col_widths=[label_w] + [col_w] * (len(clusters) + 1), font_size=font)]
    else:
        ro = getattr(project, "read_only", False)           # the import would be refused: copy first
        story.append(Paragraph("No covariate is recorded for the clustered patients: "
                               + ("copy the project (read-only here) to a writable folder COPY, then " if ro else "")
                               # a generic folder name: the project's path may name a patient or a user
                               + f"import them with <i>laa-studio covariates {'COPY' if ro else 'PROJECT'} "
                               "--import FILE.csv</i>" + ("" if ro else " (PROJECT: this project's folder)")
                               + ".", st["body"]))
    if empty:
        story.append(Paragraph(f"No data recorded for: {esc(', '.join(empty))}.", st["small"]))
    if meas:
        story += [Spacer(1, 3 * mm), Paragraph("Shape measurements per cluster (for reference; not tested: the "
                                               "clusters were formed from the shapes)", st["h2"]),
                  table([wrap(header)] + [wrap(r) for r in meas],
                        col_widths=[label_w] + [col_w] * (len(clusters) + 1), font_size=font)]

    tested = [f for f in stats["fields"] if f["n_with_data"]]
    test_rows = [wrap(["Field", "Test", "p", "Effect size", "Patients with data", "Note"])]
    for f in tested:
        t = f["test"]
        test_rows.append(wrap([f["label"], t.get("test") or "not tested", fmt_p(t.get("p")), effect_text(t),
                               f"{f['n_with_data']} of {n}", note_text(t)]))
    if not tested:      # no covariate recorded: a sentence, not an empty table
        story += [Spacer(1, 3 * mm), Paragraph("Tests of association with the cluster", st["h2"]),
                  Paragraph("No test: no clinical covariate is recorded for the clustered patients.", st["body"])]
    else:
        story += [Spacer(1, 3 * mm),
                  KeepTogether([Paragraph("Tests of association with the cluster", st["h2"]),
                                Paragraph(esc(stats["p_value_sentence"]), st["body"]), Spacer(1, 2 * mm),
                                table(test_rows, col_widths=[36 * mm, 30 * mm, 14 * mm, 38 * mm, 20 * mm, 42 * mm],
                                      font_size=font)])]
    if tested:
        story.append(Paragraph(
            f"Yes/no and category fields: Fisher's exact test on the clusters × values table (exact p for 2×2 "
            f"tables; for larger ones a Monte Carlo p from {FISHER_RESAMPLES:,} random tables with the observed "
            f"margins, seed 0, reproducible), or the chi-square test when every expected count is at least 5. "
            "Numbers: Kruskal–Wallis test. Effect sizes: Cramér's V (0 none to 1 complete) and "
            "ε² = H/(n − 1) (0 to 1). Patients with data: clustered patients with the field recorded.", st["small"]))

    lm = stats["logistic"]
    block = [Paragraph("Prior stroke/TIA by cluster, adjusted for CHA<sub>2</sub>DS<sub>2</sub>-VASc", st["h2"])]
    if lm["fitted"]:
        lrows = [wrap(["Term", "Odds ratio (95% CI)", "p"])]
        for t in lm["terms"]:
            name = (f"{t['term']} vs cluster {lm['reference']}" if t["term"].startswith("cluster")
                    else "CHA2DS2-VASc, per point")
            lrows.append(wrap([name, f"{t['odds_ratio']:.2f} ({t['ci_low']:.2f}–{t['ci_high']:.2f})", fmt_p(t["p"])]))
        block += [Paragraph(f"Logistic regression on the {lm['n']} patients with both fields ({lm['events']} with a "
                            f"prior stroke/TIA); reference: cluster {lm['reference']}, the largest. "
                            f"{lm['cluster_test']}: p = {fmt_p(lm['cluster_p'])}.", st["body"]),
                  Spacer(1, 2 * mm), table(lrows, col_widths=[60 * mm, 50 * mm, 20 * mm], font_size=font)]
    else:
        block.append(Paragraph(f"Not fitted: {esc(lm['reason'])}.", st["body"]))
    story += [Spacer(1, 3 * mm), KeepTogether(block)]
    return story
