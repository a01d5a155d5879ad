"""The CT resliced at the ostium plane, for checking it against the image (oblique MPR).

:func:`ostium_slices` gives three images through the plane's origin: the plane itself
(where the Coumadin ridge and the ostium outline are seen) and two slices orthogonal to
it that contain its normal (the LAA's long axis), each with the atrium surface's contour
in that slice and the plane's trace. Plain arrays (HU, mm), no Qt.
"""
from __future__ import annotations

import numpy as np

from laa_core.io.mesh import TriMesh
from laa_core.surface.plane import Plane, section_loops

#: Names of the three slices, in order.
SLICE_NAMES = ("in the plane", "along the axis (1)", "along the axis (2)")


def _image_arrays(image):
    import SimpleITK as sitk

    arr = sitk.GetArrayViewFromImage(image)  # (z, y, x)
    origin = np.asarray(image.GetOrigin(), float)
    spacing = np.asarray(image.GetSpacing(), float)
    direction = np.asarray(image.GetDirection(), float).reshape(3, 3)
    return arr, origin, spacing, direction


def sample_plane(image, centre, u, v, half_mm: float = 40.0, pixel_mm: float = 0.5,
                 outside: float = -1024.0) -> np.ndarray:
    """The image resampled (trilinear) on the square of half-width ``half_mm`` around
    ``centre`` (3,) mm spanned by the unit vectors ``u`` (columns) and ``v`` (rows, upward):
    an (n, n) float array, row 0 at ``+v`` (top), HU; ``outside`` beyond the scan."""
    from scipy.ndimage import map_coordinates

    arr, origin, spacing, direction = _image_arrays(image)
    n = int(round(2 * half_mm / pixel_mm)) + 1
    t = (np.arange(n) - (n - 1) / 2.0) * pixel_mm
    cols, rows = np.meshgrid(t, -t)  # rows: top is +v
    pts = (np.asarray(centre, float)[None, None] + cols[..., None] * np.asarray(u, float)
           + rows[..., None] * np.asarray(v, float))
    # physical = origin + direction @ (index * spacing)  ->  index = direction^T (p - o) / spacing
    idx = ((pts.reshape(-1, 3) - origin) @ direction) / spacing  # (x, y, z) continuous indices
    coords = idx[:, ::-1].T  # (z, y, x)
    out = map_coordinates(np.asarray(arr, dtype=np.float32), coords, order=1, mode="constant", cval=outside)
    return out.reshape(n, n)


def ostium_slices(image, atrium: TriMesh | None, origin, normal, half_mm: float = 40.0,
                  pixel_mm: float = 0.5) -> list[dict]:
    """The three oblique slices at the plane (``origin`` (3,) mm, unit ``normal`` (3,)).

    Each dict: ``name``, ``image`` (n, n) HU (row 0 on top), ``u``, ``v`` (3,) the world
    directions of its columns and rows (up), ``centre`` (3,), ``half_mm``, ``pixel_mm``,
    ``contours`` (list of (k, 2) mm polylines of the atrium surface in the slice, in slice
    coordinates (u, v) from the centre) and ``trace`` (list of ((u0, v0), (u1, v1)) mm
    segments: where the ostium plane cuts the slice; empty for the plane's own slice).
    """
    pl = Plane(origin, normal)
    a, b = pl.basis()
    n = pl.normal
    frames = [(a, b), (a, n), (b, n)]
    out = []
    for name, (u, v) in zip(SLICE_NAMES, frames):
        img = sample_plane(image, pl.origin, u, v, half_mm, pixel_mm) if image is not None else None
        contours = []
        if atrium is not None:
            cut = Plane(pl.origin, np.cross(u, v))
            for loop in section_loops(atrium, cut):
                d = loop - pl.origin
                p2 = np.stack([d @ u, d @ v], axis=1)
                if np.any(np.abs(p2) <= half_mm):
                    contours.append(p2)
        trace = [] if name == SLICE_NAMES[0] else [((-half_mm, 0.0), (half_mm, 0.0))]
        out.append({"name": name, "image": img, "u": u, "v": v, "centre": pl.origin.copy(),
                    "half_mm": float(half_mm), "pixel_mm": float(pixel_mm), "contours": contours,
                    "trace": trace})
    return out
