"""The LAA measurements shown by the GUI, the CLI and the reports: one table.

Keys are those of :func:`laa_core.surface.measure_laa`. No imports, so that any
layer (the window at start-up included) can use it for free.
"""
from __future__ import annotations

#: (label, key, unit, decimals) of the measurements shown, in order.
MEASUREMENTS = (
    ("Ostium minimum diameter", "ostium_dmin_mm", "mm", 1),
    ("Ostium maximum diameter", "ostium_dmax_mm", "mm", 1),
    ("Ostium equivalent diameter", "ostium_deq_mm", "mm", 1),
    ("Ostium perimeter", "ostium_perimeter_mm", "mm", 1),
    ("Ostium area", "ostium_area_mm2", "mm²", 1),
    ("LAA depth", "depth_mm", "mm", 1),
    ("LAA volume", "volume_ml", "mL", 2),
    ("LAA wall area", "surface_area_mm2", "mm²", 1),
)


def format_measurements(m: dict | None) -> list[tuple[str, str]]:
    """``[(label, "value unit")]`` for the measurements of the table present in ``m``."""
    return [(label, f"{float(m[key]):.{nd}f} {unit}")
            for label, key, unit, nd in MEASUREMENTS if m and m.get(key) is not None]
