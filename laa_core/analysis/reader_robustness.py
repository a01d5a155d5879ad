"""Robustness of the clustering to the reader's ostium plane (issue 15, item 3).

Experts place the LAA ostium about 2.5 mm apart and tilt it by up to ~10° (CLINICAL.md).
For each patient that has an atrium surface and an ostium plane in the store, the LAA is
re-clipped from the stored atrium with the plane perturbed:

- shifted by ``+shift`` and ``-shift`` mm along its normal (``+`` = deeper into the LAA,
  a smaller LAA);
- tilted by ``+tilt`` and ``-tilt`` degrees about each of the plane's two in-plane axes
  ``u`` and ``v`` (:meth:`laa_core.surface.Plane.basis`), pivoting on the plane's origin.

That is six perturbations per patient (one "none" re-clip when shift and tilt are both 0).
Each perturbed LAA is matched with the elastic engine (``laa_core.elastic.match``, both
directions averaged, as the cohort matrix) against every *other* clustered patient's stored
LAA, placed in the saved clustering out of sample (:func:`laa_core.analysis.mds.place_point`
and the nearest-centroid rule of :func:`laa_core.analysis.placement.assign`) and its cluster
compared with the patient's saved cluster. The unperturbed patient is placed the same way from
its stored distances (``baseline_cluster``): a patient whose baseline already differs from its
saved label is flagged (``baseline_agrees`` False) — its changes are not the plane's doing alone.

Every re-clip is re-meshed at the stored LAA's resolution (:func:`reclip_edge_mm`). The volume
change is that of the perturbed re-clip against a re-clip with the unperturbed stored plane (same
remeshing), in mL and %.

Results are kept in the store (feature tables, see ``FEATURE_SCHEMAS`` in
:mod:`laa_core.cohort.store`): :func:`save` / :func:`latest`.
"""
from __future__ import annotations

import json
from datetime import datetime, timezone

import numpy as np

from laa_core.errors import Cancelled

from .errors import AnalysisError, MissingStepError
from .mds import place_point
from .placement import assign

#: The readers' agreement on the subjective morphology class (Cohen's κ; Taina 2014, Wu 2019).
READER_KAPPA = (0.24, 0.37)

DEFAULT_SHIFT_MM = 2.5
DEFAULT_TILT_DEG = 10.0


class RobustnessCancelled(Cancelled):
    """The reader-robustness study was cancelled."""


# ---------------------------------------------------------------- schema (feature tables)
SCHEMA_NAME = "reader_robustness"
SCHEMA_MIGRATIONS = [
    """
    CREATE TABLE reader_robustness (
        id INTEGER PRIMARY KEY,
        created TEXT NOT NULL,
        clustering_run INTEGER,
        preset TEXT,
        shift_mm REAL NOT NULL,
        tilt_deg REAL NOT NULL,
        keep_fraction REAL,
        data TEXT NOT NULL
    )
    """,
]


def _has_table(project) -> bool:
    return bool(project._q("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'reader_robustness'"))


def save(project, result: dict) -> int:
    """Store a study (the dict of :func:`run`); returns its row id."""
    with project._tx() as c:
        cur = c.execute(
            "INSERT INTO reader_robustness (created, clustering_run, preset, shift_mm, tilt_deg, keep_fraction, data) "
            "VALUES (?, ?, ?, ?, ?, ?, ?)",
            (datetime.now(timezone.utc).isoformat(timespec="seconds"), result.get("clustering_run"),
             result.get("preset"), float(result["shift_mm"]), float(result["tilt_deg"]),
             result["summary"].get("keep_fraction"), json.dumps(result)))
        return int(cur.lastrowid)


def latest(project, clustering_run: int | None = None) -> dict | None:
    """The latest stored study (of ``clustering_run`` when given), or None."""
    if not _has_table(project):
        return None
    sql, args = "SELECT id, created, data FROM reader_robustness", ()
    if clustering_run is not None:
        sql, args = sql + " WHERE clustering_run = ?", (int(clustering_run),)
    rows = project._q(sql + " ORDER BY id DESC LIMIT 1", args)
    if not rows:
        return None
    return {**json.loads(rows[0]["data"]), "id": rows[0]["id"], "created": rows[0]["created"]}


# ---------------------------------------------------------------- perturbations
def _rotate(n: np.ndarray, axis: np.ndarray, deg: float) -> np.ndarray:
    """Rotate ``n`` about the unit ``axis`` (perpendicular to n) by ``deg`` degrees (Rodrigues)."""
    t = np.radians(deg)
    return n * np.cos(t) + np.cross(axis, n) * np.sin(t) + axis * (axis @ n) * (1 - np.cos(t))


def perturbations(shift_mm: float, tilt_deg: float) -> list[dict]:
    """The perturbations studied: ``[{"name", "shift_mm", "tilt_deg", "axis"}]`` (see module doc)."""
    if not (np.isfinite(shift_mm) and 0 <= shift_mm <= 20):
        raise AnalysisError(f"the shift must be between 0 and 20 mm, got {shift_mm}")
    if not (np.isfinite(tilt_deg) and 0 <= tilt_deg <= 45):
        raise AnalysisError(f"the tilt must be between 0 and 45 degrees, got {tilt_deg}")
    out = []
    if shift_mm > 0:
        out += [{"name": f"shift {s:+g} mm", "shift_mm": s, "tilt_deg": 0.0, "axis": None}
                for s in (shift_mm, -shift_mm)]
    if tilt_deg > 0:
        out += [{"name": f"tilt {t:+g} deg about {ax}", "shift_mm": 0.0, "tilt_deg": t, "axis": ax}
                for ax in ("u", "v") for t in (tilt_deg, -tilt_deg)]
    if not out:
        out = [{"name": "none", "shift_mm": 0.0, "tilt_deg": 0.0, "axis": None}]
    return out


def perturbed_plane(plane, pert: dict):
    """The :class:`~laa_core.surface.Plane` ``plane`` moved by one of :func:`perturbations`."""
    from laa_core.surface import Plane

    origin = plane.origin + float(pert["shift_mm"]) * plane.normal
    normal = plane.normal
    if pert["axis"] is not None and pert["tilt_deg"]:
        u, v = plane.basis()
        normal = _rotate(plane.normal, u if pert["axis"] == "u" else v, float(pert["tilt_deg"]))
    return Plane(origin, normal, source="perturbed")


# ---------------------------------------------------------------- the study
def mean_edge_mm(mesh) -> float:
    """Mean length (mm) of the unique edges of a triangle mesh (``verts`` (n, 3) mm, ``faces`` (m, 3))."""
    f = np.asarray(mesh.faces)
    e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    v = np.asarray(mesh.verts, dtype=np.float64)
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def reclip_edge_mm(stored_laa) -> float:
    """The re-meshing edge (mm) for re-clips of a stored LAA: its clip's target when the mesh still
    carries it (``meta["target_edge_mm"]``), else its own mean edge length (the store keeps no mesh
    metadata; the re-mesher lands within ~3 % of its target), so re-clips match the stored resolution."""
    edge = (stored_laa.meta or {}).get("target_edge_mm")
    return float(edge) if edge else mean_edge_mm(stored_laa)


def _members(result: dict):
    ids = list(result["mds"].keys())
    X = np.array([result["mds"][i] for i in ids], dtype=np.float64)
    return ids, X


def _place(result, ids, X, pid, distances: dict) -> int:
    others = [j for j, q in enumerate(ids) if q != pid and q in distances]
    d = np.array([distances[ids[j]] for j in others], dtype=np.float64)
    x, _ = place_point(X[others], d)
    return int(assign(result, x)["cluster"])


def check_ready(project) -> tuple[dict, list[str]]:
    """The saved clustering and the clustered patients that have an atrium and a plane.

    Raises :class:`MissingStepError` (one line) without a saved clustering or when no clustered
    patient has an atrium surface and an ostium plane.
    """
    result = project.latest_clustering()
    if not result or "mds" not in result or "labels" not in result:
        raise MissingStepError(f"the project at {getattr(project, 'root', project)} has no saved clustering; "
                               "cluster the cohort first (`laa-studio cluster DIR`)")
    ids, _ = _members(result)
    ready = [pid for pid in ids
             if project.get_plane(pid) is not None and project.get_patient(pid).state.get("atrium")]
    if not ready:
        raise MissingStepError("no clustered patient has an atrium surface and an ostium plane in the project "
                               "(LAA meshes imported alone cannot be re-clipped); import atria or CTs first")
    return result, ready


def run(project, shift_mm: float = DEFAULT_SHIFT_MM, tilt_deg: float = DEFAULT_TILT_DEG,
        preset: str | None = None, patients=None, match_fn=None, progress=None, cancel=None,
        store: bool = True, **match_kw) -> dict:
    """Re-clip every ready patient's LAA with perturbed planes and place it in the saved clustering.

    ``project``: an open :class:`~laa_core.cohort.store.Project`. ``preset``: the elastic preset
    (default: the clustering's ``preset``, else the project's, else "laa"); distances of another
    preset than the clustering's are not comparable and raise :class:`AnalysisError`.
    ``patients``: restrict to these IDs (default: every clustered patient with atrium and plane).
    ``match_fn(source, target, preset=..., **kw)`` replaces the elastic engine (tests).
    ``progress(fraction, message)``; ``cancel() -> True`` raises :class:`RobustnessCancelled`.
    ``store``: save the result in the project (:func:`save`; skipped on a read-only project).

    Returns ``{"shift_mm", "tilt_deg", "preset", "clustering_run", "perturbations": [names],
    "patients": {pid: {...}}, "summary": {...}}``; per patient: ``cluster`` (saved),
    ``baseline_cluster``, ``baseline_agrees``, ``volume_ml`` (unperturbed re-clip),
    ``n_perturbations``, ``n_changed``, ``n_failed``, ``max_abs_volume_change_ml`` / ``_pct`` and
    ``perturbed``: ``[{name, cluster, changed, volume_ml, volume_change_ml, volume_change_pct}
    | {name, error}]``. ``summary``: ``keep_fraction`` (perturbed re-clips that keep the saved
    cluster, over those that could be clipped), ``n_reclips``, ``n_kept``, ``n_failed``,
    ``patients_changed``, ``baseline_disagreements``, ``mean_abs_volume_change_pct``,
    ``reader_kappa``.
    """
    from laa_core.surface import Plane, clip_laa, measure_laa
    from laa_core.surface.errors import SurfaceError

    result, ready = check_ready(project)
    if patients is not None:
        unknown = [p for p in patients if p not in ready]
        if unknown:
            raise MissingStepError(f"{len(unknown)} of the given patients are not clustered or have no atrium "
                                   "and ostium plane")
        ready = list(patients)
    clustered_preset = result.get("preset")
    if preset is None:
        preset = clustered_preset or project.get_setting("preset", "laa") or "laa"
    elif clustered_preset and preset != clustered_preset and match_fn is None:
        raise AnalysisError(f"the saved clustering was made with the preset {clustered_preset!r}; distances of "
                            f"preset {preset!r} are not comparable with it (re-cluster with that preset first)")
    if match_fn is None:
        from laa_core.elastic import match as match_fn
    perts = perturbations(shift_mm, tilt_deg)
    ids, X = _members(result)
    key = result.get("key")
    ids_d, D, _ = project.distance_matrix(key) if key else (ids, None, None)
    stored_d = {p: i for i, p in enumerate(ids_d)}
    meshes = {}

    def other_mesh(pid):
        if pid not in meshes:
            m = project.get_mesh(pid, "laa")
            if m is None:
                raise MissingStepError("a patient of the saved clustering has no LAA mesh any more; re-cluster")
            meshes[pid] = m
        return meshes[pid]

    total = len(ready) * len(perts) * (len(ids) - 1)
    done = 0

    def tick(msg):
        if cancel is not None and cancel():
            raise RobustnessCancelled("reader robustness study cancelled")
        if progress is not None:
            progress(done / max(total, 1), msg)

    per = {}
    for a, pid in enumerate(ready):
        tick(f"patient {a + 1}/{len(ready)}: re-clipping")
        pl = project.get_plane(pid)
        plane = Plane(pl["origin"], pl["normal"], pl.get("source", "auto"))
        atrium = project.get_mesh(pid, "atrium")
        stored_laa = other_mesh(pid)
        edge = reclip_edge_mm(stored_laa)
        base = clip_laa(atrium, plane, target_edge_mm=edge)
        v0 = float(measure_laa(base, plane)["volume_ml"])
        saved = int(result["labels"][pid])
        baseline = None
        if D is not None and pid in stored_d:
            row = {q: float(D[stored_d[pid], stored_d[q]]) for q in ids if q != pid and q in stored_d}
            if all(np.isfinite(v) for v in row.values()) and row:
                baseline = _place(result, ids, X, pid, row)
        rows = []
        for b, pert in enumerate(perts):
            tick(f"patient {a + 1}/{len(ready)}: {pert['name']}")
            p2 = perturbed_plane(plane, pert)
            try:
                laa = clip_laa(atrium, p2, target_edge_mm=edge)
                v = float(measure_laa(laa, p2)["volume_ml"])
            except (SurfaceError, ValueError) as exc:
                rows.append({"name": pert["name"], "error": str(exc)})
                done += len(ids) - 1
                continue
            dist = {}
            for q in ids:
                if q == pid:
                    continue
                tick(f"patient {a + 1}/{len(ready)}: {pert['name']}, matching {done + 1}/{total}")
                other = other_mesh(q)
                d1 = match_fn(laa, other, preset=preset, cancel=cancel, **match_kw)
                d2 = match_fn(other, laa, preset=preset, cancel=cancel, **match_kw)
                dist[q] = 0.5 * (float(d1.distance) + float(d2.distance))
                done += 1
            c = _place(result, ids, X, pid, dist)
            rows.append({"name": pert["name"], "cluster": c, "changed": c != saved, "volume_ml": v,
                         "volume_change_ml": v - v0, "volume_change_pct": 100.0 * (v - v0) / v0 if v0 else None})
        ok = [r for r in rows if "error" not in r]
        per[pid] = {
            "cluster": saved, "baseline_cluster": baseline,
            "baseline_agrees": None if baseline is None else baseline == saved,
            "volume_ml": v0, "n_perturbations": len(perts), "n_changed": sum(r["changed"] for r in ok),
            "n_failed": len(rows) - len(ok),
            "max_abs_volume_change_ml": max((abs(r["volume_change_ml"]) for r in ok), default=None),
            "max_abs_volume_change_pct": max((abs(r["volume_change_pct"]) for r in ok
                                              if r["volume_change_pct"] is not None), default=None),
            "perturbed": rows,
        }
    ok_all = [r for p in per.values() for r in p["perturbed"] if "error" not in r]
    n_kept = sum(not r["changed"] for r in ok_all)
    pct = [abs(r["volume_change_pct"]) for r in ok_all if r["volume_change_pct"] is not None]
    summary = {
        "n_patients": len(per), "n_reclips": len(ok_all), "n_kept": n_kept,
        "n_failed": sum(p["n_failed"] for p in per.values()),
        "keep_fraction": n_kept / len(ok_all) if ok_all else None,
        "patients_changed": sum(p["n_changed"] > 0 for p in per.values()),
        "baseline_disagreements": sum(p["baseline_agrees"] is False for p in per.values()),
        "mean_abs_volume_change_pct": float(np.mean(pct)) if pct else None,
        "reader_kappa": list(READER_KAPPA),
    }
    if progress is not None:
        progress(1.0, "done")
    out = {"shift_mm": float(shift_mm), "tilt_deg": float(tilt_deg), "preset": preset if isinstance(preset, str)
           else str(preset), "clustering_run": result.get("run_id"), "perturbations": [p["name"] for p in perts],
           "patients": per, "summary": summary}
    if store and not getattr(project, "read_only", False):
        out["id"] = save(project, out)
    return out


def summary_sentence(res: dict) -> str:
    """One sentence for a clinician: how often a reader's plane changes the cluster."""
    s = res["summary"]
    if s["keep_fraction"] is None:
        return "No perturbed re-clip could be made."
    return (f"With the ostium plane moved by ±{res['shift_mm']:g} mm and tilted by ±{res['tilt_deg']:g}° "
            f"(the spread between expert readers), {100 * s['keep_fraction']:.0f}% of {s['n_reclips']} re-clipped "
            f"LAAs of {s['n_patients']} patients stayed in their cluster ({s['patients_changed']} patients changed "
            f"at least once); readers agree on the subjective morphology class with κ "
            f"{READER_KAPPA[0]:.2f}–{READER_KAPPA[1]:.2f}.")


def report_lines(project, result: dict) -> list[str]:
    """Sentences for the cohort report about the stored study of this clustering run ([] when none).

    Only a study made on ``result``'s own saved run counts (a clustering on screen has none).
    """
    run_id = result.get("run_id")
    if run_id is None:
        return []
    res = latest(project, clustering_run=run_id)
    if not res:
        return []
    lines = [summary_sentence(res)]
    changed = [pid for pid, p in res["patients"].items() if p["n_changed"]]
    if changed:
        lines.append("Patients whose cluster depends on the plane: " + ", ".join(
            f"{pid} ({res['patients'][pid]['n_changed']} of {res['patients'][pid]['n_perturbations']})"
            for pid in changed) + ".")
    s = res["summary"]
    if s["mean_abs_volume_change_pct"] is not None:
        lines.append(f"The LAA volume changed by {s['mean_abs_volume_change_pct']:.1f}% on average (absolute) "
                     "under these perturbations.")
    lines.append("The kept fraction is not a κ: it measures how much the plane (one reader's choice) moves "
                 "the objective classification, where κ measures agreement between readers' subjective ones.")
    return lines
