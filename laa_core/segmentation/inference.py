"""Inference: a CT in HU -> left-atrium labels on the same grid.

``segment(image)`` resamples to the network's working spacing (2 mm, with
Gaussian anti-aliasing), normalises HU, runs the U-Net over overlapping 64^3
windows with Gaussian blending, takes the argmax, keeps the largest atrium
component (its enclosed holes filled) and the largest appendage component (other appendage
islands become body), and resamples back onto the input grid (linear resampling of the
atrium probability, nearest for the appendage label), slab by slab so that
a 512 x 512 x 300 scan needs little memory.
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import SimpleITK as sitk
import torch
from scipy import ndimage

from laa_core import env
from laa_core.errors import Cancelled
from laa_core.segmentation.network import PATCH, WORK_SPACING_MM, UNet3D, normalise_hu

BODY = 1
APPENDAGE = 2

_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_WEIGHTS = _ROOT / "resources" / "models" / "la_unet.pt"


class SegmentationError(ValueError):
    """An image or weights file that cannot be segmented with (a message the user can act on)."""


class SegmentationCancelled(Cancelled):
    """Raised inside ``segment`` when ``cancel()`` returned True."""


def weights_path() -> Path:
    """The weights file used by default (env ``LAA_SEGMENTER_WEIGHTS`` overrides)."""
    return Path(env.get(env.SEGMENTER_WEIGHTS, DEFAULT_WEIGHTS))


@functools.lru_cache(maxsize=4)
def _load(path: str, device: str):
    try:
        ckpt = torch.load(path, map_location=device, weights_only=True)
        cfg = ckpt["config"]
        model = UNet3D(cfg["channels"], cfg.get("n_classes", 3))
        model.load_state_dict(ckpt["state_dict"])
    except FileNotFoundError:
        raise SegmentationError(f"no segmentation weights at {path}; run 'laa-studio train-segmenter' "
                                "or set LAA_SEGMENTER_WEIGHTS") from None
    except Exception as exc:  # a corrupt or foreign file
        # torch's own text advises weights_only=False (running the file's code): only logged.
        import logging

        logging.getLogger(__name__).info("weights file not loaded: %s: %s", type(exc).__name__,
                                         str(exc).strip()[:300])
        raise SegmentationError(f"cannot read segmentation weights {Path(path).name}: not a weights file of "
                                "'laa-studio train-segmenter' (damaged, another network, or another program's "
                                "file); use the shipped weights (leave out --weights) or retrain with "
                                "'laa-studio train-segmenter'") from None
    return model.to(device).eval()


def load_model(path: str | Path | None = None, device: str = "cpu") -> UNet3D:
    """The U-Net with weights from ``path`` (default ``weights_path()``), in eval mode, cached."""
    return _load(str(path or weights_path()), device)


def resample_to_spacing(image: sitk.Image, spacing_mm: float, linear: bool = True,
                        antialias: bool = True, canonical: bool = True) -> sitk.Image:
    """``image`` resampled to isotropic ``spacing_mm`` over the same physical box.

    canonical : the new grid has identity direction (array axes along patient L, P, S, as
    the network was trained), covering the input's physical bounding box; else the input's
    direction is kept. Downsampled axes are averaged/smoothed first (bin shrink, then a
    Gaussian with sigma = half the remaining spacing change) so that thin bright
    structures keep their partial-volume values.
    """
    sp = np.array(image.GetSpacing(), float)
    size = np.array(image.GetSize())
    new_sp = np.full(3, float(spacing_mm))
    D = np.array(image.GetDirection()).reshape(3, 3)
    if canonical:
        corners = np.array([[i, j, k] for i in (-0.5, size[0] - 0.5) for j in (-0.5, size[1] - 0.5)
                            for k in (-0.5, size[2] - 0.5)])
        phys = np.array(image.GetOrigin()) + (corners * sp) @ D.T
        lo, hi = phys.min(0), phys.max(0)
        new_size = np.maximum(1, np.round((hi - lo) / new_sp - 1e-6)).astype(int)
        origin = lo + new_sp / 2
        D = np.eye(3)
    else:
        new_size = np.maximum(1, np.round(size * sp / new_sp)).astype(int)
        origin = np.array(image.GetOrigin()) + D @ ((new_sp - sp) / 2)
    src = image
    if antialias and linear:
        # average whole bins first (fast on big scans), then a small Gaussian for the rest
        factor = np.maximum(1, np.floor(new_sp / sp + 1e-6)).astype(int)
        if np.any(factor > 1):
            src = sitk.BinShrink(sitk.Cast(image, sitk.sitkFloat32), [int(f) for f in factor])
        sp_now = np.array(src.GetSpacing())
        sig = 0.5 * np.sqrt(np.maximum(new_sp ** 2 - sp_now ** 2, 0.0))
        if np.any(sig > 0.05):
            src = sitk.SmoothingRecursiveGaussian(sitk.Cast(src, sitk.sitkFloat32),
                                                  [float(max(s, 1e-3)) for s in sig])
    ref = sitk.Image([int(s) for s in new_size], sitk.sitkFloat32 if linear else image.GetPixelID())
    ref.SetSpacing(tuple(new_sp))
    ref.SetOrigin(tuple(origin))
    ref.SetDirection(tuple(D.ravel()))
    interp = sitk.sitkLinear if linear else sitk.sitkNearestNeighbor
    default = -1024.0 if linear else 0
    return sitk.Resample(src, ref, sitk.Transform(), interp, default,
                         sitk.sitkFloat32 if linear else image.GetPixelID())


def _gaussian_window(n: int) -> np.ndarray:
    """(n,n,n) float32 blending weights, Gaussian with sigma n/8, max 1."""
    g = np.exp(-0.5 * ((np.arange(n) - (n - 1) / 2) / (n / 8)) ** 2)
    w = g[:, None, None] * g[None, :, None] * g[None, None, :]
    return np.maximum(w / w.max(), 1e-3).astype(np.float32)


def _starts(size: int, n: int, step: int):
    if size <= n:
        return [0]
    s = list(range(0, size - n, step)) + [size - n]
    return sorted(set(s))


def predict_probabilities(x: np.ndarray, model: UNet3D, device: str = "cpu", progress=None, cancel=None,
                          overlap: float = 0.5) -> np.ndarray:
    """Sliding-window softmax of normalised volume ``x`` (D,H,W) -> (3,D,H,W) float32."""
    n = PATCH
    pad = [(0, max(0, n - s)) for s in x.shape]
    xp = np.pad(x, pad, constant_values=float(normalise_hu(np.array(-1000.0))))
    D, H, W = xp.shape
    step = max(1, int(n * (1 - overlap)))
    acc = np.zeros((3, D, H, W), np.float32)
    wsum = np.zeros((D, H, W), np.float32)
    win = _gaussian_window(n)
    boxes = [(z, y, x_) for z in _starts(D, n, step) for y in _starts(H, n, step) for x_ in _starts(W, n, step)]
    with torch.inference_mode():
        for i, (z, y, x_) in enumerate(boxes):
            if cancel is not None and cancel():
                raise SegmentationCancelled("segmentation cancelled")
            t = torch.from_numpy(np.ascontiguousarray(xp[None, None, z:z + n, y:y + n, x_:x_ + n])).to(device)
            p = torch.softmax(model(t), 1)[0].float().cpu().numpy()
            acc[:, z:z + n, y:y + n, x_:x_ + n] += p * win
            wsum[z:z + n, y:y + n, x_:x_ + n] += win
            if progress is not None:
                progress(0.1 + 0.75 * (i + 1) / len(boxes), f"window {i + 1}/{len(boxes)}")
    acc /= wsum
    return acc[:, :x.shape[0], :x.shape[1], :x.shape[2]]


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 26-connected component of boolean ``mask`` (empty stays empty)."""
    lab, n = ndimage.label(mask, structure=np.ones((3, 3, 3), bool))
    if n <= 1:
        return mask.astype(bool)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


def check_image(image) -> None:
    """Raise ``SegmentationError`` unless ``image`` is a 3-D scalar sitk.Image of at least 8^3 mm... voxels."""
    if not isinstance(image, sitk.Image):
        raise SegmentationError(f"segment() needs a SimpleITK image, got {type(image).__name__}")
    if image.GetDimension() != 3 or image.GetNumberOfComponentsPerPixel() != 1:
        raise SegmentationError("segment() needs a 3-D single-channel CT volume "
                                f"(got {image.GetDimension()}-D with {image.GetNumberOfComponentsPerPixel()} channels)")
    extent = np.array(image.GetSize()) * np.array(image.GetSpacing())
    if np.any(np.array(image.GetSize()) < 2) or np.any(extent < 16):
        raise SegmentationError(f"the scan covers only {np.round(extent, 1).tolist()} mm; a left atrium needs "
                                "at least 16 mm in each direction (is this a 2-D image or a localiser?)")


def segment(image: sitk.Image, device: str = "cpu", progress=None, cancel=None, model=None,
            weights: str | Path | None = None) -> sitk.Image:
    """Left-atrium labels of a contrast CT.

    image : sitk.Image, 3-D, HU (any pixel type, any spacing and direction).
    device : ``"cpu"`` or ``"cuda"`` (falls back to an error if CUDA is absent).
    progress : ``progress(fraction, message)``; cancel : ``cancel() -> bool`` (raises
    ``SegmentationCancelled``). model / weights : a loaded ``UNet3D`` or a weights path.
    Returns a uint8 sitk.Image on the input grid: 0 background, 1 atrial body, 2 appendage;
    one connected atrium (an empty mask when the network finds none).
    """
    check_image(image)
    if device == "cuda" and not torch.cuda.is_available():
        raise SegmentationError("device 'cuda' was asked for but no CUDA GPU is available; use device='cpu'")
    if model is None:
        model = load_model(weights, device)
    else:
        model = model.to(device).eval()
    if progress:
        progress(0.0, "resampling to 2 mm")
    work = resample_to_spacing(image, WORK_SPACING_MM, linear=True)
    x = normalise_hu(sitk.GetArrayFromImage(work))
    probs = predict_probabilities(x, model, device, progress, cancel)
    lab = np.argmax(probs, 0).astype(np.uint8)
    keep = largest_component(lab > 0)
    lab[~keep] = 0
    p_fg = (probs[1] + probs[2]) * ndimage.binary_dilation(keep, iterations=1)
    holes = ndimage.binary_fill_holes(keep) & ~keep      # enclosed background: blood-pool noise
    lab[holes] = BODY
    p_fg[holes] = 1.0
    # One appendage: islands of the appendage label elsewhere (e.g. by the mitral valve) are body.
    laa = lab == APPENDAGE
    if laa.any():
        lab[laa & ~largest_component(laa)] = BODY
    if progress:
        progress(0.9, "resampling labels to the scan grid")
    out = _back_to_grid(p_fg.astype(np.float32), lab, work, image, cancel)
    if progress:
        progress(1.0, "done")
    return out


def _back_to_grid(p_fg: np.ndarray, lab: np.ndarray, work: sitk.Image, ref: sitk.Image, cancel=None) -> sitk.Image:
    """Labels on ``ref``'s grid: atrium where the linearly resampled ``p_fg`` > 0.5, appendage
    where additionally the nearest working-grid label is 2. Slab by slab along k."""
    def on_work(a):
        im = sitk.GetImageFromArray(a)
        im.CopyInformation(work)
        return im

    P, L = on_work(p_fg), on_work(lab)
    nx, ny, nz = ref.GetSize()
    out = np.zeros((nz, ny, nx), np.uint8)
    D = np.array(ref.GetDirection()).reshape(3, 3)
    sp = np.array(ref.GetSpacing())
    o = np.array(ref.GetOrigin())
    slab = max(1, int(4e6 // max(1, nx * ny)))
    for k0 in range(0, nz, slab):
        if cancel is not None and cancel():
            raise SegmentationCancelled("segmentation cancelled")
        k1 = min(nz, k0 + slab)
        r = sitk.Image([nx, ny, k1 - k0], sitk.sitkFloat32)
        r.SetSpacing(tuple(sp))
        r.SetDirection(ref.GetDirection())
        r.SetOrigin(tuple(o + D @ (np.array([0, 0, k0]) * sp)))
        pf = sitk.GetArrayFromImage(sitk.Resample(P, r, sitk.Transform(), sitk.sitkLinear, 0.0, sitk.sitkFloat32))
        ln = sitk.GetArrayFromImage(sitk.Resample(L, r, sitk.Transform(), sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8))
        blk = (pf > 0.5).astype(np.uint8)
        blk[(blk == 1) & (ln == 2)] = 2
        out[k0:k1] = blk
    img = sitk.GetImageFromArray(out)
    img.CopyInformation(ref)
    return img
