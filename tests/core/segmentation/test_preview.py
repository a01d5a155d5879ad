"""mask_preview: a coarse surface per label, in the image's physical frame."""
from __future__ import annotations

import numpy as np
import pytest

from laa_core.io.mesh_check import signed_volume
from laa_core.segmentation.preview import mask_preview, preview_step


def test_preview_surfaces_enclose_each_label_in_mm():
    import SimpleITK as sitk

    m = np.zeros((60, 80, 90), np.uint8)
    m[10:50, 20:60, 10:70] = 1          # 40 x 40 x 60 voxels
    m[20:30, 30:40, 72:82] = 2          # 10 x 10 x 10 voxels, apart
    img = sitk.GetImageFromArray(m)
    img.SetSpacing((0.5, 0.7, 1.2))
    img.SetOrigin((-30.0, 12.0, 100.0))
    out = mask_preview(m, img, step=2)
    assert set(out) == {1, 2}
    vox = 0.5 * 0.7 * 1.2
    # flying edges on a stride-2 box: the volume of the box within a coarse voxel per face
    assert signed_volume(out[1]) == pytest.approx(40 * 40 * 60 * vox, rel=0.1)
    assert signed_volume(out[2]) == pytest.approx(10 * 10 * 10 * vox, rel=0.35)
    lo, hi = out[1].verts.min(0), out[1].verts.max(0)
    want_lo = np.array(img.TransformIndexToPhysicalPoint((10, 20, 10)))
    want_hi = np.array(img.TransformIndexToPhysicalPoint((69, 59, 49)))
    assert np.allclose(lo, want_lo, atol=2 * 1.2) and np.allclose(hi, want_hi, atol=2 * 1.2)
    m[:] = 0
    assert mask_preview(m, img) == {}
    with pytest.raises(ValueError, match="differs"):
        mask_preview(m[:-1], img)


def test_preview_step_bounds_the_grid():
    assert preview_step((100, 100, 100), 1_000_000) == 1
    s = preview_step((400, 512, 512), 1_000_000)
    assert 400 * 512 * 512 / s ** 3 <= 1_000_000 < 400 * 512 * 512 / (s - 1) ** 3
