"""The result of one elastic match: a plain record, importable without torch."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class MatchResult:
    """The result of :func:`match`.

    distance = sqrt(energy); energy: path energy E of the optimal path (float64 re-evaluation);
    varifold: relative varifold residual Γ(q_T, target)/<target,target> at the last stage's
    kernel width; iterations: L-BFGS iterations over all stages; seconds: wall time;
    path: (T+1, n, 3) float64 mm on the source's connectivity, in the target's frame;
    faces: (f, 3) the source's faces; energy_curve: E at every objective evaluation;
    params: preset, preset key, rigid motion, per-stage reports, warnings, ``fit``.
    fit_mean_mm, fit_p95_mm: how close the endpoint got to the target, as the symmetric
    surface distance between path[-1] and the target (mean and 95th percentile, mm;
    :func:`laa_core.elastic.fit.surface_distance`); :func:`poor_fit` says when it is too far.
    converged: the last stage stopped because the objective stopped decreasing (relative
    decrease per iteration below the preset's ``rtol``), not at its iteration cap.
    """

    distance: float
    energy: float
    varifold: float
    iterations: int
    seconds: float
    device: str
    converged: bool
    path: np.ndarray
    faces: np.ndarray
    energy_curve: list = field(default_factory=list)
    params: dict = field(default_factory=dict)
    fit_mean_mm: float = float("nan")
    fit_p95_mm: float = float("nan")

    def to_dict(self) -> dict:
        """JSON-safe dict of everything but the path and faces."""
        return {"distance": float(self.distance), "energy": float(self.energy), "varifold": float(self.varifold),
                "iterations": int(self.iterations), "seconds": float(self.seconds), "device": str(self.device),
                "converged": bool(self.converged), "energy_curve": [float(e) for e in self.energy_curve],
                "params": _json_safe(self.params), "fit_mean_mm": _json_safe(float(self.fit_mean_mm)),
                "fit_p95_mm": _json_safe(float(self.fit_p95_mm))}


#: a pair fits poorly when its endpoint is farther than this from the target (mean, fraction
#: of the target's diameter; 1 % is 0.5 mm for a 50 mm LAA) or its relative residual is larger
POOR_FIT_MEAN = 0.01
POOR_FIT_RESIDUAL = 0.02


def poor_fit(result) -> str | None:
    """Why a match's endpoint did not reach its target, or None when it did.

    result: a :class:`MatchResult` or its dict (``to_dict()``, or a stored pair row with
    ``varifold`` and ``params``). Uses ``params["fit"]`` (mean_mm, p95_mm) and
    ``params["target_diameter_mm"]``; results without a fit record (older ones) give None.
    """
    get = result.get if isinstance(result, dict) else (lambda k, d=None: getattr(result, k, d))
    params = get("params") or {}
    fit = params.get("fit") or {}
    mean, diam, res = fit.get("mean_mm"), params.get("target_diameter_mm"), get("varifold")
    reasons = []
    if mean is not None and diam and math.isfinite(float(mean)) and float(mean) > POOR_FIT_MEAN * float(diam):
        reasons.append(f"endpoint {float(mean):.2f} mm from the target (mean; p95 {float(fit.get('p95_mm') or 0):.2f} mm)")
    if res is not None and math.isfinite(float(res)) and float(res) > POOR_FIT_RESIDUAL:
        reasons.append(f"relative residual {float(res):.3f}")
    if mean is not None and not math.isfinite(float(mean)):
        reasons.append("no endpoint distance (non-finite path)")
    return "; ".join(reasons) or None


def _json_safe(x):
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def describe_fit(result) -> str:
    """One line on how close a match's endpoint got to its target, for people.

    e.g. "endpoint 0.05 mm from the target (mean; p95 0.21 mm), residual 0.002"; prefixed
    with "poor fit: " when :func:`poor_fit` says so; "" when the result has no fit record.
    """
    get = result.get if isinstance(result, dict) else (lambda k, d=None: getattr(result, k, d))
    fit = (get("params") or {}).get("fit") or {}
    mean, p95, res = fit.get("mean_mm"), fit.get("p95_mm"), get("varifold")
    if mean is None or not math.isfinite(float(mean)):
        return ""
    text = f"endpoint {float(mean):.2f} mm from the target (mean; p95 {float(p95 or 0):.2f} mm)"
    if res is not None and math.isfinite(float(res)):
        text += f", residual {float(res):.3f}"
    return ("poor fit: " + text) if poor_fit(result) else text
