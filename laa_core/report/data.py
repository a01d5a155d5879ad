"""Gather what a report shows from a project (read only), with clear missing-step errors."""
from __future__ import annotations

import numpy as np

from .common import ReportError


def _project_dir(project) -> str:
    return str(getattr(project, "root", "DIR"))


def _steps(project, *steps: str, prefix: str = "run ") -> str:
    """'run `laa-studio distances DIR` first, then `laa-studio cluster DIR`'; on a project opened
    read-only (those commands would be refused there) it says to copy the project first."""
    d = _project_dir(project)
    if getattr(project, "read_only", False):
        return ("the project is read-only here: copy it to a writable folder first, then " + prefix
                + ", then ".join(f"`laa-studio {c} COPY`" for c in steps) + " on the copy")
    cmds = [f"`laa-studio {c} {d}`" for c in steps]
    return prefix + cmds[0] + " first" + "".join(f", then {c}" for c in cmds[1:])


def require_clustering(project, what: str = "a cohort report") -> dict:
    """The latest clustering of ``project`` or a ReportError naming the step to run (``what``
    needs it: the patient report says so, it was told that 'a cohort report' needs 3 patients)."""
    result = project.latest_clustering()
    if result:
        return result
    d = _project_dir(project)
    ids = project.laa_ids() if hasattr(project, "laa_ids") else []
    if len(ids) < 3:
        raise ReportError(f"the project at {d} has {len(ids)} patient{'s' if len(ids) != 1 else ''} with an LAA "
                          f"mesh; {what} needs a clustered cohort of at least 3: import or clip more LAAs first")
    key = project.current_key() if hasattr(project, "current_key") else None
    if key is None:
        raise ReportError(f"the project at {d} has no distances or clustering; "
                          + _steps(project, "distances", "cluster"))
    ids, D, _ = project.distance_matrix(key)
    if not np.all(np.isfinite(D)):
        n_missing = int(np.sum(~np.isfinite(D[np.triu_indices(len(ids), 1)])))
        raise ReportError(f"the project at {d} lacks {n_missing} pairwise distances; "
                          + _steps(project, "distances", "cluster"))
    raise ReportError(f"the project at {d} has distances but no clustering; " + _steps(project, "cluster"))


def cohort_matrix(project, result: dict) -> np.ndarray:
    """The elastic matrix (n, n) of the clustered patients, in the order of ``result['ids']``."""
    d = _project_dir(project)
    key = result.get("key") or project.current_key()
    if key is None:
        raise ReportError(f"the clustering of {d} does not say which distances it used; "
                          + _steps(project, "cluster", prefix="re-run "))
    ids, D, _ = project.distance_matrix(key)
    order = result.get("ids") or list(result["labels"])
    missing = [i for i in order if i not in ids]
    if missing:
        raise ReportError(f"patients {', '.join(missing[:3])} of the latest clustering are no longer in the "
                          "project (or lost their LAA); " + _steps(project, "cluster", prefix="re-run "))
    idx = [ids.index(i) for i in order]
    Dc = D[np.ix_(idx, idx)]
    if not np.all(np.isfinite(Dc)):
        raise ReportError("distances of the clustered patients are missing (meshes changed?); "
                          + _steps(project, "distances", "cluster"))
    return Dc


def matching_params(project, result: dict) -> dict:
    """The elastic parameters of the stored pair results the clustering used (first ok pair)."""
    key = result.get("key") or project.current_key()
    if key is None or not hasattr(project, "pair_results"):
        return {}
    rows = project.pair_results(key, status="ok")
    return dict(rows[0]["params"]) if rows else {}


def export_date(date=None) -> str:
    """The export date printed on a report: ``date`` if given, else today (UTC, YYYY-MM-DD)."""
    if date is not None:
        return str(date)
    from datetime import datetime, timezone

    return datetime.now(timezone.utc).date().isoformat()


def project_name(project) -> str:
    name = project.get_setting("project_name", None) if hasattr(project, "get_setting") else None
    if name:
        return str(name)
    root = getattr(project, "root", None)
    return root.name if root is not None and hasattr(root, "name") else "LAA Studio project"


def provenance(project, pid: str) -> dict:
    """Where the patient's LAA came from, in words: ``{"mask": ..., "plane": ...}``.

    Mask: a corrected mask stored (``user``) means it was edited by hand; only the network's
    (``model``) means the CNN segmentation was used as it came; neither: the mesh was imported.
    Plane: ``source`` "user" = placed or moved by hand, "auto" = the automatic proposal; a
    plane record may carry more detail (``edited``, ``status``), which is added.
    """
    if project.get_mask(pid, "user") is not None:
        mask = "CNN segmentation, edited by hand"
    elif project.get_mask(pid, "model") is not None:
        mask = "CNN segmentation, not edited"
    else:
        mask = "no segmentation stored (the LAA mesh was imported)"
    plane = project.get_plane(pid)
    if plane is None:
        text = "no plane stored (the LAA was imported already clipped)"
    else:
        text = ("placed or moved by hand" if plane.get("source") == "user"
                else "proposed automatically, not edited")
        for key in ("status", "edited"):
            if plane.get(key) not in (None, "", False):
                text += f" ({key}: {plane[key]})"
        if plane.get("updated"):
            text += f", saved {str(plane['updated'])[:10]}"
    return {"mask": mask, "plane": text}


def _misfit(row) -> float:
    """How far a poor fit is past the poor-fit thresholds (the larger ratio; inf without an endpoint)."""
    import math

    from laa_core.elastic.result import POOR_FIT_MEAN, POOR_FIT_RESIDUAL

    params = row.get("params") or {}
    mean, diam, res = (params.get("fit") or {}).get("mean_mm"), params.get("target_diameter_mm"), row.get("varifold")
    if mean is not None and not math.isfinite(float(mean)):
        return math.inf
    ratios = [float(mean) / (POOR_FIT_MEAN * float(diam)) if mean is not None and diam else 0.0,
              float(res) / POOR_FIT_RESIDUAL if res is not None and math.isfinite(float(res)) else 0.0]
    return max(ratios)


def fit_quality(project, result: dict) -> dict:
    """The distances a clustering used: preset name, key, pair counts and the poor-fit pairs.

    ``{"preset", "key", "n_ok", "n_failed", "poor": [(source, target, why)]}``, worst fit first; ``poor`` uses
    :func:`laa_core.elastic.result.poor_fit` on every stored ok pair of the key (pairs without
    a fit record count as fitted).
    """
    from laa_core.elastic.result import poor_fit

    key = result.get("key") or (project.current_key() if hasattr(project, "current_key") else None)
    out = {"preset": None, "key": key, "n_ok": 0, "n_failed": 0, "poor": []}
    if key is None or not hasattr(project, "pair_results"):
        return out
    rows = project.pair_results(key)
    severity = []
    ids = set(result.get("ids") or result.get("labels") or ())
    for r in rows:
        if ids and (r["source"] not in ids or r["target"] not in ids):
            continue
        if r["status"] != "ok":
            out["n_failed"] += 1
            continue
        out["n_ok"] += 1
        why = poor_fit(r)
        if why:
            out["poor"].append((r["source"], r["target"], why))
            severity.append(_misfit(r))
        if out["preset"] is None:
            p = (r.get("params") or {}).get("preset")
            out["preset"] = p.get("name") if isinstance(p, dict) else p
    out["poor"] = [row for _, row in sorted(zip(severity, out["poor"]), key=lambda t: -t[0])]   # worst first
    if out["preset"] is None:
        p = result.get("preset") or (project.get_setting("preset") if hasattr(project, "get_setting") else None)
        out["preset"] = p.get("name") if isinstance(p, dict) else p
    return out


def most_pairs_poor(fq: dict) -> str | None:
    """The warning's head when more than half of the clustered pairs fit poorly (``fq``:
    :func:`fit_quality`), else None."""
    if fq["n_ok"] and 2 * len(fq["poor"]) > fq["n_ok"]:
        return f"Most distances are unreliable: {len(fq['poor'])} of {fq['n_ok']} directed pairs fit poorly"
    return None


def k_forced_note(result: dict) -> str | None:
    """The sentence when no rule chose K (the only K a clustering allows), else None."""
    from laa_core.analysis.choose_k import NO_RULE, k_method_of

    method, note = k_method_of(result)
    if method != NO_RULE:
        return None
    return (f"K = {result['k']} was chosen by no rule: it is the only K a clustering allows here"
            f" ({note + '; ' if note else ''}at least 2 clusters, fewer than the patients).")


def cohort_warnings(project, result: dict, stab: dict | None = None) -> list[str]:
    """What a reader of a clustering must be told, in plain sentences, as the cohort report's
    page 1 tells it: most distances unreliable, poor fits, the reliability warnings (small
    cohort, low silhouette, the rules disagree, unstable clusters) and a K no rule chose.
    The GUI's Cohort view shows the same list."""
    from laa_core.analysis.stability import reliability

    fq = fit_quality(project, result)
    out = []
    head = most_pairs_poor(fq)
    if head:
        out.append(head + " (the deformed source did not reach the target). The clusters rest on these "
                   "distances: check the meshes and the elastic preset first.")
    elif fq["poor"]:
        shown = ", ".join(f"{a} → {b}" for a, b, _ in fq["poor"][:3]) + (" …" if len(fq["poor"]) > 3 else "")
        out.append(f"{len(fq['poor'])} of {fq['n_ok']} directed pairs fit poorly (less reliable distances), "
                   f"worst first: {shown}.")
    if fq["n_failed"]:
        out.append(f"{fq['n_failed']} pair{'s' if fq['n_failed'] != 1 else ''} failed to match.")
    out += reliability(result, stab or result.get("stability"))["warnings"]
    forced = k_forced_note(result)
    if forced:
        out.append(forced)
    return out
