"""The reference library: the four conventional morphologies, placed against a cohort.

A *reference*, not a diagnosis: the conventional categories (chicken wing,
windsock, cactus, cauliflower) are drawn by LAA Studio's synthetic generator
(:mod:`laa_core.synthetic`, several shapes per family, its own seed so the
shapes are not those of the demo cohort). On request the elastic distances
from every reference shape to every clustered patient are computed (both
matching directions, averaged, as the cohort matrix) and stored in the
project (setting ``references:<distance key>``). Then:

* each reference shape gets an out-of-sample MDS position on the map
  (:func:`laa_core.analysis.mds.place_point`);
* each patient says which family it lies nearest: the family of its nearest
  reference shape, with that elastic distance;
* each cluster says which family its members lie nearest on average: the
  family with the smallest mean (over the members) of the distance to that
  family's nearest shape, with that mean.
"""
from __future__ import annotations

import numpy as np

from laa_core.errors import Cancelled

from .errors import AnalysisError, MissingStepError
from .mds import place_point

#: Seed of the reference shapes (not the demo cohort's), shapes per family, vertices per shape.
REF_SEED = 9151
REF_PER_FAMILY = 2
REF_VERTS = 1000
NOTE = ("Nearest conventional morphology: a reference drawn from LAA Studio's synthetic shapes of the "
        "four categories, not a diagnosis.")


def setting_key(distance_key: str) -> str:
    return f"references:{distance_key}"


def reference_meshes(n_per_family: int = REF_PER_FAMILY, seed: int = REF_SEED, n_verts: int = REF_VERTS):
    """``[(ref_id, family, TriMesh)]``: ``n_per_family`` synthetic shapes of each family."""
    from laa_core.synthetic import make_cohort

    return [(f"ref_{pid}", fam, mesh) for pid, fam, mesh in make_cohort(n_per_family, seed=seed, n_verts=n_verts)]


def reference_distances(meshes: dict, refs, match_fn, preset: str, progress=None, cancel=None, **kw) -> dict:
    """Elastic distances ``{ref_id: {patient id: d}}`` (mean of both directions) from each
    reference ``(ref_id, family, mesh)`` to each patient mesh of ``meshes`` {id: TriMesh}."""
    out: dict = {}
    total = max(len(refs) * len(meshes), 1)
    done = 0
    for ref_id, _fam, ref in refs:
        row = {}
        for pid, mesh in meshes.items():
            if cancel is not None and cancel():
                raise Cancelled("reference distances cancelled")
            if progress is not None:
                progress(done / total, f"{ref_id} vs {pid}")
            a = match_fn(ref, mesh, preset=preset, **kw)
            b = match_fn(mesh, ref, preset=preset, **kw)
            row[pid] = 0.5 * (float(a.distance) + float(b.distance))
            done += 1
        out[ref_id] = row
    if progress is not None:
        progress(1.0, "references placed")
    return out


def compute_references(project, match_fn=None, n_per_family: int = REF_PER_FAMILY, progress=None,
                       cancel=None, result: dict | None = None, refs=None, **kw) -> dict:
    """Compute and store the reference distances for the patients of ``result`` (default the
    project's latest clustering); they are kept per distance key, so any clustering of the
    same distances uses them. ``refs``: the reference shapes (default :func:`reference_meshes`;
    a GUI builds them on its main thread, since the generator uses VTK).

    Returns the stored record ``{"families": {ref_id: family}, "distances": {...},
    "n_per_family", "seed"}``. ``match_fn`` defaults to the elastic engine.
    """
    result = result or project.latest_clustering()
    if not result:
        raise MissingStepError(f"the project at {getattr(project, 'root', '')} has no clustering; cluster "
                               "the cohort before placing the reference morphologies")
    key = result.get("key") or project.current_key()
    from .centre_paths import preset_for_key

    preset = preset_for_key(project, key, result)   # the preset of the key's distances, not today's setting
    if match_fn is None:
        from laa_core.elastic import match as match_fn
    meshes = {}
    for pid in result["ids"]:
        m = project.get_mesh(pid, "laa")
        if m is None:
            raise MissingStepError(f"patient {pid} of the clustering has no LAA mesh any more; re-cluster first")
        meshes[pid] = m
    refs = refs if refs is not None else reference_meshes(n_per_family)
    dist = reference_distances(meshes, refs, match_fn, preset, progress=progress, cancel=cancel, **kw)
    record = {"families": {r: f for r, f, _ in refs}, "distances": dist,
              "n_per_family": len(refs) // max(len({f for _, f, _ in refs}), 1),
              "seed": REF_SEED, "preset": preset}
    project.set_setting(setting_key(key), record)
    return record


def compute_in_project(project_dir, result: dict, progress=None, cancel=None) -> dict:
    """:func:`compute_references` on the project at ``project_dir`` with the project's matcher
    (:func:`laa_core.cohort.jobs.default_match_fn`), for a worker process (the generator and the
    engine use pymeshlab, which must not run in a GUI's thread). Returns the stored record."""
    from laa_core.cohort import jobs
    from laa_core.cohort.store import Project

    with Project.open(project_dir) as pr:
        return compute_references(pr, match_fn=jobs.default_match_fn(), progress=progress, cancel=cancel,
                                  result=result)


def stored_references(project, result: dict) -> dict | None:
    """The stored reference record for ``result``'s distances, if computed for all its patients."""
    key = result.get("key") or project.current_key()
    rec = project.get_setting(setting_key(key), None) if key else None
    if not rec:
        return None
    if any(set(result["ids"]) - set(row) for row in rec["distances"].values()):
        return None                      # patients added since: recompute
    return rec


def nearest(result: dict, record: dict) -> dict:
    """Nearest conventional morphology of each patient and cluster, and the references' map positions.

    Returns ``{"patients": {id: {"family", "distance", "ref"}}, "clusters": {c: {"family",
    "mean_distance"}}, "positions": {ref_id: [x, y, ...]}, "families": {ref_id: family}}``.
    """
    fams = record["families"]
    dist = record["distances"]
    ids = list(result["ids"])
    missing = [i for i in ids if any(i not in row for row in dist.values())]
    if missing:
        raise AnalysisError(f"the reference distances lack patients {missing[:3]}; compute them again")
    families = sorted(set(fams.values()))
    # per patient and family: distance to the family's nearest shape
    best = {i: {f: min(dist[r][i] for r in dist if fams[r] == f) for f in families} for i in ids}
    patients = {}
    for i in ids:
        ref = min(dist, key=lambda r: dist[r][i])
        patients[i] = {"family": fams[ref], "distance": float(dist[ref][i]), "ref": ref}
    clusters = {}
    for c in sorted({int(v) for v in result["labels"].values()}):
        members = [i for i in ids if int(result["labels"][i]) == c]
        means = {f: float(np.mean([best[i][f] for i in members])) for f in families}
        f = min(means, key=means.get)
        clusters[str(c)] = {"family": f, "mean_distance": means[f], "by_family": means}
    X = np.array([result["mds"][i] for i in ids], dtype=float)
    positions = {r: [float(v) for v in place_point(X, np.array([dist[r][i] for i in ids]))[0]] for r in dist}
    return {"patients": patients, "clusters": clusters, "positions": positions, "families": dict(fams)}


def family_label(family: str) -> str:
    return family.replace("_", " ")
