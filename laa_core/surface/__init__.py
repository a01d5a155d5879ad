"""From a segmentation or an atrium surface to the clipped LAA mesh.

- :func:`mask_to_mesh`: label image -> watertight atrium surface (mm, LPS).
- :func:`propose_plane`: atrium surface -> ostium :class:`Plane` (normal into the LAA).
- :func:`clip_laa`: atrium + plane -> open, re-meshed LAA surface (one boundary loop).
- :func:`measure_laa`: LAA + plane -> ostium area/perimeter/diameters, depth, volume.

Names are imported on first use (``laa_core._lazy``): importing the package does not
load VTK or pymeshlab.
"""
from __future__ import annotations

from laa_core._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "ClipError": "errors", "SurfaceError": "errors", "Plane": "plane",
    "mask_to_mesh": "meshing", "propose_plane": "ostium", "find_apex": "ostium",
    "clip_laa": "clip", "measure_laa": "measure",
})
