"""Segment the real CT of ``../shared/data/ct`` and draw the mask over axial, coronal, sagittal slices.

    .venv/bin/python benchmarks/bench_segment_real_ct.py [--weights W] [--out benchmarks/results]

Writes ``segment_real_ct.png`` (yellow: atrial body, red: appendage, green: the
whole-heart mask, magenta: the pulmonary-artery mask) and ``segment_real_ct.json``
(volume, fraction inside the heart mask, voxels overlapping the pulmonary artery,
seconds).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import SimpleITK as sitk

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def real_ct_report(ct: sitk.Image, mask: sitk.Image, heart: sitk.Image, pa: sitk.Image) -> dict:
    """Numbers that a left-atrium mask of the real CT must satisfy (heart/PA masks resampled to the CT)."""
    heart_on_ct = sitk.Resample(heart, ct, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
    pa_on_ct = sitk.Resample(pa, ct, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
    m = sitk.GetArrayFromImage(mask)
    h = sitk.GetArrayFromImage(heart_on_ct) > 0
    p = sitk.GetArrayFromImage(pa_on_ct) > 0
    from scipy import ndimage

    vox_ml = float(np.prod(ct.GetSpacing())) / 1000
    fg = m > 0
    h1 = ndimage.binary_dilation(h, iterations=1)     # one 1.5 mm voxel of boundary tolerance
    # The reference is TotalSegmentator's "heart" class, which leaves out the classes
    # "atrial_appendage_left" and "pulmonary_vein": a correct appendage label lies outside it,
    # and so do the vein stubs up to the atrial wall. So the atrial body (label 1) is also
    # scored on its own, with a boundary tolerance of two voxels (3 mm).
    body = m == 1
    dist = ndimage.distance_transform_edt(~h, sampling=ct.GetSpacing()[::-1])
    extra = {"body_ml": round(float(body.sum() * vox_ml), 2),
             "body_inside_heart_fraction": round(float((body & h).sum() / max(1, body.sum())), 4),
             "body_within_3mm_of_heart_fraction": round(float((body & (dist <= 3.0)).sum() / max(1, body.sum())), 4),
             "appendage_outside_heart_fraction": round(float(((m == 2) & ~h).sum() / max(1, (m == 2).sum())), 4)}
    return {**extra, "atrium_ml": round(float(fg.sum() * vox_ml), 2), "appendage_ml": round(float((m == 2).sum() * vox_ml), 2),
            "inside_heart_fraction": round(float((fg & h).sum() / max(1, fg.sum())), 4),
            "inside_heart_fraction_1vox": round(float((fg & h1).sum() / max(1, fg.sum())), 4),
            "outside_heart_ml": round(float((fg & ~h).sum() * vox_ml), 2),
            "pa_overlap_voxels": int((fg & p).sum()), "n_voxels": int(fg.sum())}


def overlay_png(ct: sitk.Image, mask: sitk.Image, path: Path, heart=None, pa=None, title=""):
    """3 x 3 panels: axial, coronal, sagittal slices through the mask's centre and +-12 mm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = sitk.GetArrayFromImage(ct).astype(np.float32)
    m = sitk.GetArrayFromImage(mask)
    extra = {}
    for name, im in (("heart", heart), ("pa", pa)):
        if im is not None:
            extra[name] = sitk.GetArrayFromImage(sitk.Resample(im, ct, sitk.Transform(), sitk.sitkNearestNeighbor, 0))
    c = np.argwhere(m > 0).mean(0).astype(int) if (m > 0).any() else np.array(a.shape) // 2
    sp = np.array(ct.GetSpacing())[::-1]
    fig, axes = plt.subplots(3, 3, figsize=(13, 13))
    names = ("axial", "coronal", "sagittal")
    for row, ax_id in enumerate((0, 1, 2)):
        for col, off_mm in enumerate((-12, 0, 12)):
            k = int(np.clip(c[ax_id] + round(off_mm / sp[ax_id]), 0, a.shape[ax_id] - 1))
            sl = [slice(None)] * 3
            sl[ax_id] = k
            sl = tuple(sl)
            img, lab = a[sl], m[sl]
            ex = {n: e[sl] for n, e in extra.items()}
            if ax_id > 0:   # coronal / sagittal: superior up
                img, lab = img[::-1], lab[::-1]
                ex = {n: e[::-1] for n, e in ex.items()}
            asp = (sp[0] / sp[2]) if ax_id == 1 else (sp[0] / sp[1]) if ax_id == 2 else sp[1] / sp[2]
            ax = axes[row, col]
            ax.imshow(img, cmap="gray", vmin=-100, vmax=700, aspect=asp, interpolation="nearest")
            if "heart" in ex and ex["heart"].any():
                ax.contour(ex["heart"], [0.5], colors="lime", linewidths=0.7)
            if "pa" in ex and ex["pa"].any():
                ax.contour(ex["pa"], [0.5], colors="magenta", linewidths=0.9)
            if (lab > 0).any():
                ax.contour(lab > 0, [0.5], colors="yellow", linewidths=1.1)
            if (lab == 2).any():
                ax.contour(lab == 2, [0.5], colors="red", linewidths=1.1)
            ax.set_title(f"{names[row]} {'zyx'[ax_id]}={k} ({off_mm:+d} mm)", fontsize=10)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(title + "\nyellow: LA (model), red: LAA (model), green: heart mask, magenta: pulmonary artery; "
                 "axial: anterior up, patient right on the left", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=70)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None)
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("LAA_SHARED_DATA", ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    from laa_core.io.scan import load_scan
    from laa_core.segmentation.inference import segment

    ctdir = args.data / "ct"
    ct = load_scan(ctdir / "cta_heart_crop.nii.gz").image
    heart = sitk.ReadImage(str(ctdir / "cta_heart_crop_heart_mask.nii.gz"))
    pa = sitk.ReadImage(str(ctdir / "cta_heart_crop_pulmonary_artery_mask.nii.gz"))
    t = time.perf_counter()
    mask = segment(ct, weights=args.weights)
    rep = real_ct_report(ct, mask, heart, pa)
    rep["seconds"] = round(time.perf_counter() - t, 1)
    rep["weights"] = str(args.weights or "shipped")
    overlay_png(ct, mask, args.out / "segment_real_ct.png", heart, pa,
                title=f"cta_heart_crop: LA {rep['atrium_ml']} mL, LAA {rep['appendage_ml']} mL, "
                      f"{100 * rep['inside_heart_fraction']:.1f}% inside heart, PA overlap {rep['pa_overlap_voxels']} vox")
    (args.out / "segment_real_ct.json").write_text(json.dumps(rep, indent=1))
    print(json.dumps(rep))


if __name__ == "__main__":
    main()
