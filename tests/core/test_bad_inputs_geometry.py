"""Scans whose voxel grid is not orthogonal: a gantry-tilted DICOM series, a sheared NRRD/MHA,
a NIfTI with a sheared sform. Each is either resampled onto an orthogonal grid where the anatomy
stays where the file puts it (with a warning), or refused with a message that says why."""
from __future__ import annotations

import struct

import numpy as np
import pytest
import SimpleITK as sitk

from laa_core.io.scan import ScanError, load_scan, write_dicom_series

CENTRE = np.array([30.0, 30.0, 60.0])  # mm: the ball's centre in the untilted volume (x, y, z)


def _ball_image():
    """60 x 60 x 40 voxels of 1 x 1 x 2 mm: air (-1000) with a 10 mm ball of 400 HU at CENTRE."""
    z, y, x = np.mgrid[0:40, 0:60, 0:60]
    d = np.sqrt((x - CENTRE[0]) ** 2 + (y - CENTRE[1]) ** 2 + (2.0 * z - CENTRE[2]) ** 2)
    img = sitk.GetImageFromArray(np.where(d < 10.0, 400, -1000).astype(np.int16))
    img.SetSpacing((1.0, 1.0, 2.0))
    return img


def _centroid(img) -> np.ndarray:
    """The physical centroid (mm) of the voxels above 0 HU."""
    arr = sitk.GetArrayViewFromImage(img)
    idx = np.argwhere(arr > 0)[:, ::-1].astype(float)  # x, y, z indices
    pts = np.array([img.TransformContinuousIndexToPhysicalPoint(list(p)) for p in idx])
    return pts.mean(axis=0)


@pytest.mark.parametrize("tilt", [15.0, 30.0])
def test_a_gantry_tilted_series_is_resampled_where_its_slices_lie(tmp_path, tilt):
    # GDCM stacks the slices along their normal at the distance between positions: the tilted
    # series came out stretched (z voxels of 2.07 mm for 2 mm slices at 15 deg) and un-sheared, the
    # anatomy up to tan(tilt) x depth from where the scanner put it, without a word.
    import pydicom

    files = sorted(write_dicom_series(_ball_image(), tmp_path / "tilted"))
    t = np.tan(np.radians(tilt))
    for f in files:
        ds = pydicom.dcmread(f)
        pos = [float(v) for v in ds.ImagePositionPatient]
        pos[1] += t * pos[2]
        ds.ImagePositionPatient = [f"{v:.6f}" for v in pos]
        ds.GantryDetectorTilt = f"{tilt:g}"
        ds.save_as(f)
    scan = load_scan(tmp_path / "tilted")
    expected = CENTRE + np.array([0.0, t * CENTRE[2], 0.0])  # where the tilted slices put the ball
    assert np.linalg.norm(_centroid(scan.image) - expected) < 1.0, _centroid(scan.image)
    d = np.asarray(scan.image.GetDirection()).reshape(3, 3)
    assert np.allclose(d.T @ d, np.eye(3), atol=1e-6)
    assert scan.image.GetSpacing()[2] == pytest.approx(2.0, abs=1e-3)
    assert any(f"gantry tilt of {tilt:.1f} deg" in w and "resampled" in w for w in scan.meta["warnings"])


@pytest.mark.parametrize("suffix", [".mha", ".nrrd"])
def test_a_sheared_volume_file_is_resampled_with_a_warning(tmp_path, suffix):
    img = _ball_image()
    t = np.tan(np.radians(20.0))
    d = np.array([[1, 0, 0], [0, 1, t / np.hypot(1, t)], [0, 0, 1 / np.hypot(1, t)]])
    img.SetDirection(d.ravel().tolist())
    truth = _centroid(img)  # the file's geometry: where the ball is
    path = tmp_path / f"sheared{suffix}"
    sitk.WriteImage(img, str(path))
    scan = load_scan(path)
    assert np.linalg.norm(_centroid(scan.image) - truth) < 1.0
    dd = np.asarray(scan.image.GetDirection()).reshape(3, 3)
    assert np.allclose(dd.T @ dd, np.eye(3), atol=1e-6)
    assert any("sheared by 20.0 deg" in w for w in scan.meta["warnings"]), scan.meta["warnings"]


def _sheared_nifti(tmp_path, qform_code):
    img = _ball_image()
    path = tmp_path / f"sheared_q{qform_code}.nii"
    sitk.WriteImage(img, str(path))
    head = bytearray(path.read_bytes())
    srow = list(struct.unpack_from("<12f", head, 280))
    srow[6] = 0.4 * 2.0  # y += 0.4 z: a 22 deg shear
    struct.pack_into("<12f", head, 280, *srow)
    struct.pack_into("<hh", head, 252, qform_code, 1)
    path.write_bytes(bytes(head))
    return path


def test_a_nifti_with_only_a_sheared_sform_is_refused_saying_why(tmp_path):
    # Was: "the file is damaged or not a .nii image (ITK ERROR: ITK only supports orthonormal ...)".
    with pytest.raises(ScanError) as exc:
        load_scan(_sheared_nifti(tmp_path, qform_code=0))
    msg = str(exc.value)
    assert "voxel grid is sheared" in msg and "damaged" not in msg and "ITK" not in msg


def test_a_nifti_read_through_its_qform_beside_a_sheared_sform_warns(tmp_path):
    # ITK reads the qform and drops the sform's shear, saying so only on stderr.
    scan = load_scan(_sheared_nifti(tmp_path, qform_code=1))
    assert any("sheared sform" in w and "qform" in w for w in scan.meta["warnings"]), scan.meta["warnings"]
