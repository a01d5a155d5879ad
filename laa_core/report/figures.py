"""Matplotlib figures of the cohort analysis, rendered to PNG bytes (Agg, fixed size and dpi).

All functions take plain arrays/dicts and return ``bytes`` of a PNG, with no
time stamp or version in the PNG metadata (reproducible builds).
"""
from __future__ import annotations

import io

import numpy as np

DPI = 150
#: Colour of cluster k (1-based) is CLUSTER_COLORS[(k - 1) % len]: Okabe–Ito, colour-blind safe.
CLUSTER_COLORS = ["#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000"]


def cluster_color(k: int) -> str:
    return CLUSTER_COLORS[(int(k) - 1) % len(CLUSTER_COLORS)]


def cluster_rgb(k: int) -> tuple[float, float, float]:
    h = cluster_color(k).lstrip("#")
    return tuple(int(h[i:i + 2], 16) / 255 for i in (0, 2, 4))


def _fig(w_in: float, h_in: float):
    from matplotlib.figure import Figure          # no pyplot: the global backend is left alone (GUI)

    fig = Figure(figsize=(w_in, h_in), dpi=DPI)
    fig.set_layout_engine("constrained")
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def _order_by_cluster(ids, labels):
    return sorted(range(len(ids)), key=lambda i: (labels[ids[i]], i))


def heatmaps(D: np.ndarray, Dmds: np.ndarray, ids, labels: dict) -> bytes:
    """Elastic and MDS-space distance matrices side by side, rows ordered by cluster."""
    order = _order_by_cluster(ids, labels)
    fig = _fig(7.0, 3.4)
    axes = fig.subplots(1, 2)
    n = len(ids)
    for ax, M, title in ((axes[0], D, "Elastic H2 distance"), (axes[1], Dmds, "MDS-space distance")):
        im = ax.imshow(M[np.ix_(order, order)], cmap="viridis", interpolation="nearest")
        ax.set_title(title, fontsize=9)
        fig.colorbar(im, ax=ax, shrink=0.8).ax.tick_params(labelsize=7)
        # cluster boundaries
        labs = [labels[ids[i]] for i in order]
        for j in range(1, n):
            if labs[j] != labs[j - 1]:
                ax.axhline(j - 0.5, color="white", lw=0.8)
                ax.axvline(j - 0.5, color="white", lw=0.8)
        if n <= 30:
            ax.set_xticks(range(n), [ids[i] for i in order], rotation=90, fontsize=5)
            ax.set_yticks(range(n), [ids[i] for i in order], fontsize=5)
        else:
            ax.set_xticks([]), ax.set_yticks([])
            ax.set_xlabel(f"{n} patients, ordered by cluster", fontsize=7)
    return _png(fig)


def mds_map(pos: dict, labels: dict, thumbs: dict | None = None, highlight: str | None = None,
            highlight_pos=None, title: str = "MDS map", size=(7.0, 7.0), show_ids: bool = False,
            references: dict | None = None, reference_families: dict | None = None) -> bytes:
    """Patients at their MDS positions in cluster colours; ``thumbs`` {id: (h, w, 3) uint8}
    are drawn at the positions (with a frame in the cluster colour); ``highlight`` (an id)
    or ``highlight_pos`` ((2,) a new patient) is marked with a large black ring.
    ``show_ids`` writes each patient's ID beside its dot; ``references`` {ref id: position}
    draws the reference morphologies as grey crosses labelled by ``reference_families``."""
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage

    ids = list(pos)
    X = np.array([pos[i][:2] if len(pos[i]) >= 2 else [pos[i][0], 0.0] for i in ids])
    fig = _fig(*size)
    ax = fig.subplots()
    for c in sorted(set(labels[i] for i in ids)):
        sel = [j for j, i in enumerate(ids) if labels[i] == c]
        ax.scatter(X[sel, 0], X[sel, 1], s=28, color=cluster_color(c), label=f"Cluster {c}",
                   zorder=3, edgecolors="black", linewidths=0.3)
    if thumbs:
        _draw_thumbnails(ax, X, ids, labels, thumbs, min(size) * 0.82)
    if show_ids:
        _id_labels_after_layout(fig, ax, X, ids)
    if references:
        R = np.array([list(references[r])[:2] + [0.0] * (2 - len(references[r][:2])) for r in references])
        ax.scatter(R[:, 0], R[:, 1], marker="x", s=30, color="#777777", zorder=4,
                   label="reference morphologies")
        fams = reference_families or {}
        done = set()
        for (r, _), p in zip(references.items(), R):
            f = fams.get(r, r)
            if f in done:
                continue
            done.add(f)
            ax.annotate(f.replace("_", " ") + " (ref.)", p, xytext=(3, -8), textcoords="offset points",
                        fontsize=6, color="#555555", style="italic")
    hp = None
    if highlight is not None and highlight in pos:
        hp = X[ids.index(highlight)]
    elif highlight_pos is not None:
        hp = np.asarray(highlight_pos, dtype=float)[:2]
    if hp is not None:
        ax.scatter([hp[0]], [hp[1]], s=260, facecolors="none", edgecolors="black", linewidths=2.2, zorder=5)
        ax.scatter([hp[0]], [hp[1]], s=30, marker="*", color="black", zorder=6, label="this patient")
    ax.set_xlabel("MDS 1", fontsize=8)
    ax.set_ylabel("MDS 2", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal", adjustable="box" if thumbs else "datalim")
    ax.legend(fontsize=7, loc="best", framealpha=0.8)
    return _png(fig)


def _id_labels_after_layout(fig, ax, X, ids, fontsize: float = 6.0) -> None:
    """Each patient's ID beside its dot, moved (deterministically, with a thin leader line) where
    it would overlap another ID: the dense centre of a 22-patient map was unreadable. Placed in
    points once the layout is final (aspect, constrained layout), and kept out of the layout."""
    ax.margins(0.1)                                              # room for the labels at the edges
    ax.set_aspect("equal", adjustable="datalim")
    fig.draw_without_rendering()
    to_pt = 72.0 / fig.dpi
    P = ax.transData.transform(X) * to_pt                       # dots, in points
    h = fontsize * 1.25
    w = np.array([fontsize * 0.62 * len(str(i)) + 2.0 for i in ids])
    start = P + np.c_[3.0 + w / 2, np.full(len(w), 3.0 + h / 2)]   # label centres: above right of the dot
    C = place_labels(P, w, h)
    for j, i in enumerate(ids):
        off = C[j] - P[j]
        moved = not np.allclose(C[j], start[j])
        a = ax.annotate(i, X[j], xytext=tuple(off), textcoords="offset points", fontsize=fontsize,
                        color="#333333", ha="center", va="center",
                        arrowprops=dict(arrowstyle="-", color="#999999", lw=0.4, shrinkA=0, shrinkB=2)
                        if moved else None)
        a.set_in_layout(False)


def place_labels(P: np.ndarray, w: np.ndarray, h: float, dot: float = 3.0, rings: int = 60) -> np.ndarray:
    """Centres of labels of widths ``w`` (n,) and height ``h`` for points ``P`` (n, 2), all in
    points, no two overlapping and none over another point (a dot of radius ``dot``): each label
    in turn goes above right of its point if that is free, else at the first free place on rings
    growing around the point (16 directions a ring)."""
    C = np.empty((len(P), 2))
    ang = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    for j in range(len(P)):
        half = np.array([w[j] / 2 + 3.0, h / 2 + 3.0])
        cands = [P[j] + half] + [P[j] + m * half * [np.cos(a), np.sin(a)]
                                 for m in 1.0 + 0.5 * np.arange(rings) for a in ang]
        others = np.delete(P, j, axis=0)
        for c in cands:
            free = np.all((np.abs(c[0] - C[:j, 0]) >= (w[j] + w[:j]) / 2) | (np.abs(c[1] - C[:j, 1]) >= h))
            clear = np.all((np.abs(c[0] - others[:, 0]) >= w[j] / 2 + dot)
                           | (np.abs(c[1] - others[:, 1]) >= h / 2 + dot))
            if free and clear:
                break
        C[j] = c
    return C


def spread_boxes(P: np.ndarray, box: float, iters: int = 300) -> np.ndarray:
    """Positions near ``P`` (n, 2) where axis-aligned squares of side ``box`` do not overlap
    (iterative pairwise push apart + a weak pull back to ``P``; deterministic)."""
    Y = P.astype(float).copy()
    n = len(Y)
    if n < 2:
        return Y
    rng = np.random.default_rng(0)
    Y += rng.normal(scale=1e-6 * box, size=Y.shape)         # separate exact duplicates
    for _ in range(iters):
        d = Y[:, None, :] - Y[None, :, :]
        overlap = box - np.abs(d)                            # > 0 on both axes means overlap
        hit = (overlap[..., 0] > 0) & (overlap[..., 1] > 0)
        np.fill_diagonal(hit, False)
        if not hit.any():
            break
        # push along the axis of least overlap
        ax_ = np.argmin(overlap, axis=2)
        push = np.zeros_like(d)
        for a in (0, 1):
            sel = hit & (ax_ == a)
            push[..., a] += np.where(sel, np.sign(d[..., a]) * overlap[..., a] * 0.5, 0.0)
        Y += push.sum(axis=1) * 0.5 + 0.02 * (P - Y)
    return Y


def _draw_thumbnails(ax, X, ids, labels, thumbs, axes_in):
    """Thumbnails framed in the cluster colour, spread so they do not overlap, each with a thin
    leader line to its patient's true MDS position; axis limits made to fit them."""
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage

    sel = [j for j, i in enumerate(ids) if i in thumbs]
    side_in = float(np.clip(3.2 / np.sqrt(max(len(sel), 1)), 0.38, 0.75))   # thumbnail side, inches
    span = float(np.ptp(X, axis=0).max()) or 1.0
    # data units per inch after the limits grow by the boxes: solve span_total = span + 2.5 box
    box = side_in * 1.15 * span / (axes_in - 2.5 * side_in * 1.15)
    Y = spread_boxes(X[sel], box)
    for j, y in zip(sel, Y):
        img = thumbs[ids[j]]
        ab = AnnotationBbox(OffsetImage(img, zoom=side_in * 72.0 / img.shape[1]), tuple(X[j]), xybox=tuple(y),
                            xycoords="data", boxcoords="data", frameon=True, pad=0.08,
                            bboxprops=dict(edgecolor=cluster_color(labels[ids[j]]), lw=1.4),
                            arrowprops=dict(arrowstyle="-", color=cluster_color(labels[ids[j]]), lw=0.6),
                            zorder=2)
        ax.add_artist(ab)
    allp = np.vstack([X, Y])
    lo, hi = allp.min(axis=0) - box * 0.75, allp.max(axis=0) + box * 0.75
    c, half = (lo + hi) / 2, float((hi - lo).max()) / 2
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)


#: Marker of each K rule on the elbow plots (report and GUI).
RULE_MARKERS = {"knee": ("v", "#D55E00"), "elbow": ("s", "#009E73"), "silhouette": ("D", "#CC79A7"),
                "gap": ("^", "#56B4E9")}


def elbow_plot(inertia, k: int, k_method: str, rules: dict | None = None) -> bytes:
    """Inertia I(K) for K = 1..Kmax and |second difference|, the chosen K marked, and each
    rule's K (``rules`` {rule: K or None}) as a marker on the curve."""
    from laa_core.analysis.choose_k import k_method_label

    I = np.asarray(inertia, dtype=float)
    K = np.arange(1, len(I) + 1)
    fig = _fig(6.0, 2.8)
    ax = fig.subplots()
    ax.plot(K, I, "o-", color="#0072B2", label="inertia I(K)")
    ax.axvline(k, color="#D55E00", ls="--", lw=1, label=f"K = {k} used ({k_method_label({'k_method': k_method})})")
    draw_rule_markers(ax, I, rules)
    if len(I) >= 3:
        d2 = np.abs(I[:-2] - 2 * I[1:-1] + I[2:])
        ax2 = ax.twinx()
        ax2.bar(K[1:-1], d2, width=0.35, color="#999999", alpha=0.5, label="|second difference|")
        ax2.set_ylabel("|I(K-1) - 2 I(K) + I(K+1)|", fontsize=7)
        ax2.tick_params(labelsize=7)
        ax2.legend(fontsize=7, loc="center right")
        ax.set_zorder(ax2.get_zorder() + 1)          # the curve and the rule markers above the bars
        ax.patch.set_visible(False)
    ax.set_xlabel("number of clusters K", fontsize=8)
    ax.set_ylabel("inertia (MDS units squared)", fontsize=8)
    ax.set_xticks(K)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7, loc="upper right")
    return _png(fig)


def draw_rule_markers(ax, inertia, rules: dict | None) -> None:
    """Each rule's K as a marker on the inertia curve, stacked upwards where rules coincide
    (matplotlib ``ax``; shared by the report and the GUI's Elbow panel)."""
    from laa_core.analysis.choose_k import RULE_LABELS

    I = np.asarray(inertia, dtype=float)
    span = float(I.max() - I.min()) or 1.0
    seen: dict[int, int] = {}
    for rule, kr in (rules or {}).items():
        if kr is None or not 1 <= kr <= len(I):
            continue
        j = seen.get(kr, 0)
        seen[kr] = j + 1
        marker, colour = RULE_MARKERS.get(rule, ("o", "#000000"))
        ax.plot([kr], [I[kr - 1] + span * (0.07 + 0.09 * j)], marker=marker, color=colour, ls="none", ms=7,
                label=f"{RULE_LABELS.get(rule, rule)}: K = {kr}", zorder=5)


def dendrogram_plot(Z, ids, labels: dict, cut_height: float) -> bytes:
    """Average-linkage dendrogram with the cut line; leaves coloured by cluster."""
    from scipy.cluster.hierarchy import dendrogram

    Z = np.asarray(Z, dtype=float)
    n = len(ids)
    fig = _fig(7.0, 3.8 if n <= 40 else 3.0)
    ax = fig.subplots()
    leaf_colors = {}

    def link_color(node):
        if node < n:
            return cluster_color(labels[ids[node]])
        a, b = int(Z[node - n, 0]), int(Z[node - n, 1])
        ca, cb = leaf_colors.setdefault(a, link_color(a)), leaf_colors.setdefault(b, link_color(b))
        return ca if ca == cb else "#777777"

    dn = dendrogram(Z, ax=ax, labels=list(ids) if n <= 40 else None, no_labels=n > 40,
                    link_color_func=link_color, leaf_font_size=6 if n <= 40 else 0, leaf_rotation=90)
    ax.axhline(cut_height, color="#D55E00", ls="--", lw=1)
    ax.text(ax.get_xlim()[0], cut_height, f"  cut at {cut_height:.3f}", color="#D55E00", fontsize=7,
            va="bottom", ha="left")
    if n <= 40:
        for tick, leaf in zip(ax.get_xticklabels(), dn["leaves"]):
            tick.set_color(cluster_color(labels[ids[leaf]]))
    ax.set_ylabel("MDS distance (average linkage)", fontsize=7)
    ax.tick_params(axis="y", labelsize=7)
    return _png(fig)


def _plane_axes(n):
    n = np.asarray(n, dtype=float)
    n = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return n, u, np.cross(n, u)


def sample_oblique(image, centre, ax1, ax2, half_mm: float = 35.0, px: int = 160) -> np.ndarray:
    """HU of a SimpleITK ``image`` on the square of side 2·half_mm (mm) centred at ``centre``
    spanned by the unit vectors ``ax1`` (columns) and ``ax2`` (rows, upwards): (px, px) float,
    trilinear, -1024 outside the scan."""
    import SimpleITK as sitk
    from scipy.ndimage import map_coordinates

    arr = sitk.GetArrayViewFromImage(image)                    # (z, y, x)
    s = np.linspace(-half_mm, half_mm, px)
    P = (np.asarray(centre, float)[None, None, :] + s[None, :, None] * np.asarray(ax1)[None, None, :]
         + s[::-1, None, None] * np.asarray(ax2)[None, None, :])
    origin = np.array(image.GetOrigin())
    spacing = np.array(image.GetSpacing())
    direction = np.array(image.GetDirection()).reshape(3, 3)
    idx = ((P - origin) @ direction) / spacing                 # continuous (x, y, z) index
    coords = np.stack([idx[..., 2], idx[..., 1], idx[..., 0]])
    return map_coordinates(np.asarray(arr, dtype=np.float32), coords, order=1, cval=-1024.0)


def ct_plane_slices(image, origin, normal, ostium_pts=None, half_mm: float = 35.0) -> bytes:
    """Two oblique CT slices (cardiac window W 600 / L 200): in the ostium plane with the ostium
    contour (red), and across it (the plane's normal pointing up) with the plane as a line —
    the views readers use to check the plane against the ridge."""
    n, u, v = _plane_axes(normal)
    o = np.asarray(origin, dtype=float)
    fig = _fig(6.4, 3.3)
    axes = fig.subplots(1, 2)
    lo, hi = 200 - 300, 200 + 300
    a = sample_oblique(image, o, u, v, half_mm)
    axes[0].imshow(a, cmap="gray", vmin=lo, vmax=hi, extent=(-half_mm, half_mm, -half_mm, half_mm))
    if ostium_pts is not None and len(ostium_pts):
        q = np.asarray(ostium_pts, float) - o
        loop = np.vstack([q, q[:1]])
        axes[0].plot(loop @ u, loop @ v, color="#E00000", lw=1.2)
    axes[0].set_title("In the ostium plane (red: ostium)", fontsize=8)
    b = sample_oblique(image, o, u, n, half_mm)
    axes[1].imshow(b, cmap="gray", vmin=lo, vmax=hi, extent=(-half_mm, half_mm, -half_mm, half_mm))
    axes[1].axhline(0.0, color="#1E6FE0", lw=1.4)
    axes[1].set_title("Across the plane (blue: ostium plane, LAA above)", fontsize=8)
    for ax in axes:
        ax.set_xlabel("mm", fontsize=7)
        ax.tick_params(labelsize=6)
    return _png(fig)
