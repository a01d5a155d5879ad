"""The shipped network on held-out phantoms and on the real CT; geometry, errors, CLI, a training smoke step."""
from __future__ import annotations

import json

import numpy as np
import pytest
import SimpleITK as sitk

from laa_core.segmentation.inference import (SegmentationCancelled, SegmentationError, segment,
                                             weights_path)
from laa_core.segmentation.phantoms import make_phantom
from laa_core.segmentation.training import VALIDATION_SEED0, dice

pytestmark = pytest.mark.skipif(not weights_path().is_file(), reason="no shipped weights")


@pytest.fixture(scope="module")
def phantom():
    """A held-out synthetic phantom (seed never used in training), 1.5 mm, 120 mm field of view."""
    return make_phantom(VALIDATION_SEED0 + 500, spacing=1.5, shape=(80, 80, 80), source="synthetic")


def test_dice_on_held_out_phantom(phantom):
    img, lab, _ = phantom
    pred = segment(img)
    p, t = sitk.GetArrayFromImage(pred), sitk.GetArrayFromImage(lab)
    assert dice(p > 0, t > 0) >= 0.9
    # one connected atrium
    from scipy import ndimage

    assert ndimage.label(p > 0, structure=np.ones((3, 3, 3)))[1] == 1


def test_output_geometry_matches_input_for_any_direction(phantom):
    img, lab, _ = phantom
    # the same voxels described with flipped axes (a RAS-style NIfTI): same anatomy in mm
    flipped = sitk.Flip(img, [True, True, False])
    flipped_truth = sitk.Flip(lab, [True, True, False])
    assert flipped.GetDirection() != img.GetDirection()
    pred = segment(flipped)
    assert pred.GetSize() == flipped.GetSize() and pred.GetPixelID() == sitk.sitkUInt8
    np.testing.assert_allclose(pred.GetOrigin(), flipped.GetOrigin())
    np.testing.assert_allclose(pred.GetDirection(), flipped.GetDirection())
    assert dice(sitk.GetArrayFromImage(pred) > 0, sitk.GetArrayFromImage(flipped_truth) > 0) >= 0.9


def test_bad_input_progress_and_cancel(phantom):
    img, _, _ = phantom
    with pytest.raises(SegmentationError, match="3-D"):
        segment(sitk.Image(64, 64, sitk.sitkInt16))
    with pytest.raises(SegmentationError, match="covers only"):
        segment(sitk.Image(64, 64, 3, sitk.sitkInt16))
    with pytest.raises(SegmentationError, match="weights"):
        segment(img, weights="/nonexistent/la.pt")
    seen = []
    segment(img, progress=lambda f, m: seen.append(f))
    assert seen[-1] == 1.0 and seen == sorted(seen)
    with pytest.raises(SegmentationCancelled):
        segment(img, cancel=lambda: True)


def test_real_ct_atrium_inside_heart_not_in_pulmonary_artery(shared_data, artifacts):
    from benchmarks.bench_segment_real_ct import overlay_png, real_ct_report

    from laa_core.io.scan import load_scan

    ctdir = shared_data / "ct"
    ct = load_scan(ctdir / "cta_heart_crop.nii.gz").image
    heart = sitk.ReadImage(str(ctdir / "cta_heart_crop_heart_mask.nii.gz"))
    pa = sitk.ReadImage(str(ctdir / "cta_heart_crop_pulmonary_artery_mask.nii.gz"))
    mask = segment(ct)
    rep = real_ct_report(ct, mask, heart, pa)
    overlay_png(ct, mask, artifacts / "segment_real_ct.png", heart, pa, title=json.dumps(rep))
    assert 30 <= rep["atrium_ml"] <= 200, rep
    # The heart mask is TotalSegmentator's "heart" class, without its "atrial_appendage_left"
    # and "pulmonary_vein" classes: the atrial body must lie in it, up to (a) two 1.5 mm voxels
    # of boundary disagreement between two segmentations and (b) the pulmonary-vein stubs we keep
    # and that class leaves out: four veins of ~15 mm diameter over ~10 mm are ~7 mL of a ~80 mL
    # atrium, so at most 10 % of the body may lie further out (measured 95.1 %). Strictly inside:
    # also half a 1.5 mm voxel layer over ~100 cm² of wall (~7.5 mL, ~10 %) may disagree, so at
    # least 80 % (measured 88.1 %). The appendage lies outside it (the network labels the real
    # appendage, anterolateral under the left pulmonary artery: benchmarks/results/segment_real_ct.png).
    assert rep["body_within_3mm_of_heart_fraction"] >= 0.90, rep
    assert rep["body_inside_heart_fraction"] >= 0.80, rep
    assert 2.0 <= rep["appendage_ml"] <= 20.0, rep
    assert rep["appendage_outside_heart_fraction"] >= 0.7, rep
    # tolerance: 1 mL of boundary voxels where the resampled PA mask touches the LA roof
    assert rep["pa_overlap_voxels"] * 1.5 ** 3 / 1000 <= 1.0, rep


def test_import_ct_of_the_real_scan_clips_the_labelled_appendage(shared_data, tmp_path):
    """Real CT -> CNN -> mesh -> the plane proposed from the appendage label's tip -> an LAA
    whose measurements are in the clinical range and which holds the labelled appendage."""
    from laa_core.io.mesh_check import boundary_loops
    from laa_core.pipeline import import_ct
    from laa_core.cohort.store import Project

    out = import_ct(tmp_path / "proj", shared_data / "ct" / "cta_heart_crop.nii.gz", "CT-1")
    assert out["apex_source"] == "appendage label", out
    m = out["measurements"]
    assert 10 <= m["ostium_dmin_mm"] <= m["ostium_dmax_mm"] <= 40, m
    assert 0.5 <= m["volume_ml"] <= 15, m
    with Project.open(tmp_path / "proj") as p:
        laa = p.get_mesh("CT-1", "laa")
        plane = p.get_plane("CT-1")
        mask = p.get_mask("CT-1", "model")
    assert len(boundary_loops(laa)) == 1
    # the clipped LAA is the labelled appendage: its surface lies along the label-2 region
    # (the proposal puts the ostium at a neck ~6 mm distal of where the label starts, so
    # the clipped LAA is smaller than the label: 1.9 vs 5.0 mL)
    from scipy import ndimage

    lab = sitk.GetArrayFromImage(mask)
    sp = np.asarray(mask.GetSpacing())[::-1]
    near = ndimage.distance_transform_edt(lab != 2, sampling=sp) <= 3.0
    idx = np.array([mask.TransformPhysicalPointToIndex(tuple(map(float, v))) for v in laa.verts])[:, ::-1]
    idx = np.clip(idx, 0, np.array(lab.shape) - 1)
    assert np.mean(near[tuple(idx.T)]) >= 0.8
    side = (laa.verts - np.asarray(plane["origin"])) @ np.asarray(plane["normal"])
    assert np.all(side >= -1.0)


def test_cli_segment_writes_mask(tmp_path, phantom, capsys):
    """The command writes the network's labels on the scan's grid, and reports their volumes."""
    from laa_core.cli import main

    img, lab, _ = phantom
    sitk.WriteImage(img, str(tmp_path / "ct.nii.gz"))
    capsys.readouterr()
    rc = main(["segment", str(tmp_path / "ct.nii.gz"), "--out", str(tmp_path / "m.nii.gz"), "--quiet"])
    assert rc == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    m = sitk.ReadImage(str(tmp_path / "m.nii.gz"))
    assert m.GetSize() == img.GetSize() and m.GetPixelID() == sitk.sitkUInt8
    np.testing.assert_allclose(m.GetOrigin(), img.GetOrigin())
    np.testing.assert_allclose(m.GetSpacing(), img.GetSpacing())
    np.testing.assert_allclose(m.GetDirection(), img.GetDirection())
    a, t = sitk.GetArrayFromImage(m), sitk.GetArrayFromImage(lab)
    assert set(np.unique(a).tolist()) == {0, 1, 2}            # background, atrial body, appendage
    # the same requirement as the library call on held-out phantoms (test_dice_on_held_out_phantom)
    assert dice(a > 0, t > 0) >= 0.9
    # the appendage label: two experts agree at ~93 % Dice (CLINICAL.md); 0.8 leaves room for the
    # 1.5 mm grid, a network that misses or mislabels the appendage scores below 0.5
    assert dice(a == 2, t == 2) >= 0.8
    vox_ml = float(np.prod(m.GetSpacing())) / 1000
    assert report["atrium_ml"] == pytest.approx((a > 0).sum() * vox_ml, abs=0.01)
    assert report["appendage_ml"] == pytest.approx((a == 2).sum() * vox_ml, abs=0.01)
    # atrium volume within 10 % of the truth: one 1.5 mm voxel layer is ~15 % of a 30 mm atrium
    assert report["atrium_ml"] == pytest.approx((t > 0).sum() * vox_ml, rel=0.10)
    assert main(["segment", str(tmp_path / "missing.nii.gz"), "--out", str(tmp_path / "x.nii.gz")]) == 2
    err = capsys.readouterr().err
    assert "missing.nii.gz" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.nii.gz").exists()


def test_training_smoke_step_writes_weights_and_recipe(tmp_path):
    from laa_core.segmentation.training import train

    r = train(tmp_path / "w.pt", epochs=1, steps_per_epoch=1, pool_size=1, channels=(4, 8), n_validation=0)
    assert (tmp_path / "w.pt").is_file() and r["recipe"]["steps_done"] == 1
    saved = json.loads((tmp_path / "validation.json").read_text())
    assert saved["recipe"]["seed"] == 0 and np.isfinite(saved["history"][0]["loss"])
    # the written weights load and segment
    img, _, _ = make_phantom(1, spacing=2.0, shape=(32, 32, 32), atria_dir=None)
    out = segment(img, weights=tmp_path / "w.pt")
    assert out.GetSize() == img.GetSize()


def test_site_labelled_cts_are_read_and_checked(tmp_path):
    from laa_core.segmentation.training import TrainingError, _site_samples

    img, lab, _ = make_phantom(2, spacing=1.5, shape=(40, 40, 40), atria_dir=None)
    sitk.WriteImage(img, str(tmp_path / "p1_image.nii.gz"))
    sitk.WriteImage(lab, str(tmp_path / "p1_label.nii.gz"))
    (x, y, laa), = _site_samples(tmp_path)
    assert x.shape[0] == 1 and x.shape[1:] == y.shape and min(y.shape) >= 64   # padded to a window
    assert laa == bool((sitk.GetArrayFromImage(lab) == 2).any()) and y.max() >= 1
    sitk.WriteImage(img, str(tmp_path / "p2_image.nii.gz"))
    with pytest.raises(TrainingError, match="no label file"):
        _site_samples(tmp_path)
    (tmp_path / "empty").mkdir()
    with pytest.raises(TrainingError, match="_image"):
        _site_samples(tmp_path / "empty")


def test_a_foreign_or_damaged_weights_file_is_one_clear_message(tmp_path):
    # torch's message was shown: it advised loading with weights_only=False (running the file's
    # code); a state dict of another network gave 'Error(s) in loading state_dict', one without a
    # config gave "'config'".
    import torch

    from laa_core.segmentation.inference import load_model

    (tmp_path / "text.pt").write_bytes(b"garbage")
    torch.save({"config": {"channels": [4]}, "state_dict": {}}, tmp_path / "other_net.pt")
    torch.save({"x": 1}, tmp_path / "no_config.pt")
    for name in ("text.pt", "other_net.pt", "no_config.pt"):
        with pytest.raises(SegmentationError) as err:
            load_model(tmp_path / name, "cpu")
        msg = str(err.value)
        assert f"{name}: not a weights file of 'laa-studio train-segmenter'" in msg, msg
        assert "weights_only" not in msg and "state_dict" not in msg and "\n" not in msg
