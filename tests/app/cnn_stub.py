"""A stand-in CNN for GUI tests, run in the ProcessJob's worker process (importable there):
``segment_patient_thin_sheet`` is ``app.job_targets.segment_patient`` with a network that marks
a one-voxel thin sheet (1.2 mL, 34 mm across at the ``ball_project``'s spacing: past the
speck bound, under ``pipeline.MIN_ATRIUM_ML``), as the real CNN did on a heart mask imported as a CT."""
from __future__ import annotations


def thin_sheet(scan, **_kw):
    import numpy as np
    import SimpleITK as sitk

    arr = np.zeros(sitk.GetArrayViewFromImage(scan).shape, np.uint8)
    z, y, x = (s // 2 for s in arr.shape)
    arr[z, y - 10:y + 10, x - 10:x + 10] = 1
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(scan)
    return out


def segment_patient_thin_sheet(*args, **kwargs):
    import laa_core.segmentation as seg
    from app import job_targets

    seg.segment = thin_sheet
    return job_targets.segment_patient(*args, **kwargs)
