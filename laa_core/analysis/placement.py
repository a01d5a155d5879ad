"""Placing a new patient against a clustered cohort (the stored cohort model is not changed).

Steps: elastic distances from the new LAA to a set of *landmark* members
(each the mean of both matching directions, as in the cohort matrix), the
out-of-sample MDS position (:func:`laa_core.analysis.mds.place_point`), and
the nearest cluster with a confidence.

Confidence: a Gaussian soft assignment in the MDS space. With centroids c_k
(mean MDS position of cluster k's members) and the pooled within-cluster
variance per axis σ² = Σ_i ||x_i − c_{l(i)}||² / (n·m), the probability of
cluster k is ``exp(−||x − c_k||²/(2σ²)) / Σ_j exp(−||x − c_j||²/(2σ²))``
(equal priors). The assigned cluster is the nearest centroid (the K-means
rule), and its probability is the confidence.

Landmarks: all cohort members when there are at most ``max_landmarks``
(default 20), else the cluster medoids plus members chosen by farthest-point
sampling in the MDS space (deterministic, starting from the medoids) up to
``max_landmarks``. The medoids are always included, so the distance to each
medoid is always an elastic distance actually computed.
"""
from __future__ import annotations

import numpy as np

from laa_core.errors import Cancelled

from .errors import AnalysisError, MissingStepError
from .mds import place_point


def _cohort_arrays(result: dict):
    ids = list(result["mds"].keys())
    X = np.array([result["mds"][i] for i in ids], dtype=np.float64)
    labels = np.array([int(result["labels"][i]) for i in ids])
    return ids, X, labels


def assign(result: dict, x) -> dict:
    """Nearest cluster of the MDS position ``x`` (m,) with a confidence (see module doc).

    ``result``: an :func:`analyse` dict. Returns ``{cluster, confidence,
    probabilities {cluster: p}, centroid_distances {cluster: d}}`` (MDS units).
    """
    ids, X, labels = _cohort_arrays(result)
    x = np.asarray(x, dtype=np.float64)
    clusters = sorted(set(labels.tolist()))
    C = np.array([X[labels == c].mean(axis=0) for c in clusters])
    resid = X - C[np.searchsorted(clusters, labels)]
    sigma2 = max(float(np.sum(resid ** 2)) / (X.shape[0] * X.shape[1]), 1e-12)
    d2 = np.sum((C - x[None, :]) ** 2, axis=1)
    logits = -(d2 - d2.min()) / (2 * sigma2)
    p = np.exp(logits)
    p /= p.sum()
    best = int(np.argmin(d2))
    return {
        "cluster": int(clusters[best]),
        "confidence": float(p[best]),
        "probabilities": {str(c): float(v) for c, v in zip(clusters, p)},
        "centroid_distances": {str(c): float(np.sqrt(v)) for c, v in zip(clusters, d2)},
    }


def choose_landmarks(result: dict, max_landmarks: int | None = 20) -> list[str]:
    """Landmark IDs: all members if n <= max_landmarks (or it is None), else medoids +
    farthest-point samples in the MDS space (see module doc). Order: medoids first."""
    ids, X, _ = _cohort_arrays(result)
    med = [result["medoids"][c] for c in sorted(result["medoids"], key=int)]
    if max_landmarks is None or len(ids) <= max_landmarks:
        return med + [i for i in ids if i not in med]
    chosen = [ids.index(i) for i in med]
    dmin = np.min(np.linalg.norm(X[:, None, :] - X[chosen][None, :, :], axis=2), axis=1)
    while len(chosen) < max_landmarks:
        j = int(np.argmax(dmin))
        chosen.append(j)
        dmin = np.minimum(dmin, np.linalg.norm(X - X[j], axis=1))
    return [ids[j] for j in chosen]


def place_distances(result: dict, distances: dict) -> dict:
    """Place a new patient from its elastic distances ``{member id: distance}`` to landmarks.

    Returns ``{position [x, y], placement_stress, cluster, confidence,
    probabilities, centroid_distances, distances, medoid_distances {cluster: d}}``.
    Every medoid must be among the landmarks.
    """
    if "mds" not in result or "labels" not in result:
        raise MissingStepError("the cohort has no clustering; run `laa-studio cluster DIR` first")
    ids, X, _ = _cohort_arrays(result)
    unknown = [i for i in distances if i not in ids]
    if unknown:
        raise AnalysisError(f"distances to patients not in the clustered cohort: {unknown[:3]}")
    if len(distances) < 1:
        raise AnalysisError("placing a patient needs at least one distance to a cohort member")
    lm = [i for i in ids if i in distances]
    d = np.array([float(distances[i]) for i in lm])
    x, stress = place_point(X[[ids.index(i) for i in lm]], d)
    out = {"position": [float(v) for v in x], "placement_stress": stress}
    out.update(assign(result, x))
    out["distances"] = {i: float(distances[i]) for i in lm}
    missing = [c for c, mid in result["medoids"].items() if mid not in distances]
    if missing:
        raise AnalysisError(f"the distances must include every cluster medoid (missing clusters {missing})")
    out["medoid_distances"] = {c: float(distances[mid]) for c, mid in result["medoids"].items()}
    return out


def place(project, mesh, preset: str | None = None, key: str | None = None,
          max_landmarks: int | None = 20, match_fn=None, progress=None, cancel=None, **match_kw) -> dict:
    """Place a new LAA ``mesh`` (TriMesh, mm) against the project's latest clustering.

    Runs ``laa_core.elastic.match`` in both directions against each landmark
    member's stored LAA (see module doc) and averages. ``preset``: the elastic
    preset (default: the preset of the clustering's distance key,
    :func:`laa_core.analysis.centre_paths.preset_for_key`; for a clustering without a key, its
    ``preset``, else the project setting ``preset``, else "laa"). ``match_fn(source, target, preset=..., **kw)``
    replaces the elastic engine (tests). ``progress(fraction, message)``.
    The project is only read. Returns :func:`place_distances`'s dict plus
    ``landmarks``, ``preset`` and ``run_id`` of the clustering used.
    """
    result = project.latest_clustering()
    if not result:
        raise MissingStepError(f"the project at {getattr(project, 'root', project)} has no clustering; "
                               "run `laa-studio cluster DIR` first")
    if preset is None and (key or result.get("key")):   # the preset of the clustering's distances
        from .centre_paths import preset_for_key

        preset = preset_for_key(project, key or result.get("key"), result)
    elif preset is None:                # a clustering that names no key (older runs)
        preset = result.get("preset") or project.get_setting("preset", "laa") or "laa"
    if match_fn is None:
        from laa_core.elastic import match as match_fn
    landmarks = choose_landmarks(result, max_landmarks)
    distances = {}
    for j, pid in enumerate(landmarks):
        if cancel is not None and cancel():
            raise Cancelled("placement cancelled")
        other = project.get_mesh(pid, "laa")
        if other is None:
            raise MissingStepError(f"patient {pid} of the clustered cohort has no LAA mesh any more; "
                                   "re-run `laa-studio cluster DIR`")
        if progress is not None:
            progress(j / len(landmarks), f"matching against {pid}")
        a = match_fn(mesh, other, preset=preset, **match_kw)
        b = match_fn(other, mesh, preset=preset, **match_kw)
        distances[pid] = 0.5 * (float(a.distance) + float(b.distance))
    if progress is not None:
        progress(1.0, "placed")
    out = place_distances(result, distances)
    out["landmarks"] = landmarks
    out["preset"] = preset
    out["run_id"] = result.get("run_id")
    return out


def place_in_project(project_dir, pid: str, progress=None, cancel=None) -> dict:
    """:func:`place` of patient ``pid``'s stored LAA in the project at ``project_dir`` with the
    project's matcher (:func:`laa_core.cohort.jobs.default_match_fn`), for a worker process (the
    engine must not run in a thread beside a GUI: pymeshlab and torch there corrupted the heap)."""
    from laa_core.cohort import jobs
    from laa_core.cohort.store import Project

    with Project.open(project_dir) as pr:
        mesh = pr.get_mesh(pid, "laa")
        if mesh is None:
            raise MissingStepError(f"patient {pid} has no LAA mesh; import or clip one first")
        return place(pr, mesh, match_fn=jobs.default_match_fn(), progress=progress, cancel=cancel)
