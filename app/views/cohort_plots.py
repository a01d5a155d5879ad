"""The 2-D plots of the cohort view, drawn on a matplotlib ``Figure`` from an ``analyse`` dict.

Each function clears the figure and draws one plot; none computes anything
beyond arranging the numbers of the analysis for display.
"""
from __future__ import annotations

import numpy as np

from app.views.viewer3d import NEW_COLOUR, cluster_colour


def _draw(fig):
    """Ask for a redraw at the next event-loop turn (several requests cost one draw)."""
    fig.canvas.draw_idle()


def labels_for(result: dict, method: str) -> dict:
    """``{id: cluster}`` of the chosen method ('kmeans' or 'agglomerative')."""
    if method == "agglomerative":
        return {k: int(v) for k, v in result["agglomerative"]["labels"].items()}
    return {k: int(v) for k, v in result["labels"].items()}


def draw_scatter(fig, result: dict, method: str, selected=None, placed: dict | None = None,
                 colours: dict | None = None, legend=(), references: dict | None = None):
    """MDS map: one dot per patient in its cluster colour, labelled; new patients as stars.
    ``references``: the :func:`laa_core.analysis.references.nearest` dict, its shapes drawn as
    grey crosses labelled "<family> (ref.)".

    ``colours`` ``{id: colour}`` and ``legend`` ``[(text, colour)]``: colour by something else
    (a clinical covariate) instead of the cluster.
    """
    fig.clear()
    ax = fig.add_subplot(111)
    labels = labels_for(result, method)
    ids = list(result["mds"].keys())
    X = np.array([result["mds"][i] for i in ids])
    if X.shape[1] < 2:
        X = np.column_stack([X[:, 0], np.zeros(len(X))])
    if colours:
        ax.scatter(X[:, 0], X[:, 1], s=46, color=[colours.get(i, "#cfcfcf") for i in ids],
                   edgecolors="white", linewidths=0.8, zorder=3)
        for text, colour in legend:
            ax.scatter([], [], s=46, color=colour, label=text)
    for c in sorted(set(labels.values())) if not colours else ():
        idx = [j for j, i in enumerate(ids) if labels[i] == c]
        ax.scatter(X[idx, 0], X[idx, 1], s=46, color=cluster_colour(c - 1), label=f"cluster {c}",
                   edgecolors="white", linewidths=0.8, zorder=3)
    for j, i in enumerate(ids):
        ax.annotate(i, X[j, :2], xytext=(4, 4), textcoords="offset points", fontsize=7, color="#333333")
        if i == selected:
            ax.scatter([X[j, 0]], [X[j, 1]], s=180, facecolors="none", edgecolors="#111",
                       linewidths=1.6, zorder=4)
    for pid, pl in (placed or {}).items():
        x = list(pl["position"]) + [0.0]
        ax.scatter([x[0]], [x[1]], marker="*", s=220, color=NEW_COLOUR, zorder=5,
                   label=f"new: {pid}")
        ax.annotate(f"{pid} (new → {pl.get('cluster')}, p={pl.get('confidence', 0):.2f})",
                    (x[0], x[1]), xytext=(6, -10), textcoords="offset points", fontsize=8,
                    fontweight="bold")
    if references and references.get("positions"):
        fams = references.get("families", {})
        R = np.array([(list(p) + [0.0])[:2] for p in references["positions"].values()])
        ax.scatter(R[:, 0], R[:, 1], marker="x", s=40, color="#666666", zorder=4,
                   label="reference morphologies (not a diagnosis)")
        for r, p in zip(references["positions"], R):
            ax.annotate(fams.get(r, r).replace("_", " ") + " (ref.)", p, xytext=(4, -9),
                        textcoords="offset points", fontsize=6, color="#555555", style="italic")
    ax.set_xlabel("MDS 1")
    ax.set_ylabel("MDS 2")
    dims = int(result.get("m", X.shape[1]))
    axes = "" if dims <= 2 else f"axes 1-2 of m = {dims}, "
    ax.set_title(f"MDS map ({axes}stress {result.get('stress', float('nan')):.3f}), "
                 f"K = {result['k']} ({'agglomerative' if method == 'agglomerative' else 'K-means'})",
                 fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.25)
    ax.legend(fontsize=7, loc="best")
    _draw(fig)


def draw_elbow(fig, result: dict):
    """Inertia I(K) for K = 1..kmax with the K used ringed and each K rule's choice marked;
    a line under the plot says when the rules disagree."""
    from laa_core.analysis.choose_k import k_method_label
    from laa_core.report.figures import draw_rule_markers

    fig.clear()
    ax = fig.add_subplot(111)
    inertia = result.get("inertia") or []
    ks = np.arange(1, len(inertia) + 1)
    ax.plot(ks, inertia, "o-", color="#4e79a7")
    k = result["k"]
    rules = result.get("k_rules") or {}
    if 1 <= k <= len(inertia):
        ax.plot([k], [inertia[k - 1]], "o", ms=13, mfc="none", mec="#e15759", mew=2,
                label=f"K = {k} used ({k_method_label(result)})")
    if inertia:
        draw_rule_markers(ax, inertia, rules.get("choices"))
        ax.legend(fontsize=8)
    ax.set_xlabel("number of clusters K")
    ax.set_ylabel("K-means inertia (MDS units²)")
    ax.set_title("Elbow: the K each rule chooses", fontsize=10)
    if rules.get("disagreement"):
        import textwrap

        # inside the axes, right of the bend where inertia has flattened (a figure text under the
        # plot overlaps the axis label in the constrained layout)
        ax.text(0.98, 0.6, "\n".join(textwrap.wrap(rules["disagreement"], 48)), transform=ax.transAxes,
                fontsize=7, color="#8B0000", ha="right", va="center",
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8})
    ax.set_xticks(ks)
    ax.grid(alpha=0.25)
    _draw(fig)


def _link_colours(Z: np.ndarray, ids: list[str], labels: dict) -> dict:
    """Colour of each dendrogram link: its cluster's colour when all its leaves share one."""
    n = len(ids)
    members = {j: {labels[ids[j]]} for j in range(n)}
    out = {}
    for t, row in enumerate(Z):
        a, b = int(row[0]), int(row[1])
        members[n + t] = members[a] | members[b]
        s = members[n + t]
        out[n + t] = cluster_colour(next(iter(s)) - 1) if len(s) == 1 else "#777777"
    return out


def draw_dendrogram(fig, result: dict):
    """Average-linkage dendrogram, coloured as the agglomerative clusters, with the cut line."""
    from scipy.cluster.hierarchy import dendrogram

    fig.clear()
    ax = fig.add_subplot(111)
    Z = np.asarray(result["dendrogram"]["linkage"], dtype=float)
    ids = list(result["mds"].keys())
    labels = labels_for(result, "agglomerative")
    colours = _link_colours(Z, ids, labels)
    dendrogram(Z, labels=ids, ax=ax, link_color_func=lambda k: colours.get(k, "#777777"),
               leaf_font_size=7, leaf_rotation=90)
    for tick in ax.get_xticklabels():
        tick.set_color(cluster_colour(labels.get(tick.get_text(), 1) - 1))
    cut = result["dendrogram"]["cut_height"]
    ax.axhline(cut, ls="--", color="#e15759", lw=1.2, label=f"cut for K = {result['k']}")
    ax.set_ylabel("merge height (MDS units)")
    ax.set_title("Agglomerative clustering (average linkage)", fontsize=10)
    ax.legend(fontsize=8)
    _draw(fig)


def draw_heatmaps(fig, result: dict, D: np.ndarray, ids: list[str], method: str):
    """Elastic distances beside the MDS (Euclidean) distances, rows ordered by cluster."""
    fig.clear()
    labels = labels_for(result, method)
    order = sorted(range(len(ids)), key=lambda j: (labels.get(ids[j], 0), ids[j]))
    Do = D[np.ix_(order, order)]
    X = np.array([result["mds"][ids[j]] for j in order])
    E = np.linalg.norm(X[:, None, :] - X[None, :, :], axis=2)
    names = [ids[j] for j in order]
    for k, (M, title) in enumerate(((Do, "elastic H2 distance"), (E, "MDS distance"))):
        ax = fig.add_subplot(2, 1, k + 1)
        im = ax.imshow(M, cmap="viridis", interpolation="nearest")
        ax.set_title(title, fontsize=10)
        step = max(1, len(names) // 20)
        ax.set_xticks(range(0, len(names), step))
        ax.set_yticks(range(0, len(names), step))
        ax.set_xticklabels(names[::step], rotation=90, fontsize=6)
        ax.set_yticklabels(names[::step], fontsize=6)
        # cluster boundaries
        labs = [labels.get(n, 0) for n in names]
        for j in range(1, len(labs)):
            if labs[j] != labs[j - 1]:
                ax.axhline(j - 0.5, color="white", lw=0.8)
                ax.axvline(j - 0.5, color="white", lw=0.8)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    _draw(fig)


def quality_rows(result: dict) -> list[tuple[str, str, str]]:
    """[(score, K-means 'median (lo to hi); mean', agglomerative value)] for the quality table
    (the median is central so no value lies outside its own interval)."""
    from laa_core.report.common import interval

    def iv(s):
        return "–" if not s or s.get("mean") is None else interval(s)

    km, ag = result.get("kmeans", {}), result.get("agglomerative", {})
    rows = []
    for key, name in (("silhouette", "Silhouette (higher is better)"),
                      ("calinski_harabasz", "Calinski–Harabasz (higher is better)"),
                      ("davies_bouldin", "Davies–Bouldin (lower is better)")):
        v = ag.get(key)
        rows.append((name, iv(km.get(key)), "–" if v is None else f"{float(v):.3f}"))
    rows.append(("ARI, K-means runs vs agglomerative", iv(result.get("ari")), ""))
    rows.append(("NMI, K-means runs vs agglomerative", iv(result.get("nmi")), ""))
    rows.append(("MDS stress (Kruskal-1)", f"{result.get('stress', float('nan')):.3f}", ""))
    n_runs = km.get("n_runs")
    if n_runs:
        rows.append(("K-means runs (modal partition count)",
                     f"{n_runs} ({km.get('modal_count', '?')})", ""))
    stab = result.get("stability")
    if stab:
        for c, v in stab.get("cluster", {}).items():
            lo = (stab.get("loo") or {}).get("clusters", {}).get(c)
            rows.append((f"Stability of cluster {c} (bootstrap Jaccard; leave-one-out)", f"{v:.2f}",
                         "" if lo is None else f"{lo:.2f}"))
        pat = [v for v in stab.get("patient", {}).values() if v is not None]
        if pat:
            rows.append(("Patient stability (cluster-mates kept), median [min]",
                         f"{np.median(pat):.2f}  [{min(pat):.2f}]", ""))
    from laa_core.analysis.stability import reliability

    for w in reliability(result, stab)["warnings"]:
        rows.append(("Warning", w, ""))
    return rows
