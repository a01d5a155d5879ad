"""A cheap surface of a label mask while it is being reviewed (before it is accepted).

``mask_preview(mask, image)`` samples the mask on a coarse grid (every ``step``-th voxel
along each axis, ``step`` chosen so the coarse grid has at most ``max_voxels``) and runs
flying edges once per label: no smoothing, no decimation, no topology checks. It is a
picture of the mask as it is now, not the atrium surface that ``accept_mask`` stores
(``laa_core.surface.mask_to_mesh``).
"""
from __future__ import annotations

import numpy as np

from laa_core.io.mesh import TriMesh
from laa_core.surface.meshing import binary_isosurface, index_to_physical


def preview_step(shape, max_voxels: int = 1_000_000) -> int:
    """The smallest stride (>= 1) that leaves at most ``max_voxels`` of a grid of ``shape``."""
    n = float(np.prod(shape))
    step = 1
    while n / step ** 3 > max_voxels:
        step += 1
    return step


def mask_preview(mask: np.ndarray, image, labels=(1, 2), step: int | None = None,
                 max_voxels: int = 1_000_000) -> dict[int, TriMesh]:
    """Coarse surfaces of the labels of ``mask``, in the physical frame of ``image`` (mm).

    ``mask``: (z, y, x) integer labels, the array of ``image``'s grid (``image`` a SimpleITK
    image: its origin, spacing and direction place the surface). Returns ``{label: TriMesh}``
    for each label of ``labels`` that has a surface on the coarse grid (a label with no
    voxel there is left out). The triangles are outward-oriented in index space.
    """
    mask = np.asarray(mask)
    if mask.ndim != 3:
        raise ValueError(f"mask_preview needs a 3-D (z, y, x) mask, got shape {mask.shape}")
    size = image.GetSize()
    if tuple(mask.shape) != tuple(size[::-1]):
        raise ValueError(f"mask shape {mask.shape} differs from the image grid {tuple(size[::-1])}")
    s = int(step or preview_step(mask.shape, max_voxels))
    coarse = mask[::s, ::s, ::s]
    out = {}
    for label in labels:
        binary = coarse == label
        if not binary.any():
            continue
        surf = binary_isosurface(binary, step=s)
        if surf.n_cells == 0:
            continue
        mesh = TriMesh.from_pyvista(surf)
        out[int(label)] = TriMesh(index_to_physical(image, mesh.verts), mesh.faces)
    return out
