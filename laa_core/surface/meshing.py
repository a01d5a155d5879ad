"""Segmentation -> atrium surface: flying edges in physical (LPS mm) coordinates.

The surface is extracted in voxel-index space, mapped to physical space with the
image's origin, spacing and direction matrix, smoothed with a volume-keeping
windowed-sinc filter, decimated, and reduced to its largest connected component.
"""
from __future__ import annotations

import logging

import numpy as np

from laa_core.io.mesh import TriMesh
from laa_core.io.mesh_check import largest_component, signed_volume
from laa_core.surface.errors import SurfaceError
from laa_core.surface.topology import compact, is_watertight

log = logging.getLogger(__name__)


def index_to_physical(image, ijk: np.ndarray) -> np.ndarray:
    """Continuous voxel indices ``ijk`` (n, 3) (x, y, z order, as SimpleITK) -> points (n, 3) mm."""
    origin = np.asarray(image.GetOrigin(), dtype=np.float64)
    spacing = np.asarray(image.GetSpacing(), dtype=np.float64)
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(3, 3)
    return origin + (np.asarray(ijk, dtype=np.float64) * spacing) @ direction.T


def binary_isosurface(binary: np.ndarray, step: float = 1.0) -> pv.PolyData:
    """The 0.5 iso-surface (flying edges) of a binary ``(z, y, x)`` array, in voxel-index
    coordinates ``(x, y, z)`` of a grid sampled every ``step`` voxels. The array is padded by
    one sample so that objects touching its border still close."""
    import pyvista as pv
    import vtk

    binary = np.pad(np.asarray(binary, dtype=np.float32), 1)
    img = pv.ImageData(dimensions=binary.shape[::-1], spacing=(step, step, step),
                       origin=(-step, -step, -step))
    img.point_data["m"] = binary.ravel(order="C")  # x fastest, matching VTK ordering
    fe = vtk.vtkFlyingEdges3D()
    fe.SetInputData(img)
    fe.SetValue(0, 0.5)
    fe.ComputeNormalsOff()
    fe.ComputeGradientsOff()
    fe.ComputeScalarsOff()
    fe.Update()
    return pv.wrap(fe.GetOutput())


def mask_to_mesh(mask_image, labels=(1, 2), smoothing_iterations: int = 20, passband: float = 0.05,
                 target_faces: int | None = None) -> TriMesh:
    """The closed surface of the voxels whose label is in ``labels``.

    ``mask_image``: a 3D ``SimpleITK.Image`` of integer labels (e.g. 0 background,
    1 atrial body, 2 appendage) with its physical geometry. Returns a watertight,
    edge-manifold :class:`TriMesh` in mm (the image's physical frame, LPS for
    DICOM/NIfTI read by SimpleITK), outward-oriented faces.

    ``target_faces``: decimate to about this many triangles (default: keep the
    mean edge length near the largest voxel spacing, at most 60k faces).
    Raises :class:`SurfaceError` for an empty mask or one that gives no surface.
    """
    import SimpleITK as sitk
    import pyvista as pv
    import vtk

    if not isinstance(mask_image, sitk.Image) or mask_image.GetDimension() != 3:
        raise SurfaceError("mask_to_mesh needs a 3D SimpleITK label image")
    arr = sitk.GetArrayViewFromImage(mask_image)  # (z, y, x)
    binary = np.isin(arr, np.asarray(labels)).astype(np.float32)
    n_vox = int(binary.sum())
    if n_vox == 0:
        raise SurfaceError(f"the segmentation has no voxel with label {tuple(labels)}: "
                           "segment the scan (or paint the atrium) before making a surface")
    if n_vox < 8:
        raise SurfaceError(f"the segmentation has only {n_vox} voxels with label {tuple(labels)}: "
                           "too small for a surface")
    surf = binary_isosurface(binary)
    if surf.n_cells == 0:
        raise SurfaceError("the segmentation gave no surface")
    surf = surf.clean()
    mesh = largest_component(TriMesh.from_pyvista(surf))

    # Into physical space before smoothing/decimating so anisotropic voxels are handled in mm.
    mesh = TriMesh(index_to_physical(mask_image, mesh.verts), mesh.faces)
    direction = np.asarray(mask_image.GetDirection()).reshape(3, 3)
    if np.linalg.det(direction) < 0:  # a mirrored frame flips the orientation
        mesh = TriMesh(mesh.verts, mesh.faces[:, ::-1])

    poly = mesh.to_pyvista()
    sm = vtk.vtkWindowedSincPolyDataFilter()
    sm.SetInputData(poly)
    sm.SetNumberOfIterations(int(smoothing_iterations))
    sm.SetPassBand(float(passband))
    sm.BoundarySmoothingOff()
    sm.FeatureEdgeSmoothingOff()
    sm.NonManifoldSmoothingOn()
    sm.NormalizeCoordinatesOn()
    sm.Update()
    smoothed = TriMesh.from_pyvista(sm.GetOutput())

    spacing = np.asarray(mask_image.GetSpacing())
    if target_faces is None:
        # Mean edge near the coarsest voxel size: faces ~ 2 * area / (sqrt(3)/4 * h^2) / 2.
        h = float(max(spacing.max(), 0.7))
        target_faces = int(min(60000, max(2000, 2.3 * smoothed.area / (h * h))))
    result = smoothed
    if smoothed.n_faces > 1.2 * target_faces:
        decimated = decimate(smoothed, target_faces)
        if is_watertight(decimated):
            result = decimated
        else:
            log.info("decimation broke watertightness; keeping the undecimated surface")
    result = compact(result)
    if not is_watertight(result):
        raise SurfaceError("the segmentation's surface is not closed and manifold; "
                           "clean the mask (fill holes, keep the largest region) and retry")
    if signed_volume(result) < 0:
        result = TriMesh(result.verts, result.faces[:, ::-1])
    result.meta["source"] = "mask_to_mesh"
    result.meta["labels"] = [int(x) for x in labels]
    return result


def apex_from_labels(mask_image, body_label: int = 1, laa_label: int = 2, min_voxels: int = 20):
    """The LAA apex suggested by a segmentation that labels the appendage: (3,) mm or None.

    The appendage voxel farthest (Euclidean, mm) from every atrial-body voxel, mapped to
    physical coordinates. None when the mask has fewer than ``min_voxels`` appendage voxels
    or no body voxel (then the apex is found from the surface's shape).
    """
    import SimpleITK as sitk
    from scipy.ndimage import distance_transform_edt

    arr = sitk.GetArrayViewFromImage(mask_image)
    laa = arr == laa_label
    body = arr == body_label
    if laa.sum() < min_voxels or not body.any():
        return None
    sp = np.asarray(mask_image.GetSpacing(), dtype=np.float64)[::-1]  # (z, y, x)
    dist = distance_transform_edt(~body, sampling=sp)
    dist[~laa] = -1.0
    k = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return index_to_physical(mask_image, np.array([k[::-1]], dtype=np.float64))[0]


def label_points(mask_image, label: int = 2, max_points: int = 20000) -> np.ndarray:
    """Physical centres (k, 3) mm of the voxels of ``label`` (the appendage), at most
    ``max_points`` of them (evenly thinned). Empty (0, 3) when there are none."""
    import SimpleITK as sitk

    idx = np.argwhere(sitk.GetArrayViewFromImage(mask_image) == label)[:, ::-1]
    if len(idx) > max_points:
        idx = idx[:: int(np.ceil(len(idx) / max_points))]
    if not len(idx):
        return np.zeros((0, 3))
    return index_to_physical(mask_image, idx.astype(np.float64))


def decimate(mesh: TriMesh, target_faces: int) -> TriMesh:
    """``mesh`` reduced to about ``target_faces`` triangles (VTK quadric decimation, volume
    preserving), its largest connected component; unchanged when it has no more faces."""
    import pyvista as pv
    import vtk

    if mesh.n_faces <= target_faces:
        return mesh
    dec = vtk.vtkQuadricDecimation()
    dec.SetInputData(mesh.to_pyvista())
    dec.SetTargetReduction(1.0 - target_faces / mesh.n_faces)
    dec.VolumePreservationOn()
    dec.Update()
    return largest_component(TriMesh.from_pyvista(pv.wrap(dec.GetOutput()).clean()))

