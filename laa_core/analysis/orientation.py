"""A common orientation for the cohort map (issue 15, item 5).

Every LAA is drawn in the frame of one reference LAA, the cohort's centre (its medoid,
:func:`laa_core.analysis.centre_paths.cohort_centre`), moved there by the rigid motion that
the elastic engine's matching computed for the pair (``params["rotation"]`` R (3, 3) and
``params["translation"]`` t (3,) mm of the stored result: ``verts @ R.T + t`` lies on the
target). A patient whose pair onto the reference has no stored motion uses the inverse of the
reverse pair's; one that has neither gets the engine's rigid alignment
(:func:`laa_core.elastic.align.rigid_align`, decimated copies, ~0.1-0.5 s) computed once and
kept in the project (setting ``map_alignment:<distance key>``). The reference itself is then
turned into its canonical frame (:func:`laa_core.render.canonical_frame`: ostium down, long axis
up), so the whole map shares one orientation and each shape sits ostium down as the centre does.
"""
from __future__ import annotations

import numpy as np

from laa_core.errors import Cancelled

#: Rigid alignment settings for motions not stored with a pair (the engine's own alignment,
#: on decimated copies: an orientation for the eye, not a match).
ALIGN_FACES = 400
ALIGN_ITER = 15


def setting_key(key: str) -> str:
    return f"map_alignment:{key}"


def _motion(params: dict | None):
    if not params or params.get("rotation") is None or params.get("translation") is None:
        return None
    R = np.asarray(params["rotation"], dtype=np.float64)
    t = np.asarray(params["translation"], dtype=np.float64)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None
    return R, t


def stored_motions(project, key: str, reference: str, ids) -> dict:
    """``{pid: {"rotation", "translation", "source"}}`` moving each of ``ids`` onto ``reference``
    from what the project already holds: the pair's own motion ("pair"), the inverse of the
    reverse pair's ("inverse"), or a cached alignment ("computed"); the reference gets the
    identity ("reference"). Patients with none are left out."""
    want = set(ids) - {reference}
    fwd, rev = {}, {}
    for r in project.pair_results(key, status="ok"):
        if r["target"] == reference and r["source"] in want:
            fwd[r["source"]] = _motion(r["params"])
        elif r["source"] == reference and r["target"] in want:
            rev[r["target"]] = _motion(r["params"])
    cached = (project.get_setting(setting_key(key), {}) or {}).get(reference, {})
    out = {reference: {"rotation": np.eye(3).tolist(), "translation": [0.0, 0.0, 0.0], "source": "reference"}}
    for pid in ids:
        if pid == reference:
            continue
        if fwd.get(pid) is not None:
            R, t = fwd[pid]
            out[pid] = {"rotation": R.tolist(), "translation": t.tolist(), "source": "pair"}
        elif rev.get(pid) is not None:           # y = x R^T + t  <=>  x = (y - t) R
            R, t = rev[pid]
            out[pid] = {"rotation": R.T.tolist(), "translation": (-(t @ R)).tolist(), "source": "inverse"}
        elif pid in cached:
            out[pid] = {**cached[pid], "source": "computed"}
    return out


def compute_motions(project, key: str, reference: str, ids, progress=None, cancel=None) -> dict:
    """:func:`stored_motions` plus the engine's rigid alignment for the patients still without
    one, computed once and cached in the project (unless read-only). Same return value."""
    from laa_core.elastic.align import rigid_align

    out = stored_motions(project, key, reference, ids)
    todo = [p for p in ids if p not in out]
    if not todo:
        return out
    ref = project.get_mesh(reference, "laa")
    new = {}
    for n, pid in enumerate(todo):
        if cancel is not None and cancel():
            raise Cancelled("map alignment cancelled")
        if progress is not None:
            progress(n / len(todo), f"aligning {pid} to {reference}")
        m = project.get_mesh(pid, "laa")
        R, t, _ = rigid_align(m.verts, m.faces, ref.verts, ref.faces, n_iter=ALIGN_ITER, max_faces=ALIGN_FACES)
        new[pid] = {"rotation": np.asarray(R).tolist(), "translation": np.asarray(t).tolist()}
        out[pid] = {**new[pid], "source": "computed"}
    if not getattr(project, "read_only", False):
        cache = project.get_setting(setting_key(key), {}) or {}
        cache.setdefault(reference, {}).update(new)
        project.set_setting(setting_key(key), cache)
    if progress is not None:
        progress(1.0, "aligned")
    return out


def compute_in_project(project_dir, key: str, reference: str, ids, progress=None, cancel=None) -> dict:
    """:func:`compute_motions` on the project at ``project_dir``, for a worker process (the
    alignment decimates with pymeshlab, which must not run in a GUI's thread)."""
    from laa_core.cohort.store import Project

    with Project.open(project_dir) as pr:
        return compute_motions(pr, key, reference, list(ids), progress=progress, cancel=cancel)


def map_vertices(mesh, motion: dict, ref_frame) -> np.ndarray:
    """Vertices (n, 3) mm of ``mesh`` in the common frame: moved onto the reference by
    ``motion`` (:func:`stored_motions` entry), then by ``ref_frame`` = (c (3,), R (3, 3)), the
    reference's canonical frame (``local = (x - c) @ R.T``)."""
    R = np.asarray(motion["rotation"], dtype=np.float64)
    t = np.asarray(motion["translation"], dtype=np.float64)
    c, Rc = ref_frame
    return (np.asarray(mesh.verts, dtype=np.float64) @ R.T + t - c) @ np.asarray(Rc).T


__all__ = ["setting_key", "stored_motions", "compute_motions", "compute_in_project", "map_vertices"]
