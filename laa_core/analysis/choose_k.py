"""Rules that choose the number of clusters K, all computed, each one's choice reported.

Every rule works on the MDS coordinates ``X`` (n, m) of the cohort and the
K-means inertia curve I(K), K = 1..Kmax (see :func:`clustering.inertia_curve`).

* ``elbow`` — the paper's rule (kept to reproduce it): the K = 2..Kmax-1 with
  the largest |I(K-1) - 2 I(K) + I(K+1)|. In the plane it cannot single out
  four equally spaced clusters (docs/ANALYSIS.md): the first halving of the
  cohort always has the largest second difference.
* ``knee`` — the default, the bend a person sees in the plot (Kneedle,
  Satopää et al. 2011, written here) on the logarithm of the inertia: rescale
  K and log I(K) to [0, 1] over K = 1..Kmax, draw the chord from the first to
  the last point and take the K = 2..Kmax-1 whose point lies farthest below
  it. On log I a drop counts by the fraction of the inertia it removes, so a
  cluster split late (the fourth of four) weighs as much as the first split;
  on I itself Kneedle favours the first large drops and misses K >= 4 in
  most random planar configurations (measured: docs/ANALYSIS.md).
* ``silhouette`` — the K = 2..Kmax whose best K-means partition (lowest
  inertia over the runs) has the largest mean silhouette.
* ``gap`` — the gap statistic (Tibshirani, Walther & Hastie 2001):
  Gap(K) = mean_b log I_b(K) - log I(K) against ``n_ref`` reference cohorts
  drawn uniformly in the box of the data's principal axes, s(K) = sd ·
  sqrt(1 + 1/n_ref). K is chosen by the "first SE max" rule (Maechler's
  default in R's ``cluster::clusGap``): find the first local maximum K* of Gap,
  then take the smallest K with Gap(K) >= Gap(K*) - s(K*). (Tibshirani's
  original "smallest K with Gap(K) >= Gap(K+1) - s(K+1)" stops at K = 1 on
  small cohorts whose first split is not a real one, e.g. four clusters at a
  square's corners.) K = 1 means "no cluster structure found"; it is reported,
  never used to cluster.

:func:`choose_all` returns every rule's K and a sentence when they disagree.
"""
from __future__ import annotations

import numpy as np

from . import clustering as cl
from .errors import AnalysisError

#: The rules in the order they are shown; DEFAULT_RULE is what "auto" uses.
RULES = ("knee", "elbow", "silhouette", "gap")
DEFAULT_RULE = "knee"

RULE_NAMES = {
    "knee": "knee of the inertia curve (farthest below the chord)",
    "elbow": "paper's elbow (largest |second difference| of inertia)",
    "silhouette": "largest mean silhouette",
    "gap": "gap statistic (Tibshirani 2001)",
}

#: Short labels for plots and tables.
RULE_LABELS = {"knee": "knee", "elbow": "paper's elbow", "silhouette": "silhouette", "gap": "gap statistic"}

#: ``k_method`` of a K that no rule chose: the only K a clustering allows (2 <= K < n); the
#: result's ``k_note`` says why ("3 patients, 3 distinct shapes").
NO_RULE = "no rule"


def k_method_of(result: dict) -> tuple[str, str]:
    """``(k_method, k_note)`` of a clustering result. Runs stored before session 12 kept the
    reason in the method itself ("only possible K (3 patients, 3 distinct shapes)")."""
    method, note = str(result.get("k_method") or ""), str(result.get("k_note") or "")
    if method.startswith("only possible K"):
        return NO_RULE, note or method[len("only possible K"):].strip(" ()")
    return method, note


def k_method_label(result: dict) -> str:
    """A few words on how K was chosen, for plots and the GUI ("knee", "user", "no rule: ...")."""
    method, note = k_method_of(result)
    if method == NO_RULE:
        return "no rule: the only K possible" + (f" with {note}" if note else "")
    return RULE_LABELS.get(method, method)


def knee(inertia) -> int:
    """Kneedle K on log I(1..Kmax) of a decreasing inertia curve (see module doc). Needs Kmax >= 3.

    Ties go to the smaller K. A curve with no drop at all (all equal) gives K = 2.
    Inertia values of 0 (K at or above the number of distinct points) are
    clipped to 1e-12 I(1).
    """
    I = np.asarray(inertia, dtype=np.float64)
    if I.size < 3:
        raise AnalysisError("the knee needs the inertia for at least K = 1, 2, 3 (4 patients or more)")
    if not I[0] > 0:
        return 2
    I = np.log(np.maximum(I, 1e-12 * I[0]))
    span = I[0] - I[-1]
    if not span > 0:
        return 2
    x = np.arange(I.size) / (I.size - 1)
    y = (I - I[-1]) / span
    below = (1.0 - x) - y                   # how far each point lies below the chord
    inner = below[1:-1]                     # K = 2..Kmax-1
    return int(np.argmax(inner)) + 2


def silhouette_curve(X: np.ndarray, kmax: int, n_runs: int = 10, seed: int = 0) -> list[float | None]:
    """Mean silhouette of the best-inertia K-means partition for K = 2..kmax (None if undefined)."""
    out = []
    for k in range(2, kmax + 1):
        best = min((cl.kmeans_once(X, k, seed + r) for r in range(n_runs)), key=lambda t: t[1])
        out.append(cl.scores(X, best[0])["silhouette"])
    return out


def silhouette_k(curve) -> int | None:
    """K = 2.. with the largest silhouette in ``curve`` (from :func:`silhouette_curve`)."""
    vals = [(-1.0 if v is None else v) for v in curve]
    if not vals or max(vals) <= -1.0:
        return None
    return int(np.argmax(vals)) + 2


def gap_curve(X: np.ndarray, inertia, n_ref: int = 10, n_runs: int = 3, seed: int = 0):
    """``(gap (Kmax,), s (Kmax,))`` for K = 1..Kmax, the reference cohorts uniform in the box
    of the principal axes of ``X`` (n, m); each reference's I(K) is the lowest of ``n_runs``
    K-means runs. Deterministic for a given seed."""
    X = np.asarray(X, dtype=np.float64)
    kmax = len(inertia)
    Xc = X - X.mean(axis=0)
    _, _, Vt = np.linalg.svd(Xc, full_matrices=False)
    Y = Xc @ Vt.T
    lo, hi = Y.min(axis=0), Y.max(axis=0)
    rng = np.random.default_rng(seed)
    logs = np.empty((n_ref, kmax))
    for b in range(n_ref):
        R = rng.uniform(lo, hi, size=Y.shape) @ Vt
        logs[b] = np.log(np.maximum(cl.inertia_curve(R, kmax, n_runs=n_runs, seed=seed), 1e-300))
    log_w = np.log(np.maximum(np.asarray(inertia, dtype=np.float64), 1e-300))
    gap = logs.mean(axis=0) - log_w
    s = logs.std(axis=0) * np.sqrt(1.0 + 1.0 / n_ref)
    return gap, s


def gap_k(gap, s) -> int:
    """"First SE max": K* = the first local maximum of Gap (Kmax if it keeps rising), then the
    smallest K with Gap(K) >= Gap(K*) - s(K*) (1-based K)."""
    gap = np.asarray(gap, dtype=np.float64)
    star = len(gap) - 1
    for j in range(len(gap) - 1):
        if gap[j] >= gap[j + 1]:
            star = j
            break
    return int(np.flatnonzero(gap[:star + 1] >= gap[star] - s[star])[0]) + 1


def choose_all(X: np.ndarray, inertia, n_runs: int = 10, seed: int = 0) -> dict:
    """Every rule's K on the cohort ``X`` (n, m) with inertia curve I(1..Kmax).

    Returns ``{"choices": {rule: K or None}, "default": DEFAULT_RULE,
    "silhouette_curve": [K = 2..Kmax], "gap": [K = 1..Kmax], "gap_s": [...],
    "agree": bool, "disagreement": sentence or ""}``. A rule that cannot be
    computed (too few K) gives None. ``agree`` compares the rules that chose a
    K >= 2 (a gap K of 1 is reported separately in the sentence).
    """
    inertia = [float(v) for v in inertia]
    kmax = len(inertia)
    choices: dict[str, int | None] = {r: None for r in RULES}
    out = {"default": DEFAULT_RULE, "silhouette_curve": [], "gap": [], "gap_s": []}
    if kmax >= 3:
        choices["knee"] = knee(inertia)
        choices["elbow"] = cl.elbow(inertia)
    if kmax >= 2:
        curve = silhouette_curve(X, kmax, n_runs=n_runs, seed=seed)
        out["silhouette_curve"] = curve
        choices["silhouette"] = silhouette_k(curve)
        gap, s = gap_curve(X, inertia, seed=seed)
        out["gap"], out["gap_s"] = [float(v) for v in gap], [float(v) for v in s]
        choices["gap"] = gap_k(gap, s)
    out["choices"] = choices
    out["agree"], out["disagreement"] = _disagreement(choices)
    return out


def _disagreement(choices: dict) -> tuple[bool, str]:
    ks = {r: k for r, k in choices.items() if k is not None and k >= 2}
    notes = []
    if len(set(ks.values())) > 1:
        groups: dict[int, list[str]] = {}
        for r, k in ks.items():
            groups.setdefault(k, []).append(RULE_LABELS[r])
        notes.append("The rules for K disagree: " + "; ".join(
            f"{' and '.join(names)} {'choose' if len(names) > 1 else 'chooses'} K = {k}"
            for k, names in sorted(groups.items())) + ".")
    if choices.get("gap") == 1:
        notes.append("The gap statistic finds no clear cluster structure (K = 1).")
    return len(set(ks.values())) <= 1 and choices.get("gap") != 1, " ".join(notes)
