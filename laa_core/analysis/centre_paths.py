"""The geodesic from the cohort's centre to each cluster's medoid (issue 15, item 2).

The *centre* of the cohort is its medoid: the patient whose sum of elastic distances to all
the others is smallest (:func:`cohort_centre`), a real LAA, not an average shape. For each
cluster, the path shown is the elastic engine's own geodesic: the optimal deformation that
matching the centre's LAA onto the cluster's medoid computes
(:func:`laa_core.elastic.match`; ``path`` (T+1, n, 3) mm on the centre's connectivity, in the
medoid's frame). Its length is the elastic distance between the two.

Such a path is a pair result of the project's store: it is read from there when the pair has
a stored path under the clustering's distance key (either direction: the reverse path is
played backwards, so it starts at the end of the medoid's match, near the centre, and ends at
the medoid itself), else it is computed with the preset of that key and stored with the pair
(:meth:`~laa_core.cohort.store.Project.save_pair`), so each path is computed once per key.
A stored pair keeps its distance; only its missing path is added.
"""
from __future__ import annotations

import numpy as np

from laa_core.errors import Cancelled

from .clustering import medoids
from .errors import AnalysisError, MissingStepError


class CentrePathsCancelled(Cancelled):
    """Computing the centre-to-medoid paths was cancelled."""


#: What the GUI and reports say the centre is.
CENTRE_NOTE = ("The cohort's centre is its medoid: the patient with the smallest sum of elastic distances "
               "to all the others.")


def cohort_centre(D: np.ndarray, ids) -> str:
    """The medoid of the whole cohort: the ID whose row of ``D`` (n, n) has the smallest sum
    (ties: the first). ``ids``: the n patient IDs in ``D``'s order."""
    D = np.asarray(D, dtype=np.float64)
    ids = list(ids)
    if D.ndim != 2 or D.shape != (len(ids), len(ids)) or not len(ids):
        raise AnalysisError(f"the distance matrix {D.shape} does not match the {len(ids)} IDs")
    if not np.all(np.isfinite(D)):
        raise AnalysisError("the distance matrix has missing values: compute every pair first")
    return ids[medoids(D, np.zeros(len(ids), dtype=np.int64))[0]]


def cluster_medoids(result: dict, D: np.ndarray, method: str = "kmeans") -> dict[str, str]:
    """``{cluster: medoid ID}`` of the ``method``'s clusters ("kmeans": ``result["medoids"]``;
    "agglomerative": recomputed from its labels). ``D`` in the order of ``result["ids"]``."""
    if method == "kmeans":
        return {str(c): m for c, m in result["medoids"].items()}
    from .pipeline import use_method

    return {str(c): m for c, m in use_method(result, D, method)["medoids"].items()}


def _matrix(project, result, key):
    ids = list(result["ids"])
    all_ids, D, _ = project.distance_matrix(key)
    index = {p: i for i, p in enumerate(all_ids)}
    missing = [p for p in ids if p not in index]
    if missing:
        raise MissingStepError(f"patient {missing[0]} of the clustering has no LAA mesh any more; re-cluster")
    sel = [index[p] for p in ids]
    return ids, D[np.ix_(sel, sel)]


def preset_for_key(project, key: str, result: dict | None = None):
    """The engine preset whose results are stored under ``key``
    (:meth:`~laa_core.cohort.store.Project.preset_of_key`, with the clustering ``result``'s
    ``preset`` as a candidate). Raises :class:`AnalysisError` when none is (then nothing can be
    added under the key: its distances would not be comparable)."""
    preset = project.preset_of_key(key, ((result or {}).get("preset"),))
    if preset is None:
        raise AnalysisError(f"the distances of this clustering (key {key}) were made with a preset the project no "
                            "longer records, so nothing can be added under it; recompute the distances")
    return preset


def plan(project, result: dict, method: str = "kmeans", D=None) -> dict:
    """What :func:`centre_paths` would do: ``{"key", "centre", "clusters": {c: {"medoid",
    "distance", "stored": "forward" | "reverse" | None | "centre"}}, "to_compute": [c, ...]}``
    ("centre": the centre is that cluster's medoid; None: the path must be computed).
    ``D``: the clustering's matrix in the order of ``result["ids"]`` (default: from the store)."""
    key = result.get("key") or project.current_key()
    if not key:
        raise MissingStepError("the clustering names no distance key; compute the distances first")
    ids = list(result["ids"])
    if D is None:
        ids, D = _matrix(project, result, key)
    centre = cohort_centre(D, ids)
    index = {p: i for i, p in enumerate(ids)}
    with_path = {(r["source"], r["target"]) for r in project.pair_results(key, status="ok")
                 if r.get("path_file")}
    out = {}
    for c, m in sorted(cluster_medoids(result, D, method).items(), key=lambda kv: int(kv[0])):
        if m == centre:
            stored = "centre"
        elif (centre, m) in with_path:
            stored = "forward"
        elif (m, centre) in with_path:
            stored = "reverse"
        else:
            stored = None
        out[c] = {"medoid": m, "distance": float(D[index[centre], index[m]]), "stored": stored}
    return {"key": key, "centre": centre, "method": method, "clusters": out,
            "to_compute": [c for c, v in out.items() if v["stored"] is None]}


def centre_paths(project, result: dict, method: str = "kmeans", D=None, match_fn=None, progress=None,
                 cancel=None, **match_kw) -> dict:
    """The geodesic from the cohort's centre to each cluster medoid (see the module doc).

    ``project``: an open :class:`~laa_core.cohort.store.Project` (a missing path is stored in it
    unless it is read-only); ``result``: a clustering (:func:`laa_core.analysis.analyse`, with
    ``key``); ``method``: whose clusters ("kmeans" or "agglomerative"); ``match_fn(source, target,
    preset=, cancel=, **kw)``: the engine (default :func:`laa_core.elastic.match`).
    ``progress(fraction, message)``; ``cancel() -> True`` raises :class:`CentrePathsCancelled`.

    Returns :func:`plan`'s dict where each cluster also has ``path`` (T+1, n, 3) float mm from the
    centre to the medoid, ``faces`` (f, 3) and ``source`` ("stored", "stored, reversed",
    "computed" or "centre": a one-frame path, the centre is the medoid).
    """
    p = plan(project, result, method, D)
    key, centre = p["key"], p["centre"]
    todo = p["to_compute"]
    preset = preset_for_key(project, key, result) if todo else None
    if todo and match_fn is None:
        from laa_core.elastic import match as match_fn

    def check():
        if cancel is not None and cancel():
            raise CentrePathsCancelled("centre-to-medoid paths cancelled")

    rows = {(r["source"], r["target"]): r for r in project.pair_results(key, status="ok")} if todo else {}
    shas = project.mesh_shas("laa") if todo else {}
    done = 0
    for c, v in p["clusters"].items():
        check()
        m = v["medoid"]
        if v["stored"] == "centre":
            mesh = project.get_mesh(centre, "laa")
            v.update(path=mesh.verts[None].astype(float), faces=np.asarray(mesh.faces), source="centre")
            continue
        if v["stored"] is not None:
            fwd = v["stored"] == "forward"
            path, faces = project.load_path(centre, m, key) if fwd else project.load_path(m, centre, key)
            path = np.asarray(path, dtype=float)
            v.update(path=path if fwd else path[::-1].copy(), faces=np.asarray(faces),
                     source="stored" if fwd else "stored, reversed")
            continue
        if progress is not None:
            progress(done / len(todo), f"cluster {c}: matching the centre {centre} onto its medoid {m}")
        src, tgt = project.get_mesh(centre, "laa"), project.get_mesh(m, "laa")
        sub = None
        if progress is not None:
            def sub(f, msg="", _d=done):
                progress((_d + float(f)) / len(todo), f"cluster {c}: {msg}")
        res = match_fn(src, tgt, preset=preset, cancel=cancel, **({"progress": sub} if sub else {}), **match_kw)
        check()
        v.update(path=np.asarray(res.path, dtype=float), faces=np.asarray(res.faces), source="computed")
        if not getattr(project, "read_only", False):
            old = rows.get((centre, m))
            keep = res if old is None else {**{k: old[k] for k in ("distance", "energy", "varifold", "iterations",
                                                                    "seconds", "device", "converged", "params")},
                                            "path": res.path, "faces": res.faces}
            project.save_pair(centre, m, key, keep, mesh_shas=(shas[centre], shas[m]))
        done += 1
    if progress is not None:
        progress(1.0, "done")
    return p


def compute_in_project(project_dir, result: dict, method: str = "kmeans", D=None, progress=None,
                       cancel=None) -> dict:
    """:func:`centre_paths` on the project at ``project_dir`` with the project's matcher
    (:func:`laa_core.cohort.jobs.default_match_fn`), for a worker process (the engine's mesh
    decimation must not run in a GUI's thread). The paths go to the store; returns the small
    summary ``{"centre", "key", "computed": [cluster, ...]}``."""
    from laa_core.cohort import jobs
    from laa_core.cohort.store import Project

    with Project.open(project_dir) as pr:
        rec = centre_paths(pr, result, method=method, D=D, match_fn=jobs.default_match_fn(), progress=progress,
                           cancel=cancel)
    return {"centre": rec["centre"], "key": rec["key"],
            "computed": [c for c, v in rec["clusters"].items() if v["source"] == "computed"]}


__all__ = ["CENTRE_NOTE", "compute_in_project", "cohort_centre", "cluster_medoids", "preset_for_key", "plan", "centre_paths"]
