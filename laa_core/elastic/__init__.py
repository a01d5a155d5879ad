"""Elastic shape distances between LAA surfaces: the H2 metric, varifold, relaxed matching.

Public API (docs/CONTRACTS.md "Elastic engine"): :func:`match`, :class:`MatchResult`,
:func:`get_preset`, :data:`PRESETS`, :func:`preset_key`, :class:`MatchCancelled`; and
the lower-level functions over tensors :func:`h2_metric`, :func:`h2_terms`,
:func:`path_energy`, :func:`varifold_distance`, :func:`kernel_sum`.

Names are imported on first use: ``from laa_core.elastic import preset_key`` does not
load torch (a few seconds at start-up), ``match`` does.
"""
from laa_core._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "ElasticInputError": "errors", "MatchCancelled": "errors", "UnitsMismatchError": "errors",
    "H2Coefficients": "presets", "PRESETS": "presets", "Preset": "presets", "Stage": "presets",
    "get_preset": "presets", "preset_key": "presets",
    "h2_metric": "metric", "h2_terms": "metric", "path_energy": "metric",
    "face_features": "varifold", "kernel_sum": "varifold", "varifold_distance": "varifold",
    "MatchResult": "matching", "match": "matching", "validate_mesh": "matching",
    "rigid_align": "align",
})
