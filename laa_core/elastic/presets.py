"""Parameter presets of the elastic engine, in one place.

A preset fixes the H2 coefficients, the varifold kernel and the coarse-to-fine
schedule. Kernel widths are relative to the *target's* diameter (so a preset
means the same for a small and a large appendage and in any unit), λ weighs the
*relative* varifold residual Γ(q_T, target) / <target, target> (dimensionless,
so λ does not depend on the mesh size or resolution; see docs/ELASTIC.md).

Presets:

- ``laa``: the production preset: the coefficients of a small grid search on the synthetic
  LAA families (benchmarks/bench_elastic_grid.py), a converging schedule (metric
  preconditioning, stages that stop on their relative decrease; docs/ELASTIC.md §7,
  benchmarks/bench_elastic_converge.py), the displacements prolonged onto each finer mesh
  through the metric low-pass filter (prolong.py) and a looser stop once the endpoint is on
  the target (session 6, docs/ELASTIC.md §9).
- ``laa_s7``: ``laa`` with the stages' kernel sums cut at 3 kernel widths (4) and a shorter rigid
  alignment refinement (15 + 7 iterations): the same accuracy, ~6-7 % less CPU per 1k match
  (session 7, docs/ELASTIC.md §9); optional, not the default.
- ``laa_sym``: ``laa_s7`` with the path's start free too (``source_free``): mean directed asymmetry
  0.042-0.046 on three synthetic cohorts (``laa``: 0.053-0.069) at the same fit, distances 2-18 %
  lower, ~2.4x the CPU (session 7, docs/ELASTIC.md §9); experimental, not the default.
- ``laa_sym2``: ``laa_sym`` with the start free on the coarse stages only (``Stage.fixed_start`` on the
  fine ones): asymmetry 0.044-0.048 on the three cohorts, the same fit, ~80-85 % (1k) / ~75 % (3k) of
  ``laa_sym``'s CPU (session 8, docs/ELASTIC.md §9); optional, not the default.
- ``laa_sym3``: ``laa_sym2`` with the alignment starts pruned after one chunk of stage 1 (the same distances
  wherever the winning start is kept, ~27 % fewer stage-1 evaluations on the cohort pairs; session 11,
  docs/ELASTIC.md §9); optional, not the default.
- ``laa_sym4``: ``laa_sym3`` with the preconditioner of a stage on more than 2,000 vertices factored through a sparse
  LDLᵀ (bitwise ``laa_sym3`` up to 2,000 vertices; ~0.7 s less at 3k; session 12, docs/ELASTIC.md §9); optional.
- ``laa_v3``: the default of sessions 4-5 (key efc2c5bcc1e3): ``laa`` without the filter and
  the looser stop, kept so that its results can be reproduced and compared.
- ``laa_v2``: the first converging schedule (session 3), kept so that its results can be
  reproduced and compared.
- ``laa_v1``: the production preset before the converging schedule (iteration caps), kept
  so that older results can be reproduced and compared.
- ``test``: small meshes, the same converging scheme: for the test suite (seconds per pair).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import MISSING, asdict, dataclass, fields, replace


@dataclass(frozen=True)
class H2Coefficients:
    """The six coefficients of the H2 metric (docs/METHOD.md §2).

    a0: L2 term; a1: shear; b1: stretch (area change); c1: bending (normal part of dh);
    d1: in-plane rotation; a2: Laplacian (second-order) term.
    """

    a0: float = 1.0
    a1: float = 1.0
    b1: float = 1.0
    c1: float = 1.0
    d1: float = 1.0
    a2: float = 1.0

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_any(cls, c) -> "H2Coefficients":
        if isinstance(c, H2Coefficients):
            return c
        if isinstance(c, dict):
            return cls(**{k: float(v) for k, v in c.items()})
        return cls(*[float(x) for x in c])



@dataclass(frozen=True)
class Stage:
    """One stage of the coarse-to-fine schedule.

    max_faces: the source and target are decimated to at most this many faces
    (``None``: the source itself, never decimated, and the full target);
    sigma: Gaussian kernel width as a fraction of the target's diameter;
    lam: weight of the relative varifold residual; time_steps: T (the path has
    T+1 points); max_iter: L-BFGS iterations at most; target_max_faces: at a
    full-resolution stage, the target may still be decimated to this many faces
    (a mesh much finer than sigma adds cost, not information; None: full target);
    source_max_faces: likewise, at a full-resolution stage the varifold term may see the
    endpoint through a decimated copy of the source with at most this many faces, its vertices
    interpolated (barycentric) from the endpoint's (the path and its energy stay on the full
    source; the result's residual is measured on the full endpoint).
    """

    max_faces: int | None
    sigma: float
    lam: float
    time_steps: int
    max_iter: int
    target_max_faces: int | None = None
    stop_residual: float | None = None  # also stop once the relative residual is this small
    rtol: float | None = None  # this stage's relative-decrease tolerance (None: the preset's)
    skip_below: int | None = None  # skip this stage when the source has fewer faces than this
    source_max_faces: int | None = None  # see the class doc
    #: prolong the previous stage's path onto this stage's (finer) mesh through the metric
    #: filter of prolong.py with this relative strength (None: barycentric interpolation)
    prolong_strength: float | None = None
    #: once the relative residual is at most ``fitted_residual`` (the endpoint is on the target),
    #: the stage stops on the looser relative decrease ``rtol_fitted`` (None: never)
    fitted_residual: float | None = None
    rtol_fitted: float | None = None
    #: with ``Preset.source_free``: this stage keeps the path's start where the previous stage left it
    #: (prolonged onto this stage's mesh) instead of optimising it (no varifold term to the source). Only
    #: after a stage that had the start free at a narrow kernel (0.10 in ``laa_sym2``): after the 0.25 stage
    #: alone the start stays 0.5-1.3 mm off the source (docs/ELASTIC.md §9, Session 8)
    fixed_start: bool = False


@dataclass(frozen=True)
class Preset:
    """Everything that determines a match result (and so the store's ``preset_key``)."""

    name: str
    coeffs: H2Coefficients
    stages: tuple
    kernel: str = "unoriented"
    sigma_n: float = 0.5
    dtype: str = "float32"
    rtol: float = 1e-5  # stop a stage when the objective improves by less than this, relatively
    history_size: int = 20
    align_sigma: float = 0.25  # varifold width (fraction of diameter) for rigid alignment
    align_iter: int = 30
    max_diameter_ratio: float = 8.0
    precondition: bool = False  # optimise in the metric's variables (precondition.py)
    align_tol: float = 1e-9  # L-BFGS tolerances of the rigid alignment's refinement
    align_starts: int = 1  # alignment candidates that each run the coarsest stages (the best goes on)
    #: a stage's kernel width is at least this many mean edge lengths of the meshes it matches
    #: (0: no floor). A kernel narrower than the triangles measures the triangulation, not the
    #: shape: the optimum then depends on how the faces of source and target interleave (a
    #: rigid motion of a coarse target changed the distance by 15 %, issue 13).
    sigma_min_edges: float = 0.0
    align_dtype: str = "float64"  # of the rigid alignment (float32 finds the same motions, ~20 % faster)
    #: the matching stages' kernel sums skip kernel values below exp(-kernel_cutoff^2) (varifold.kernel_sum;
    #: the reported residual always uses the default 4)
    kernel_cutoff: float = 4.0
    #: the path's start is free too: the stages add lam * Gamma(q_0, source) / <source, source> at the
    #: stage's relative width (of the *source's* diameter), so the source's triangulation may slide over
    #: the source (a reparametrisation) as the endpoint's does over the target (matching._objective)
    source_free: bool = False
    #: with several alignment starts (``align_starts``): after ``prune_after`` L-BFGS chunks (of 10
    #: iterations) of the first stage, drop a start whose objective is above ``prune_starts`` x the best
    #: start's then (None: every start runs the stage to its end). A start that is kept runs exactly as
    #: without pruning, so the result changes only if a dropped start would have won (session 11,
    #: docs/ELASTIC.md §9)
    prune_starts: float | None = None
    prune_after: int = 1
    #: likewise: keep at most this many starts (the lowest objectives after ``prune_after`` chunks; None: all),
    #: and also those whose objective is within ``prune_tie`` x the ``prune_keep``-th lowest (a near tie is not
    #: ranked: one chunk does not order starts a few per cent apart, docs/ELASTIC.md §9 Session 11)
    prune_keep: int | None = None
    prune_tie: float = 1.0
    #: a stage whose source mesh has more than this many vertices factors the metric preconditioner
    #: (``precondition``) through a fill-reducing sparse LDLᵀ (precondition._sparse_factor: the same change of
    #: variables up to an orthogonal matrix, built in 0.02 s instead of 0.7 s at 3k vertices) instead of the
    #: dense Cholesky (None: always dense). Session 12, docs/ELASTIC.md §9
    sparse_basis_above: int | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["stages"] = [asdict(s) if not isinstance(s, dict) else s for s in self.stages]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Preset":
        d = dict(d)
        d["coeffs"] = H2Coefficients.from_any(d.get("coeffs", {}))
        d["stages"] = tuple(s if isinstance(s, Stage) else Stage(**s) for s in d["stages"])
        return cls(**d)


#: Chosen by the grid search of benchmarks/bench_elastic_grid.py (docs/ELASTIC.md §7): the
#: best within/between-family distance ratio among the candidates tried, with a good fit.
_LAA_COEFFS = H2Coefficients(a0=0.01, a1=1.0, b1=5.0, c1=1.0, d1=0.1, a2=10.0)

#: The converging schedule of issue 13 (key 6f6d9472b222), kept as ``laa_v2``.
_LAA_V2_STAGES = (
    Stage(max_faces=500, sigma=0.25, lam=1e4, time_steps=2, max_iter=300, rtol=1e-3),
    Stage(max_faces=500, sigma=0.10, lam=1e5, time_steps=3, max_iter=200),
    Stage(max_faces=1000, sigma=0.05, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3, skip_below=1500),
    Stage(max_faces=2500, sigma=0.05, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3, skip_below=4000),
    Stage(max_faces=None, sigma=0.05, lam=1e5, time_steps=3, max_iter=100, target_max_faces=2000, rtol=2e-3),
)

#: the stages of ``laa_v3`` (key efc2c5bcc1e3), the default of sessions 4-5
_LAA_STAGES = (
    _LAA_V2_STAGES[0],
    Stage(max_faces=500, sigma=0.10, lam=1e5, time_steps=3, max_iter=200, rtol=1e-3),
    Stage(max_faces=1000, sigma=0.05, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3, skip_below=2500),
    Stage(max_faces=None, sigma=0.05, lam=1e5, time_steps=3, max_iter=100, target_max_faces=2000,
          source_max_faces=2000, rtol=2e-3),
)

#: strength of the prolongation filter (prolong.py: a mode with Laplace eigenvalue μ is damped by
#: 1 / (1 + s (μ ℓ²)²), ℓ the fine mesh's mean edge length); 0.13 damps the fine mesh's shortest
#: waves (μ ℓ² ≈ 10-40, the kinks of the interpolant) 14-200-fold, a wave of 10 edges by 2 % and
#: one of 20 edges by 0.1 %
_PROLONG_STRENGTH = 0.13

PRESETS: dict[str, Preset] = {
    # the default since session 6 (key aec9a1b2576e): laa_v3 with the displacements prolonged onto each
    # finer mesh through the metric low-pass filter of prolong.py, and the last stage stopping on a
    # relative decrease of 3e-3 once its residual is at most 0.01 (half the issue-13 target; above it
    # 2e-3, as laa_v3): 20-30 % faster at the same fit (docs/ELASTIC.md §9)
    "laa": Preset(
        name="laa",
        coeffs=_LAA_COEFFS,
        stages=_LAA_STAGES[:2] + (
            replace(_LAA_STAGES[2], prolong_strength=_PROLONG_STRENGTH),
            replace(_LAA_STAGES[3], prolong_strength=_PROLONG_STRENGTH, fitted_residual=0.01, rtol_fitted=3e-3),
        ),
        rtol=1e-4, precondition=True, align_tol=1e-6, align_starts=3, align_dtype="float32", sigma_min_edges=1.0,
    ),
    # converged matching (issue 13), faster: as laa_v2, with the alignment in float32, the second
    # stage stopping at the same relative decrease as the others, no 2500-face stage, the
    # 1000-face stage only for sources of 2500 faces or more (a 1k-vertex source goes from 500
    # faces to itself), the full-resolution stage's varifold on a 2000-face copy of the endpoint
    # (like the target), and kernels never narrower than the triangles (docs/ELASTIC.md §5, §7);
    # the default of sessions 4-5, kept to reproduce their results
    "laa_v3": Preset(
        name="laa_v3",
        coeffs=_LAA_COEFFS,
        stages=_LAA_STAGES,
        rtol=1e-4, precondition=True, align_tol=1e-6, align_starts=3, align_dtype="float32", sigma_min_edges=1.0,
    ),
    # metric-preconditioned L-BFGS, most iterations on the coarse levels, every stage stops on
    # its relative decrease (the caps are safety nets, not a budget); the default of session 3
    "laa_v2": Preset(
        name="laa_v2",
        coeffs=_LAA_COEFFS,
        stages=_LAA_V2_STAGES,
        rtol=1e-4, precondition=True, align_tol=1e-6, align_starts=3,
    ),
    # the production preset before issue 13 (key cddf3591eb34): capped at 50 + 30 + 15 iterations,
    # most pairs ended at the cap short of the target; kept to reproduce older results
    "laa_v1": Preset(
        name="laa_v1",
        coeffs=_LAA_COEFFS,
        stages=(
            Stage(max_faces=500, sigma=0.25, lam=1e4, time_steps=2, max_iter=50),
            Stage(max_faces=1500, sigma=0.10, lam=1e5, time_steps=3, max_iter=30),
            Stage(max_faces=None, sigma=0.05, lam=1e5, time_steps=3, max_iter=15, target_max_faces=2000),
        ),
        rtol=1e-4,
    ),
    "test": Preset(
        name="test",
        coeffs=_LAA_COEFFS,
        stages=(
            Stage(max_faces=300, sigma=0.25, lam=1e4, time_steps=2, max_iter=200, rtol=1e-3),
            Stage(max_faces=None, sigma=0.10, lam=1e5, time_steps=3, max_iter=150, rtol=1e-3),
        ),
        rtol=1e-4, precondition=True, align_starts=3,
        align_iter=15,
    ),
}


#: session 7 (docs/ELASTIC.md §9): ``laa`` with cheaper evaluations and a cheaper alignment, the same
#: schedule: the stages' kernel sums skip kernel values below exp(-9) (a cutoff of 3 kernel widths
#: instead of 4), and the rigid alignment refines its candidates for 15 + 7 iterations (30 + 15)
PRESETS["laa_s7"] = replace(PRESETS["laa"], name="laa_s7", align_iter=15, kernel_cutoff=3.0)
#: session 7, experimental: ``laa_s7`` with the source end free too (docs/ELASTIC.md §9)
PRESETS["laa_sym"] = replace(PRESETS["laa_s7"], name="laa_sym", source_free=True)
#: session 8 (docs/ELASTIC.md §9): ``laa_sym`` with the start free on the two 500-face stages only: the
#: full-resolution stage (and the 1000-face one of a source of 2,500 faces or more) keeps it where the 0.10
#: stage left it (``Stage.fixed_start``), so the fine meshes carry no varifold term to the source; the same
#: asymmetry and fit at ~80-85 % (1k) / ~75 % (3k) of its CPU. Optional, not the default
_SYM = PRESETS["laa_sym"].stages
PRESETS["laa_sym2"] = replace(PRESETS["laa_sym"], name="laa_sym2",
                              stages=_SYM[:2] + tuple(replace(s, fixed_start=True) for s in _SYM[2:]))

#: session 11 (docs/ELASTIC.md §9): ``laa_sym2`` with the alignment starts pruned after one L-BFGS chunk of stage 1:
#: a start above 1.5x the best one's objective then is dropped, and of the others the two best go on, with any
#: start within 5 % of the second best's (a near tie). A kept start runs bitwise as in ``laa_sym2``; on the 36
#: cohort pairs of seeds 5/23/71 and the 1k / 3k timing pairs no winner is dropped, so those distances are
#: ``laa_sym2``'s, at ~27 % fewer stage-1 evaluations on the cohort pairs (none on the timing pairs, whose three
#: starts are within 3 % after the first chunk). Optional, not the default
PRESETS["laa_sym3"] = replace(PRESETS["laa_sym2"], name="laa_sym3", prune_starts=1.5, prune_keep=2, prune_tie=1.05)

#: session 12 (docs/ELASTIC.md §9): ``laa_sym3`` with the preconditioner of a stage on more than 2,000 vertices
#: factored through a sparse LDLᵀ (the same change of variables up to an orthogonal matrix; ~0.7 s less at 3k
#: vertices, where the dense Cholesky of the last stage took that long). A source of up to 2,000 vertices is
#: matched exactly as with ``laa_sym3`` (bitwise: the 1k-1.2k cohorts and the known pairs); a larger one differs at
#: the last stage (round-off and the first L-BFGS step). Optional, not the default
PRESETS["laa_sym4"] = replace(PRESETS["laa_sym3"], name="laa_sym4", sparse_basis_above=2000)


def get_preset(name_or_dict="laa") -> Preset:
    """A :class:`Preset` from a name in :data:`PRESETS`, a dict (``Preset.to_dict()``), or a Preset."""
    if isinstance(name_or_dict, Preset):
        return name_or_dict
    if isinstance(name_or_dict, dict):
        base = name_or_dict.get("base")
        if base is not None:
            d = PRESETS[base].to_dict()
            d.update({k: v for k, v in name_or_dict.items() if k != "base"})
            d["name"] = name_or_dict.get("name", f"{base}*")
            return Preset.from_dict(d)
        return Preset.from_dict(name_or_dict)
    if isinstance(name_or_dict, str) and name_or_dict in PRESETS:
        return PRESETS[name_or_dict]
    raise ValueError(f"unknown elastic preset {name_or_dict!r}; use one of {', '.join(PRESETS)} or a dict")


def _without_defaults(obj) -> dict:
    """The fields of a dataclass instance whose value differs from the field's default."""
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if f.default is not MISSING and f.default == v:  # a field with a default, at its default
            continue
        out[f.name] = v
    return out


def preset_key(preset) -> str:
    """A stable short hash (12 hex digits) of everything in a preset that changes results.

    Fields at their default value are left out of the hash, so adding a new field whose
    default reproduces the old behaviour does not change the keys of existing results.
    """
    p = get_preset(preset)
    d = _without_defaults(p)
    d.pop("name", None)
    d["coeffs"] = asdict(p.coeffs)
    d["stages"] = [_without_defaults(s) for s in p.stages]
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


__all__ = ["Stage", "Preset", "PRESETS", "get_preset", "preset_key"]
