"""mask_to_mesh: analytic sphere in a rotated, anisotropic grid; watertight; bad masks."""
import numpy as np
import pytest
import SimpleITK as sitk

from laa_core.io.mesh_check import signed_volume
from laa_core.surface import SurfaceError, mask_to_mesh
from laa_core.surface.meshing import index_to_physical
from laa_core.surface.topology import is_watertight


def _sphere_mask(r=12.0, spacing=(0.7, 0.8, 1.1), theta=0.4, labels_value=1):
    n = [int(40 / s) for s in spacing]
    img = sitk.Image(n, sitk.sitkUInt8)
    img.SetSpacing(spacing)
    img.SetOrigin((10.0, -20.0, 5.0))
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    img.SetDirection(rot.ravel().tolist())
    centre = np.array(img.TransformContinuousIndexToPhysicalPoint((np.array(n) / 2).tolist()))
    z, y, x = np.meshgrid(*[np.arange(k) for k in n[::-1]], indexing="ij")
    p = index_to_physical(img, np.stack([x, y, z], -1).reshape(-1, 3))
    arr = (np.linalg.norm(p - centre, axis=1) <= r).reshape(z.shape).astype(np.uint8) * labels_value
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(img)
    return out, centre, r


def test_index_to_physical_matches_simpleitk():
    img, _, _ = _sphere_mask()
    ijk = np.array([[0, 0, 0], [3.5, 7.0, 2.25], [10, 20, 5]])
    ours = index_to_physical(img, ijk)
    ref = np.array([img.TransformContinuousIndexToPhysicalPoint(list(map(float, q))) for q in ijk])
    np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_sphere_volume_area_centre_in_physical_space():
    mask, centre, r = _sphere_mask()
    mesh = mask_to_mesh(mask, labels=(1,))
    assert is_watertight(mesh)
    assert signed_volume(mesh) > 0  # outward faces
    assert signed_volume(mesh) == pytest.approx(4 / 3 * np.pi * r ** 3, rel=0.03)
    assert mesh.area == pytest.approx(4 * np.pi * r ** 2, rel=0.04)
    # Physical frame: the sphere's centre and radius come out where SimpleITK puts them.
    np.testing.assert_allclose(mesh.verts.mean(axis=0), centre, atol=0.3)
    assert np.abs(np.linalg.norm(mesh.verts - centre, axis=1) - r).max() < 0.6
    mesh_check = pytest.importorskip("laa_core.io.mesh_check")
    _, report = mesh_check.check_mesh(mesh, repair=False)
    assert report.ok, report.problems
    assert report.n_boundary_loops == 0 and report.n_components == 1


def test_labels_select_and_mirrored_frame_keeps_outward_faces():
    mask, centre, r = _sphere_mask(spacing=(1.0, 1.0, 1.0), labels_value=2)
    flip = np.diag([1.0, -1.0, 1.0]) @ np.asarray(mask.GetDirection()).reshape(3, 3)
    mask.SetDirection(flip.ravel().tolist())
    mesh = mask_to_mesh(mask, labels=(1, 2))
    assert is_watertight(mesh)
    assert signed_volume(mesh) == pytest.approx(4 / 3 * np.pi * r ** 3, rel=0.04)
    with pytest.raises(SurfaceError, match="no voxel with label"):
        mask_to_mesh(mask, labels=(1,))


def test_empty_and_tiny_masks_are_refused():
    img = sitk.Image([20, 20, 20], sitk.sitkUInt8)
    with pytest.raises(SurfaceError, match="segment the scan"):
        mask_to_mesh(img)
    img[5, 5, 5] = 1
    with pytest.raises(SurfaceError, match="too small"):
        mask_to_mesh(img)
    with pytest.raises(SurfaceError, match="3D SimpleITK"):
        mask_to_mesh(np.zeros((4, 4, 4)))


def test_largest_component_only():
    mask, centre, r = _sphere_mask(spacing=(1.0, 1.0, 1.0), theta=0.0)
    arr = sitk.GetArrayFromImage(mask)
    arr[1:4, 1:4, 1:4] = 1  # a small separate blob
    m2 = sitk.GetImageFromArray(arr)
    m2.CopyInformation(mask)
    mesh = mask_to_mesh(m2)
    assert np.linalg.norm(mesh.verts - centre, axis=1).max() < r + 1.0
