"""Training the LA segmentation network on generated phantoms (and optional site CTs).

``train(out, epochs, ...)`` is what ``laa-studio train-segmenter`` runs. It is
seeded (the same command gives the same weights on the same machine and thread
count), small and CPU-trainable: 64^3 patches at 2 mm, a U-Net with 8 base
channels, one thread by default. It writes the weights (``.pt``: a dict with
``state_dict`` and ``config``) and a ``validation.json`` with the recipe and the
Dice on held-out phantoms beside them.
"""
from __future__ import annotations

import json
import logging
import math
import platform
import time
from pathlib import Path

import numpy as np
import SimpleITK as sitk
import torch
import torch.nn.functional as F

from laa_core.segmentation import phantoms
from laa_core.segmentation.network import PATCH, WORK_SPACING_MM, UNet3D, normalise_hu

log = logging.getLogger(__name__)

#: Validation phantoms use seeds from here on; training seeds stay below.
VALIDATION_SEED0 = 1_000_000


class TrainingError(ValueError):
    """Bad training input (a message the user can act on)."""


def training_phantom(seed: int, patch: int = PATCH):
    """One training sample from phantom ``seed``: (x (1,P,P,P) float32, y (P,P,P) int64, laa_labelled).

    The field of view is offset from the atrium (sometimes far, so the network also
    sees windows with little or no atrium).
    """
    rng = np.random.default_rng(seed + 7919)
    off = rng.normal(0, 14, 3) if rng.random() < 0.8 else rng.uniform(-70, 70, 3)
    img, lab, _ = phantoms.make_phantom(seed, spacing=WORK_SPACING_MM, shape=(patch,) * 3,
                                        offset_mm=off, with_mesh=False)
    meta = phantoms.phantom_description(img)
    x = normalise_hu(sitk.GetArrayFromImage(img).astype(np.float32))[None]
    y = sitk.GetArrayFromImage(lab).astype(np.int64)
    return x, y, bool(meta.get("laa_labelled", True))


def _site_samples(data_dir: Path):
    """Labelled site CTs in ``data_dir``: pairs ``NAME_image.nii.gz`` + ``NAME_label.nii.gz``.

    Returns a list of (x (1,D,H,W) float32, y (D,H,W) int64, laa_labelled) at the working
    spacing. Labels: 0 background, 1 atrium, 2 appendage (a file without 2 counts as
    an unlabelled appendage).
    """
    from laa_core.segmentation.inference import resample_to_spacing

    pairs = sorted(data_dir.glob("*_image.nii*"))
    if not pairs:
        raise TrainingError(f"no '*_image.nii.gz' files in {data_dir}; name pairs NAME_image.nii.gz "
                            "and NAME_label.nii.gz")
    out = []
    for ip in pairs:
        lp = ip.with_name(ip.name.replace("_image", "_label"))
        if not lp.is_file():
            raise TrainingError(f"{ip.name} has no label file {lp.name} beside it")
        img = sitk.ReadImage(str(ip), sitk.sitkFloat32)
        lab = sitk.ReadImage(str(lp), sitk.sitkUInt8)
        img_w = resample_to_spacing(img, WORK_SPACING_MM, linear=True)
        lab_w = sitk.Resample(lab, img_w, sitk.Transform(), sitk.sitkNearestNeighbor, 0)
        x = normalise_hu(sitk.GetArrayFromImage(img_w))
        y = sitk.GetArrayFromImage(lab_w).astype(np.int64)
        if y.max() > 2:
            raise TrainingError(f"{lp.name} has label values above 2; use 0 background, 1 atrium, 2 appendage")
        x, y = _pad_to(x, y, PATCH)
        out.append((x[None], y, bool((y == 2).any())))
    return out


def _pad_to(x, y, n):
    pad = [(0, max(0, n - s)) for s in x.shape]
    return np.pad(x, pad, constant_values=float(normalise_hu(np.array(-1000.0)))), np.pad(y, pad)


def _random_crop(x, y, rng, n=PATCH):
    """A random n^3 crop of a site sample, centred near the atrium most of the time."""
    fg = np.argwhere(y > 0)
    if len(fg) and rng.random() < 0.8:
        c = fg[rng.integers(len(fg))]
    else:
        c = np.array([rng.integers(s) for s in y.shape])
    lo = np.clip(c - n // 2, 0, np.array(y.shape) - n)
    sl = tuple(slice(a, a + n) for a in lo)
    return x[(slice(None),) + sl], y[sl]


def loss_fn(logits: torch.Tensor, y: torch.Tensor, laa_labelled: torch.Tensor) -> torch.Tensor:
    """Cross-entropy + soft Dice (atrium, and appendage where labelled), equal weights.

    logits (B,3,D,H,W); y (B,D,H,W) int64; laa_labelled (B,) bool. Samples without an
    appendage label are scored on atrium-vs-background only (appendage merged into atrium).
    """
    logp = F.log_softmax(logits, 1)
    p = logp.exp()
    losses = []
    for b in range(logits.shape[0]):
        fg_t = (y[b] > 0).float()
        p_fg = p[b, 1] + p[b, 2]
        if bool(laa_labelled[b]):
            ce = F.nll_loss(logp[b:b + 1], y[b:b + 1])
            t2 = (y[b] == 2).float()
            d2 = 1 - (2 * (p[b, 2] * t2).sum() + 1) / (p[b, 2].sum() + t2.sum() + 1)
        else:
            lp_fg = torch.logaddexp(logp[b, 1], logp[b, 2])
            ce = -(fg_t * lp_fg + (1 - fg_t) * logp[b, 0]).mean()
            d2 = torch.zeros((), device=logits.device)
        d1 = 1 - (2 * (p_fg * fg_t).sum() + 1) / (p_fg.sum() + fg_t.sum() + 1)
        losses.append(ce + d1 + d2)
    return torch.stack(losses).mean()


def dice(a: np.ndarray, b: np.ndarray) -> float:
    """Dice coefficient of two boolean arrays (1.0 when both are empty)."""
    s = a.sum() + b.sum()
    return 1.0 if s == 0 else float(2 * np.logical_and(a, b).sum() / s)


def validate(model_path: Path, n: int = 12, spacing: float = 1.5, progress=None) -> dict:
    """Dice of the weights at ``model_path`` on ``n`` held-out phantoms (full pipeline via ``segment``).

    Returns a dict: per-phantom rows and the means of ``dice_la`` (label > 0) and
    ``dice_laa`` (label 2, synthetic phantoms only).
    """
    from laa_core.segmentation.inference import load_model, segment

    model = load_model(model_path)
    rows = []
    for i in range(n):
        seed = VALIDATION_SEED0 + i
        img, lab, _ = phantoms.make_phantom(seed, spacing=spacing, with_mesh=False)
        meta = phantoms.phantom_description(img)
        pred = sitk.GetArrayFromImage(segment(img, model=model))
        truth = sitk.GetArrayFromImage(lab)
        row = {"seed": seed, "source": meta["source"], "family": meta.get("family"),
               "mesh": meta.get("mesh"), "dice_la": round(dice(pred > 0, truth > 0), 4),
               "volume_ml_truth": meta["la_volume_ml"],
               "volume_ml_pred": round(float((pred > 0).sum() * spacing ** 3 / 1000), 2)}
        if meta.get("laa_labelled"):
            row["dice_laa"] = round(dice(pred == 2, truth == 2), 4)
        rows.append(row)
        if progress:
            progress((i + 1) / n, f"validated {i + 1}/{n}")
    la = [r["dice_la"] for r in rows]
    laa = [r["dice_laa"] for r in rows if "dice_laa" in r]
    return {"n": n, "spacing_mm": spacing, "seed0": VALIDATION_SEED0,
            "dice_la_mean": round(float(np.mean(la)), 4), "dice_la_min": round(float(np.min(la)), 4),
            "dice_laa_mean": round(float(np.mean(laa)), 4) if laa else None, "phantoms": rows}


def train(out: str | Path = "resources/models/la_unet.pt", epochs: int = 12, steps_per_epoch: int = 100,
          batch: int = 2, lr: float = 2e-3, seed: int = 0, device: str = "cpu", threads: int = 1,
          channels=(8, 16, 32, 64), pool_size: int = 48, refresh: float = 0.5,
          data_dir: str | Path | None = None, max_minutes: float | None = None,
          n_validation: int = 12, init: str | Path | None = None, progress=None, cancel=None) -> dict:
    """Train the network; write ``out`` (weights) and ``validation.json`` beside it.

    A pool of ``pool_size`` phantoms is kept; each step replaces a random pool entry by a
    fresh phantom with probability ``refresh`` (phantom generation costs about half a
    training step). Learning rate: AdamW with a cosine decay over ``epochs *
    steps_per_epoch`` steps, or over ``max_minutes`` when that ends first.
    ``progress(fraction, message)``; ``cancel() -> bool`` stops after the current step and
    keeps what was trained.
    ``init``: start from these weights (a second training stage); ``seed`` should then
    differ from the first stage's so that the phantoms are new.
    Returns the recipe + validation dict that is also written to ``validation.json``.
    """
    if epochs < 1 or steps_per_epoch < 1 or batch < 1:
        raise TrainingError("epochs, steps per epoch and batch must be at least 1")
    if device == "cuda" and not torch.cuda.is_available():
        raise TrainingError("--device cuda was asked for but no CUDA GPU is available; use --device cpu")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_num_threads(int(threads))
    rng = np.random.default_rng(seed)
    site = _site_samples(Path(data_dir)) if data_dir else []
    model = UNet3D(channels).to(device)
    if init:
        ckpt = torch.load(str(init), map_location=device, weights_only=True)
        if list(ckpt["config"]["channels"]) != list(channels):
            raise TrainingError(f"--init weights have channels {ckpt['config']['channels']}, not {list(channels)}")
        model.load_state_dict(ckpt["state_dict"])
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    total = epochs * steps_per_epoch
    next_seed = [seed * 10_000_000]

    def fresh():
        s = next_seed[0]
        next_seed[0] += 1
        return training_phantom(s)

    pool = [fresh() for _ in range(pool_size)]
    t0 = time.time()
    history = []
    step = 0
    for epoch in range(epochs):
        model.train()
        running = []
        for _ in range(steps_per_epoch):
            frac = step / total
            if max_minutes:
                frac = max(frac, (time.time() - t0) / (60 * max_minutes))
            if frac >= 1 or (cancel and cancel()):
                break
            for g in opt.param_groups:
                g["lr"] = lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
            if rng.random() < refresh:
                pool[int(rng.integers(len(pool)))] = fresh()
            xs, ys, ls = [], [], []
            for _b in range(batch):
                if site and rng.random() < 0.5:
                    x, y, lab_laa = site[int(rng.integers(len(site)))]
                    x, y = _random_crop(x, y, rng)
                else:
                    x, y, lab_laa = pool[int(rng.integers(len(pool)))]
                # intensity augmentation (after normalisation): gain and offset
                x = x * rng.uniform(0.9, 1.1) + rng.uniform(-0.08, 0.08)
                xs.append(x)
                ys.append(y)
                ls.append(lab_laa)
            xb = torch.from_numpy(np.stack(xs).astype(np.float32)).to(device)
            yb = torch.from_numpy(np.stack(ys)).to(device)
            loss = loss_fn(model(xb), yb, torch.tensor(ls))
            opt.zero_grad()
            loss.backward()
            opt.step()
            running.append(loss.item())
            step += 1
        else:
            pass
        history.append({"epoch": epoch + 1, "steps": step, "loss": round(float(np.mean(running)), 4) if running else None,
                        "minutes": round((time.time() - t0) / 60, 2)})
        log.info("epoch %d: %s", epoch + 1, history[-1])
        print(json.dumps(history[-1]), flush=True)
        if progress:
            progress(min(1.0, step / total), f"epoch {epoch + 1}/{epochs} loss {history[-1]['loss']}")
        _save(model, out, channels)
        frac = max(step / total, (time.time() - t0) / (60 * max_minutes) if max_minutes else 0)
        if frac >= 1 or (cancel and cancel()):
            break
    minutes = (time.time() - t0) / 60
    result = {
        "weights": out.name,
        "recipe": {"epochs": epochs, "steps_per_epoch": steps_per_epoch, "steps_done": step, "batch": batch,
                   "lr": lr, "seed": seed, "threads": threads, "device": device, "channels": list(channels),
                   "patch": PATCH, "spacing_mm": WORK_SPACING_MM, "pool_size": pool_size, "refresh": refresh,
                   "phantom_seeds": [seed * 10_000_000, next_seed[0]], "site_data": bool(site),
                   "init": Path(init).name if init else None,
                   "shared_atria": phantoms.default_atria_dir() is not None, "max_minutes": max_minutes,
                   "train_minutes": round(minutes, 1), "torch": torch.__version__,
                   "python": platform.python_version()},
        "history": history,
    }
    if n_validation:
        result["validation"] = validate(out, n=n_validation)
    (out.parent / "validation.json").write_text(json.dumps(result, indent=1))
    return result


def _save(model, out: Path, channels):
    cfg = {"channels": list(channels), "spacing_mm": WORK_SPACING_MM, "patch": PATCH, "n_classes": 3,
           "labels": {"0": "background", "1": "atrial body", "2": "appendage"}}
    tmp = out.with_suffix(".tmp")
    torch.save({"state_dict": model.state_dict(), "config": cfg}, tmp)
    tmp.replace(out)
