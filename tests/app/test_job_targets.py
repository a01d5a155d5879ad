"""The worker-process targets (``app.job_targets``) called in this process, without Qt: a cancel
that lands after the CNN's last window but before its mask is stored stores nothing."""
from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from app import job_targets
from app.cancel_gate import CancelGate
from laa_core.cohort.store import Project


def _project(root):
    arr = np.zeros((20, 24, 24), np.int16)
    arr[5:15, 6:18, 6:18] = 400
    image = sitk.GetImageFromArray(arr)
    image.SetSpacing((2.0, 2.0, 2.0))  # the cube: 11.5 mL, above pipeline.MIN_ATRIUM_ML
    old = sitk.GetImageFromArray((arr > 0).astype(np.uint8))
    old.CopyInformation(image)
    pr = Project.create(root)
    pr.add_patient(patient_id="S1", scan=image)
    pr.set_mask("S1", "model", old)
    pr.close()
    return image, sitk.GetArrayFromImage(old)


def test_segment_patient_stores_nothing_after_a_late_cancel_and_stores_without_one(tmp_path, monkeypatch):
    import laa_core.segmentation as seg

    image, old = _project(tmp_path / "p")
    gate = CancelGate()

    def network(scan, cancel=None, **_kw):      # the CNN's last window done: the cancel comes now
        assert cancel is gate
        gate.request()
        return sitk.Cast(scan > 100, sitk.sitkUInt8) * 2    # an atrium (all 2s: refused as no atrium)

    monkeypatch.setattr(seg, "segment", network)
    assert job_targets.segment_patient(str(tmp_path / "p"), "S1", cancel=gate) == {"cancelled": True}
    with Project.open(tmp_path / "p") as pr:
        assert np.array_equal(sitk.GetArrayFromImage(pr.get_mask("S1", "model")), old)
        assert pr.check() == []

    fresh = CancelGate()
    monkeypatch.setattr(seg, "segment", lambda scan, **_kw: sitk.Cast(scan > 100, sitk.sitkUInt8) * 2)
    out = job_targets.segment_patient(str(tmp_path / "p"), "S1", cancel=fresh)
    assert fresh.committed.is_set() and out["laa_ml"] == 10 * 12 * 12 * 8 / 1000.0 and out["atrium_ml"] == 0
    with Project.open(tmp_path / "p") as pr:
        assert sitk.GetArrayFromImage(pr.get_mask("S1", "model")).max() == 2


def test_segment_patient_progress_never_goes_back(tmp_path, monkeypatch):
    """The Jobs dock showed 2 % 'loading the network', then 0 % 'resampling to 2 mm' (the CNN's own
    first report) on the real CT."""
    import laa_core.segmentation as seg

    _project(tmp_path / "p")

    def network(scan, progress=None, **_kw):
        for f, msg in ((0.0, "resampling to 2 mm"), (0.5, "window 1/2"), (1.0, "done")):
            progress(f, msg)
        return sitk.Cast(scan > 100, sitk.sitkUInt8)

    monkeypatch.setattr(seg, "segment", network)
    seen = []
    job_targets.segment_patient(str(tmp_path / "p"), "S1", progress=lambda f, m: seen.append((f, m)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[0] == 0.02 and fractions[-1] == 1.0, seen
    assert [m for _, m in seen] == ["loading the network", "resampling to 2 mm", "window 1/2", "done"]


def test_segment_patient_refuses_an_atrium_under_10_ml_and_stores_nothing(tmp_path, monkeypatch):
    """The GUI's Run CNN stored any mask as 'model' for review; import-ct refused a CNN atrium under
    10 mL (pipeline.MIN_ATRIUM_ML). Both use pipeline.check_cnn_labels now."""
    import pytest

    import laa_core.segmentation as seg
    from laa_core.pipeline import MIN_ATRIUM_ML, PipelineError
    from tests.app.cnn_stub import thin_sheet

    _image, old = _project(tmp_path / "p")
    monkeypatch.setattr(seg, "segment", thin_sheet)       # 1 x 20 x 20 voxels of 8 mm3: 3.2 mL
    gate = CancelGate()
    with pytest.raises(PipelineError) as err:
        job_targets.segment_patient(str(tmp_path / "p"), "S1", cancel=gate)
    text = str(err.value)
    assert "patient S1's scan" in text and "marks only 3.2 mL" in text and "40-200 mL" in text, text
    assert "Hounsfield" in text and "0..400" in text, text    # the scan's own HU warning
    assert MIN_ATRIUM_ML == 10.0 and not gate.committed.is_set()
    with Project.open(tmp_path / "p") as pr:
        assert np.array_equal(sitk.GetArrayFromImage(pr.get_mask("S1", "model")), old)
