"""Relaxed elastic matching of two surfaces and the H2 shape distance (docs/METHOD.md §4).

``match(source, target)`` finds a discrete path q_0 = source, q_1 .. q_T on the
source's connectivity minimising

    E(path) + λ · Γ(q_T, target) / <target, target>

by L-BFGS (strong-Wolfe line search, one forward + backward pass per objective
evaluation), coarse to fine (presets.py), and returns d = sqrt(E(optimal path)).
"""
from __future__ import annotations

import logging
import math
import time

import numpy as np
import torch

from laa_core import env

from .align import diameter, rigid_align
from .errors import ElasticInputError, MatchCancelled, UnitsMismatchError
from .fit import surface_distance
from .geometry import interior_vertex_mask
from .metric import path_energy
from .multires import (closest_barycentric, decimate, mean_edge_length, resample_time, transfer_matrix,
                       upsample_displacements)
from .precondition import MAX_DENSE, StepBasis
from .presets import get_preset, preset_key
from .prolong import MetricProlongation
from .result import MatchResult, _json_safe  # noqa: F401  (torch-free, shared with the stand-in)
from .varifold import CUTOFF, Columns, face_features, kernel_sum, row_blocks

log = logging.getLogger(__name__)

_CHUNK = 10  # L-BFGS iterations between convergence / progress checks

#: torch CPU threads used by one match (the many small kernels of one match scale badly
#: with threads: 6 s with 1 thread vs 27 s with 2 on the shared 2-core machine, 3k pair;
#: run pairs in parallel processes instead). Override with $LAA_ELASTIC_THREADS.
CPU_THREADS = int(env.get(env.ELASTIC_THREADS, "1"))


# ----------------------------------------------------------------------------- input checks
def _arrays(mesh, name):
    if hasattr(mesh, "verts") and hasattr(mesh, "faces"):
        v, f = mesh.verts, mesh.faces
    elif isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        v, f = mesh
    else:
        raise ElasticInputError(f"the {name} must be a TriMesh or a (verts, faces) pair, not {type(mesh).__name__}")
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ElasticInputError(f"the {name} mesh must have verts (n, 3) and triangle faces (f, 3); "
                                f"got {v.shape} and {f.shape}")
    return v, f.astype(np.int64)


def validate_mesh(verts, faces, name="mesh"):
    """Check a mesh for the elastic engine; returns (verts, faces, warnings).

    Raises :class:`ElasticInputError` for NaN/inf coordinates, fewer than 4 faces, bad
    indices or a surface of zero area. Degenerate (zero-area) faces and inconsistently
    oriented (flipped) faces are reported as warnings: the metric guards degenerate faces
    relatively and the unoriented varifold ignores orientation.
    """
    v, f = _arrays((verts, faces), name)
    warnings = []
    if not np.all(np.isfinite(v)):
        raise ElasticInputError(f"the {name} mesh has NaN or infinite vertex coordinates; repair or re-export it")
    if f.shape[0] < 4:
        raise ElasticInputError(f"the {name} mesh has {f.shape[0]} triangle(s); an LAA surface needs at least 4 "
                                f"(re-mesh it, e.g. with resample_mesh)")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ElasticInputError(f"the {name} mesh has face indices outside 0..{v.shape[0] - 1}")
    tri = v[f]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cr = np.cross(e1, e2)
    det = (cr * cr).sum(1)
    tr = (e1 * e1).sum(1) + (e2 * e2).sum(1)
    degenerate = det <= 1e-12 * tr * tr
    if degenerate.all() or tr.max() == 0:
        raise ElasticInputError(f"the {name} mesh has zero area (all faces degenerate)")
    if degenerate.any():
        warnings.append(f"{name}: {int(degenerate.sum())} degenerate face(s) (guarded)")
    # flipped faces: a directed edge used twice means neighbouring faces disagree in orientation
    de = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    _, counts = np.unique(de, axis=0, return_counts=True)
    if (counts > 1).any():
        warnings.append(f"{name}: {int((counts > 1).sum())} edge(s) between inconsistently oriented faces "
                        f"(ignored by the unoriented varifold)")
    return v, f, warnings


def _torch_dtype(dtype, preset):
    d = dtype if dtype is not None else preset.dtype
    if isinstance(d, torch.dtype):
        return d
    table = {"float32": torch.float32, "float64": torch.float64, "float": torch.float32, "double": torch.float64}
    if d not in table:
        raise ValueError(f"unsupported dtype {d!r}; use 'float32' or 'float64'")
    return table[d]


def _device(device):
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("CUDA was asked for but no CUDA GPU is available here; use device='cpu'")
    return dev


def stage_sigma(rel_sigma, diam, preset, meshes):
    """A stage's kernel width (mm): ``rel_sigma`` x the target diameter ``diam`` (mm), and at
    least ``preset.sigma_min_edges`` x the largest mean edge length of ``meshes`` ((verts,
    faces) pairs: the source and target as matched at that stage)."""
    sigma = rel_sigma * diam
    if preset.sigma_min_edges > 0:
        sigma = max(sigma, preset.sigma_min_edges * max(mean_edge_length(v, f) for v, f in meshes))
    return sigma


# ----------------------------------------------------------------------------- one stage
class _NonFinite(Exception):
    pass


def _target_data(tv, tf, sigma, kind, sigma_n, dtype, dev, cutoff=CUTOFF):
    y = torch.as_tensor(tv, dtype=dtype, device=dev)
    F = torch.as_tensor(tf, device=dev)
    cy, fy = face_features(y, F, kind)
    tt = kernel_sum(cy, fy, cy, fy, sigma, kind, sigma_n, cutoff=cutoff, symmetric=True)
    return cy, fy, tt, Columns(cy, fy, sigma, kind)  # the target's column side, made once per stage


def _endpoint(path_end, F, kind, fid):
    """Face centres and features of the mesh the varifold sees at the endpoint (see :func:`_objective`)."""
    if fid is None:
        return face_features(path_end, F, kind)
    idx, w, cf = fid
    return face_features((path_end[idx] * w).sum(-2), cf, kind)


def _objective(q0, F, interior, D, coeffs, target, sigma, lam, kind, sigma_n, fid=None, blocks=None, cutoff=CUTOFF,
               source=None):
    """Returns (loss, energy, relative varifold) for displacements D (T, n, 3) of q0 (n, 3).

    fid: None (the varifold sees the endpoint's own faces) or (index (p, 3), weights (p, 3, 1),
    faces (g, 3)): a coarser copy of the source whose p vertices are interpolated from the
    endpoint's (barycentric), on whose g faces the varifold is computed instead. blocks: the
    kernel sums' row blocks of those faces (varifold.row_blocks), None: computed per call.
    cutoff: the kernel sums' cutoff in kernel widths (varifold.kernel_sum).
    source: None (the path starts at q0), or (data, sigma_s, blocks_s) with data = (centres, features,
    self-term) of the source as its varifold sees it: the start is free too, D is then (T+1, n, 3)
    (the offsets of every point of the path from q0, D[0] the start's), and the loss adds
    lam · Γ(start, source) / <source, source> at width sigma_s (Preset.source_free).
    """
    if source is None:
        path = torch.cat([q0.unsqueeze(0), q0.unsqueeze(0) + D])
    else:
        path = q0.unsqueeze(0) + D
    e = path_energy(path, F, coeffs, interior)
    cy, fy, tt, cols = target
    cx, fx = _endpoint(path[-1], F, kind, fid)
    ss = kernel_sum(cx, fx, cx, fx, sigma, kind, sigma_n, cutoff=cutoff, symmetric=True, blocks=blocks)
    st = kernel_sum(cx, fx, cy, fy, sigma, kind, sigma_n, cutoff=cutoff, blocks=blocks, columns=cols)
    g = (ss - 2 * st + tt) / tt
    loss = e + lam * g
    if source is not None:
        (c0, f0, s00, cols0), sigma_s, blocks_s = source
        cx, fx = _endpoint(path[0], F, kind, fid)
        aa = kernel_sum(cx, fx, cx, fx, sigma_s, kind, sigma_n, cutoff=cutoff, symmetric=True, blocks=blocks_s)
        ab = kernel_sum(cx, fx, c0, f0, sigma_s, kind, sigma_n, cutoff=cutoff, blocks=blocks_s, columns=cols0)
        loss = loss + lam * (aa - 2 * ab + s00) / s00
    return loss, e, g


def _drive(steps):
    """Run a generator of :func:`_stage_steps` / ``run_steps`` to its end; returns its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _run_stage(*args, **kwargs):
    """:func:`_stage_steps` run to its end: returns (D, info dict, energy list)."""
    return _drive(_stage_steps(*args, **kwargs))


def _stage_steps(q0, F, D0, target, stage, sigma, preset, check_cancel, report, basis=None, fid=None,
                 source_sigma=None):
    """L-BFGS on displacements D (T, n, 3), or on the variables of ``basis`` (a
    :class:`~laa_core.elastic.precondition.StepBasis`) when given; ``fid``: see :func:`_objective`.
    ``source_sigma`` (mm): the start is free too (Preset.source_free), D0 and D are (T+1, n, 3),
    pulled toward q0's surface at that kernel width.

    A generator: after each chunk of ``_CHUNK`` L-BFGS iterations it yields {"iterations", "evaluations",
    "loss"} (so that several runs can be interleaved and compared, Preset.prune_starts); it returns
    (D, info dict, energy list). Pausing between chunks changes nothing in the computation."""
    interior = interior_vertex_mask(F, q0.shape[0])
    coeffs, kind, sn, cut = preset.coeffs, preset.kernel, preset.sigma_n, preset.kernel_cutoff
    to_disp = basis.to_disp if basis is not None else (lambda X: X)
    D = (basis.from_disp(D0) if basis is not None else D0).clone().requires_grad_(True)
    curve, last = [], {}
    with torch.no_grad():  # the endpoint moves little within a stage: its kernel blocks are kept
        blocks = row_blocks(_endpoint(q0 + D0[-1], F, kind, fid)[0])
        source = None
        if source_sigma is not None:
            c0, f0 = _endpoint(q0, F, kind, fid)
            s00 = kernel_sum(c0, f0, c0, f0, source_sigma, kind, sn, cutoff=cut, symmetric=True)
            source = ((c0, f0, s00, Columns(c0, f0, source_sigma, kind)), source_sigma,
                      row_blocks(_endpoint(q0 + D0[0], F, kind, fid)[0]))

    def make_opt(lr=1.0):
        return torch.optim.LBFGS([D], lr=lr, max_iter=_CHUNK, history_size=preset.history_size,
                                 line_search_fn="strong_wolfe", tolerance_grad=1e-12, tolerance_change=1e-12)

    def closure():
        check_cancel()
        opt.zero_grad()
        loss, e, g = _objective(q0, F, interior, to_disp(D), coeffs, target, sigma, stage.lam, kind, sn, fid, blocks,
                                cut, source)
        if not torch.isfinite(loss):
            raise _NonFinite()
        loss.backward()
        if not torch.isfinite(D.grad).all():
            raise _NonFinite()
        curve.append(float(e.detach()))
        if "start_energy" not in last:
            last["start_energy"], last["start_varifold"] = float(e.detach()), float(g.detach())
        last.update(loss=float(loss.detach()), energy=float(e.detach()), varifold=float(g.detach()))
        return loss

    opt = make_opt()
    iters, retries, converged, prev = 0, 0, False, None
    if stage.rtol is not None:  # judge the first chunk against the starting point too
        with torch.no_grad():
            prev = float(_objective(q0, F, interior, to_disp(D), coeffs, target, sigma, stage.lam, kind, sn, fid,
                                    blocks, cut, source)[0])
    good = D.detach().clone()
    while iters < stage.max_iter:
        n = min(_CHUNK, stage.max_iter - iters)
        opt.param_groups[0]["max_iter"] = n
        opt.param_groups[0]["max_eval"] = int(n * 2.5)
        before = opt.state[D].get("n_iter", 0) if D in opt.state else 0
        try:
            loss = float(opt.step(closure).detach())
        except _NonFinite:
            retries += 1
            log.warning("non-finite objective; restarting the stage from the last good point (try %d)", retries)
            with torch.no_grad():
                D.copy_(good)
            if retries > 2:
                break
            opt = make_opt(lr=0.5 ** retries)
            continue
        done = opt.state[D].get("n_iter", 0) - before
        iters += max(done, 1)
        cur = last.get("loss", loss)
        with torch.no_grad():
            good = D.detach().clone()
        report(iters / stage.max_iter)
        yield {"iterations": iters, "evaluations": len(curve), "loss": cur}
        if done < n:  # L-BFGS stopped by itself (no further progress possible)
            converged = True
            break
        rtol = stage.rtol if stage.rtol is not None else preset.rtol
        if stage.rtol_fitted is not None and last.get("varifold", 1.0) <= stage.fitted_residual:
            rtol = max(rtol, stage.rtol_fitted)  # on the target: stop when the energy barely moves
        if prev is not None and (prev - cur) <= rtol * abs(cur) * done:
            converged = True
            break
        if stage.stop_residual is not None and last.get("varifold", 1.0) <= stage.stop_residual:
            converged = True  # close enough for this (coarse) stage: the next one refines
            break
        prev = cur
    with torch.no_grad():
        D.copy_(good)
        D = to_disp(D)
    info = {"iterations": iters, "evaluations": len(curve), "energy": last.get("energy", float("nan")),
            "varifold": last.get("varifold", float("nan")), "loss": last.get("loss", float("inf")),
            "converged": bool(converged and retries <= 2),
            "retries": retries, "start_energy": last.get("start_energy", float("nan")),
            "start_varifold": last.get("start_varifold", float("nan"))}
    return D.detach(), info, curve


# ----------------------------------------------------------------------------- match
def match(source, target, preset="laa", device="cpu", dtype=None, align=True, seed=0,
          progress=None, cancel=None) -> MatchResult:
    """Elastic H2 matching of ``source`` onto ``target`` (relaxed endpoint, coarse to fine).

    source, target: :class:`~laa_core.io.mesh.TriMesh` (or (verts, faces) pairs), mm, any
    parametrisation. preset: a name in PRESETS, a dict or a Preset. device: "cpu" or "cuda".
    dtype: None (the preset's), "float32" or "float64". align: rigid pre-alignment of the
    source onto the target (scale kept). seed: makes the run deterministic.
    progress(fraction, message) is called during the run; cancel() -> True raises
    :class:`MatchCancelled`. Raises :class:`ElasticInputError` / :class:`UnitsMismatchError`
    (ValueError subclasses) for unusable inputs; numerical trouble during the optimisation is
    guarded and reported as ``converged=False``.

    On the CPU the match runs with :data:`CPU_THREADS` torch threads (restored afterwards).
    """
    if torch.device(device).type != "cpu" or CPU_THREADS <= 0:
        return _match(source, target, preset, device, dtype, align, seed, progress, cancel)
    old = torch.get_num_threads()
    torch.set_num_threads(min(old, CPU_THREADS))
    try:
        return _match(source, target, preset, device, dtype, align, seed, progress, cancel)
    finally:
        torch.set_num_threads(old)


def _match(source, target, preset="laa", device="cpu", dtype=None, align=True, seed=0,
           progress=None, cancel=None) -> MatchResult:
    """The work of :func:`match` (same arguments), at the current torch thread count."""
    t_start = time.perf_counter()
    p = get_preset(preset)
    dt = _torch_dtype(dtype, p)
    dev = _device(device)
    sv, sf, warn = validate_mesh(*_arrays(source, "source"), "source")
    tv, tf, warn_t = validate_mesh(*_arrays(target, "target"), "target")
    warn += warn_t
    ds, dtg = diameter(sv), diameter(tv)
    ratio = max(ds, dtg) / max(min(ds, dtg), 1e-300)
    if ratio > p.max_diameter_ratio:
        raise UnitsMismatchError(f"the source ({ds:.4g}) and target ({dtg:.4g}) diameters differ by a factor "
                                 f"{ratio:.1f}: the meshes are probably in different units (mm vs m); "
                                 f"convert both to millimetres")
    torch.manual_seed(seed)

    def check_cancel():
        if cancel is not None and cancel():
            raise MatchCancelled("elastic matching cancelled")

    def say(frac, msg):
        if progress is not None:
            progress(float(min(max(frac, 0.0), 1.0)), msg)

    check_cancel()
    say(0.0, "aligning")
    sv_in = sv
    starts = [(np.eye(3), np.zeros(3))]
    align_info = {}
    if align:
        R, t, align_info = rigid_align(sv, sf, tv, tf, p.align_sigma, p.align_iter,
                                       dtype=_torch_dtype(p.align_dtype, p), device=dev,
                                       tol=p.align_tol, keep=p.align_starts)
        starts = [(R, t)] + [(r_, t_) for r_, t_ in align_info.pop("others", [])]
    check_cancel()
    diam = diameter(tv)
    weights = np.array([s.max_iter * (1 + (s.max_faces or sf.shape[0]) / 1000) for s in p.stages], float)
    weights /= weights.sum()
    last_k = len(p.stages) - 1
    decimated = {}  # decimations of the *unaligned* source (rigid motions commute with them) and the target

    def run(*args, **kwargs):
        return _drive(run_steps(*args, **kwargs))

    def run_steps(ks, start, state, quiet=False):
        """Run the stages ``ks`` from ``state`` (dict), source moved by ``start`` = (R, t); a generator
        (it yields after each L-BFGS chunk, see :func:`_stage_steps`) that returns the new state."""
        R_, t_ = start
        st_ = dict(state)
        st_["stages"], st_["curve"] = list(state["stages"]), list(state["curve"])
        moved = st_.setdefault("moved", {})
        for k in ks:
            st = p.stages[k]
            t0, c0 = time.perf_counter(), time.process_time()
            if st.skip_below is not None and sf.shape[0] < st.skip_below and k < last_k:
                st_["done_w"] += weights[k] * 0.93
                continue
            fid, fid_mesh = None, []
            if st.max_faces is None:
                if "full" not in moved:
                    moved["full"] = (sv_in @ R_.T + t_, sf)
                qv, qf = moved["full"]
                yv, yf = tv, tf
                if st.target_max_faces is not None:
                    key = ("t", st.target_max_faces)
                    if key not in decimated:
                        decimated[key] = decimate(tv, tf, st.target_max_faces)
                    yv, yf = decimated[key]
                if st.source_max_faces is not None and sf.shape[0] > st.source_max_faces:
                    key = ("fid", st.source_max_faces)
                    if key not in decimated:  # on the unaligned source: a rigid motion commutes with it
                        cv, cf = decimate(sv_in, sf, st.source_max_faces)
                        fidx, fw = closest_barycentric(cv, sv_in, sf)
                        decimated[key] = (sf[fidx], fw, cf)
                        decimated[("fidv", st.source_max_faces)] = cv
                    fidx, fw, cf = decimated[key]
                    fid_mesh = [(decimated[("fidv", st.source_max_faces)], cf)]
                    fid = (torch.as_tensor(fidx, device=dev), torch.as_tensor(fw[..., None], dtype=dt, device=dev),
                           torch.as_tensor(cf, device=dev))
            else:
                if ("s", st.max_faces) not in decimated:
                    decimated[("s", st.max_faces)] = decimate(sv_in, sf, st.max_faces)
                    decimated[("t", st.max_faces)] = decimate(tv, tf, st.max_faces)
                if st.max_faces not in moved:
                    dv, df = decimated[("s", st.max_faces)]
                    moved[st.max_faces] = (dv @ R_.T + t_, df)
                qv, qf = moved[st.max_faces]
                yv, yf = decimated[("t", st.max_faces)]
            prev_mesh, prev_path = st_["prev_mesh"], st_["prev_path"]
            free = p.source_free and not st.fixed_start  # the start is a variable too: disp holds all T+1 points
            start = qv  # the path's start: the stage's source mesh, or (fixed_start) where the last stage left it
            if prev_path is None:
                disp = np.zeros((st.time_steps + int(free), qv.shape[0], 3))
            else:
                d = prev_path - prev_mesh[0]  # offsets from the previous stage's source mesh (its start's too)
                if prev_mesh[0] is not qv:
                    if st.prolong_strength is not None:
                        d = MetricProlongation(qv, qf, *prev_mesh, st.prolong_strength)(d)
                    else:
                        idx, w = transfer_matrix(qv, *prev_mesh)
                        d = upsample_displacements(d, idx, w)
                d = resample_time(d, st.time_steps)
                if p.source_free and st.fixed_start:
                    start, d = qv + d[0], d - d[0]
                disp = d if free else d[1:]
            sigma = stage_sigma(st.sigma, diam, p, [(qv, qf), (yv, yf)] + fid_mesh)
            q0 = torch.as_tensor(start, dtype=dt, device=dev)
            F = torch.as_tensor(qf, device=dev)
            tgt = _target_data(yv, yf, sigma, p.kernel, p.sigma_n, dt, dev, p.kernel_cutoff)
            D0 = torch.as_tensor(disp, dtype=dt, device=dev)
            basis = None
            if p.precondition and qv.shape[0] <= MAX_DENSE:
                sparse = p.sparse_basis_above is not None and qv.shape[0] > p.sparse_basis_above
                basis = StepBasis(qv, qf, p.coeffs, dtype=dt, device=dev, factor="sparse" if sparse else "dense")
            base, wk = st_["done_w"], weights[k] * 0.93

            def report(frac, k=k, base=base, wk=wk):
                if not quiet:
                    say(base + wk * frac, f"stage {k + 1}/{len(p.stages)}")

            s_src = stage_sigma(st.sigma, ds, p, [(qv, qf), (yv, yf)] + fid_mesh) if free else None
            steps = _stage_steps(q0, F, D0, tgt, st, sigma, p, check_cancel, report, basis, fid, s_src)
            paused_w = paused_c = 0.0  # time spent outside this run while it was paused (interleaved starts)
            while True:
                try:
                    step = next(steps)
                except StopIteration as end:
                    D, info, c = end.value
                    break
                w1, c1 = time.perf_counter(), time.process_time()
                yield step
                paused_w, paused_c = paused_w + time.perf_counter() - w1, paused_c + time.process_time() - c1
            st_["done_w"] += wk
            info.update(stage=k + 1, n_verts=int(qv.shape[0]), n_faces=int(qf.shape[0]),
                        target_faces=int(yf.shape[0]), sigma_mm=float(sigma), lam=st.lam, time_steps=st.time_steps,
                        seconds=round(time.perf_counter() - t0 - paused_w, 3),
                        cpu_seconds=round(time.process_time() - c0 - paused_c, 3))
            st_["stages"].append(info)
            st_["curve"] += c
            st_["total_iter"] += info["iterations"]
            st_["loss"] = info.get("loss", float("inf"))
            if k == last_k:
                st_["converged"] = info["converged"]
            Dn = D.cpu().numpy().astype(np.float64)
            st_["prev_path"] = qv[None] + Dn if free else np.concatenate([start[None], start[None] + Dn])
            st_["prev_mesh"] = (qv, qf)
        return st_

    state0 = {"done_w": 0.05, "prev_mesh": None, "prev_path": None, "stages": [], "curve": [], "total_iter": 0,
              "converged": True, "loss": float("inf")}
    # multi-start on the coarsest stage: each kept alignment candidate runs the first stage; the
    # lowest objective goes on (local optima of the alignment make d(A,B) and d(B,A) disagree).
    # With Preset.prune_starts / prune_keep, every start first runs Preset.prune_after L-BFGS chunks; a start
    # whose objective is then more than prune_starts x the best one's is dropped, and only the prune_keep best
    # are kept (and those within prune_tie x the prune_keep-th best's: a near tie is not ranked); they run to
    # their end
    # (each start's computation is its own: a start that is kept gives bitwise the result it gives unpruned)
    coarse = [0] if last_k > 0 and len(starts) > 1 else []
    gens = [run_steps(coarse, start, {**state0, "moved": {}}, quiet=n_start > 0) for n_start, start in enumerate(starts)]
    done_states, first, evals = [None] * len(starts), [float("inf")] * len(starts), [0] * len(starts)
    for i, g in enumerate(gens):
        for _ in range(max(int(p.prune_after), 1) if len(starts) > 1 else 0):
            try:
                step = next(g)
                first[i], evals[i] = float(step["loss"]), int(step["evaluations"])
            except StopIteration as end:
                done_states[i] = end.value
                first[i] = float(end.value["loss"])
                break
    keep = list(range(len(starts)))
    pruning = len(starts) > 1 and (p.prune_starts is not None or p.prune_keep is not None)
    if pruning:
        ref = min(first)
        keep = [i for i in sorted(keep, key=lambda i: first[i]) if p.prune_starts is None or first[i] <= p.prune_starts * ref]
        if p.prune_keep is not None and len(keep) > p.prune_keep:  # a start tied with the k-th best is not ranked
            kth = first[keep[p.prune_keep - 1]]
            keep = keep[:p.prune_keep] + [i for i in keep[p.prune_keep:] if first[i] <= p.prune_tie * kth]
    best, tried = None, []
    for i, start in enumerate(starts):
        if i not in keep:
            gens[i].close()
            tried.append(first[i])  # the objective when dropped (above the best's then, so above its end)
            continue
        state = done_states[i] if done_states[i] is not None else _drive(gens[i])
        tried.append(float(state["loss"]))
        if coarse and state["stages"]:
            evals[i] = int(state["stages"][-1]["evaluations"])
        if best is None or state["loss"] < best[0]["loss"]:
            best = (state, start)
    state, (R, t) = best
    if len(starts) > 1:
        align_info["start_losses"] = tried
        align_info["start_chosen"] = int(np.argmin(tried))
        align_info["start_first_losses"] = first  # after Preset.prune_after chunks of the first stage
        align_info["start_evaluations"] = evals  # of the first stage, per start (a dropped one: until dropped)
        if pruning:
            align_info["start_pruned"] = [i for i in range(len(starts)) if i not in keep]
        state["done_w"] = max(state["done_w"], 0.05 + sum(weights[k] * 0.93 for k in coarse))
    state = run([k for k in range(len(p.stages)) if k not in coarse], (R, t), state)
    sv = sv_in @ R.T + t
    stages, curve, total_iter, converged = state["stages"], state["curve"], state["total_iter"], state["converged"]
    prev_mesh, prev_path = state["prev_mesh"], state["prev_path"]
    # the final path must be on the source itself
    if prev_mesh[0] is not state["moved"].get("full", (None,))[0]:
        idx, w = transfer_matrix(sv, *prev_mesh)
        prev_path = sv[None] + upsample_displacements(prev_path - prev_mesh[0], idx, w)
    path = prev_path
    # report energy and residual in float64
    with torch.no_grad():
        P64 = torch.as_tensor(path, dtype=torch.float64, device=dev)
        F64 = torch.as_tensor(sf, device=dev)
        energy = float(path_energy(P64, F64, p.coeffs, interior_vertex_mask(F64, sv.shape[0])))
        y = torch.as_tensor(tv, dtype=torch.float64, device=dev)
        tF = torch.as_tensor(tf, device=dev)
        cy, fy = face_features(y, tF, p.kernel)
        cx, fx = face_features(P64[-1], F64, p.kernel)
        s = stages[-1]["sigma_mm"]  # the last stage's width (its floor included), on the full target
        tt = kernel_sum(cy, fy, cy, fy, s, p.kernel, p.sigma_n, symmetric=True)
        gam = float((kernel_sum(cx, fx, cx, fx, s, p.kernel, p.sigma_n, symmetric=True)
                     - 2 * kernel_sum(cx, fx, cy, fy, s, p.kernel, p.sigma_n) + tt) / tt)
    if not (math.isfinite(energy) and math.isfinite(gam)):
        converged = False
        warn.append("non-finite energy at the end of the optimisation")
        energy = float("nan") if not math.isfinite(energy) else energy
    if any(st_["retries"] for st_ in stages):
        warn.append("non-finite values during the optimisation (recovered from the last good point)")
    fit = surface_distance(path[-1], sf, tv, tf) if np.all(np.isfinite(path[-1])) else \
        {"mean_mm": float("nan"), "p95_mm": float("nan"), "max_mm": float("nan")}
    if p.source_free:  # the start is the source re-parametrised: how close it stayed (mm)
        start_fit = surface_distance(path[0], sf, sv, sf) if np.all(np.isfinite(path[0])) else \
            {"mean_mm": float("nan"), "p95_mm": float("nan"), "max_mm": float("nan")}
        fit = dict(fit, source_mean_mm=start_fit["mean_mm"], source_p95_mm=start_fit["p95_mm"])
    say(1.0, "done")
    params = {"preset": p.to_dict(), "preset_key": preset_key(p), "dtype": str(dt).replace("torch.", ""),
              "seed": seed, "align": bool(align), "rotation": R, "translation": t, "align_info": align_info,
              "source_diameter_mm": ds, "target_diameter_mm": dtg, "stages": stages, "warnings": warn, "fit": fit}
    return MatchResult(distance=math.sqrt(max(energy, 0.0)) if math.isfinite(energy) else float("nan"),
                       energy=energy, varifold=gam, iterations=total_iter,
                       seconds=time.perf_counter() - t_start, device=str(dev), converged=bool(converged),
                       path=path, faces=sf, energy_curve=curve, params=params,
                       fit_mean_mm=fit["mean_mm"], fit_p95_mm=fit["p95_mm"])


def parametrised_geodesic(q0, q1, faces, preset="laa", time_steps=None, max_iter=200, device="cpu",
                          dtype=torch.float64, precondition=True):
    """Geodesic between two meshes *with* a known correspondence (same faces): both ends fixed.

    q0, q1: (n, 3) mm on the same connectivity ``faces`` (f, 3). The interior points of a
    path of ``time_steps`` (default: the preset's last stage) steps are optimised by L-BFGS
    from the straight line (in the metric's variables when ``precondition``: the offsets
    from the line are C⁻ᵀ z, precondition.py; without it L-BFGS on raw coordinates stops
    far from the optimum). Returns (energy, path (T+1, n, 3) float64). This is the
    parametrised distance squared, an upper bound of the unparametrised one.
    """
    p = get_preset(preset)
    T = int(time_steps or p.stages[-1].time_steps)
    dev = _device(device)
    a = torch.as_tensor(np.asarray(q0, float), dtype=dtype, device=dev)
    b = torch.as_tensor(np.asarray(q1, float), dtype=dtype, device=dev)
    F = torch.as_tensor(np.asarray(faces, np.int64), device=dev)
    interior = interior_vertex_mask(F, a.shape[0])
    s = torch.linspace(0, 1, T + 1, dtype=dtype, device=dev)[1:-1, None, None]
    line = (1 - s) * a + s * b
    basis = None
    if precondition and a.shape[0] <= MAX_DENSE:
        basis = StepBasis(a.cpu().numpy(), faces, p.coeffs, dtype=dtype, device=dev)
    Z = torch.zeros_like(line).requires_grad_(True)
    opt = torch.optim.LBFGS([Z], lr=1, max_iter=max_iter, history_size=30, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-12, tolerance_change=1e-14)

    def inner():
        return line + (basis.solve(Z) if basis is not None else Z)

    def closure():
        opt.zero_grad()
        e = path_energy(torch.cat([a[None], inner(), b[None]]), F, p.coeffs, interior)
        e.backward()
        return e

    if T > 1:
        opt.step(closure)
    with torch.no_grad():
        path = torch.cat([a[None], inner(), b[None]])
        e = float(path_energy(path, F, p.coeffs, interior))
    return e, path.cpu().numpy().astype(np.float64)
