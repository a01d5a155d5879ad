"""``laa-studio train-segmenter`` and ``laa-studio segment``: the LA network from a shell."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    t = subparsers.add_parser("train-segmenter",
                              help="train the left-atrium network on generated phantoms (and site CTs)")
    t.add_argument("--out", type=Path, default=None,
                   help="weights file to write (default resources/models/la_unet.pt); "
                        "validation.json is written beside it")
    t.add_argument("--epochs", type=int, default=12, help="epochs (default 12)")
    t.add_argument("--steps-per-epoch", type=int, default=100, help="training steps per epoch (default 100)")
    t.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="cpu (default) or cuda")
    t.add_argument("--threads", type=int, default=1, help="CPU threads for torch (default 1)")
    t.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    t.add_argument("--data", type=Path, default=None, metavar="DIR",
                   help="labelled site CTs: NAME_image.nii.gz + NAME_label.nii.gz pairs "
                        "(0 background, 1 atrium, 2 appendage), mixed 1:1 with phantoms")
    t.add_argument("--init", type=Path, default=None, metavar="WEIGHTS",
                   help="start from these weights (continue training; use another --seed)")
    t.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (default 0.002)")
    t.add_argument("--refresh", type=float, default=0.5,
                   help="probability per step of generating a fresh phantom into the pool (default 0.5)")
    t.add_argument("--pool", type=int, default=48, help="phantoms kept in memory for training (default 48)")
    t.add_argument("--max-minutes", type=float, default=None, help="stop after this many minutes")
    t.add_argument("--validation", type=int, default=10, help="held-out phantoms to validate on (default 10)")
    t.set_defaults(func=_train)

    s = subparsers.add_parser("segment", help="segment the left atrium of a CT scan")
    s.add_argument("scan", type=Path, help="DICOM folder or NIfTI/NRRD/MHA file")
    s.add_argument("--out", type=Path, required=True, metavar="MASK.nii.gz",
                   help="label file to write (0 background, 1 atrial body, 2 appendage)")
    s.add_argument("--series", default=None, metavar="UID", help="DICOM series to use when the folder has several")
    s.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="cpu (default) or cuda")
    s.add_argument("--weights", type=Path, default=None, help="weights file (default: the shipped network)")
    s.add_argument("--quiet", action="store_true", help="no progress line")
    s.add_argument("--force", action="store_true", help="replace an existing label file")
    s.set_defaults(func=_segment)


def _progress(quiet):
    if quiet:
        return None

    def report(frac, msg):
        print(f"\r{100 * frac:5.1f}%  {msg:<40}", end="", file=sys.stderr, flush=True)
    return report


def _train(args) -> int:
    import torch

    from laa_core.segmentation.inference import DEFAULT_WEIGHTS
    from laa_core.segmentation.training import train

    torch.set_num_threads(args.threads)
    out = args.out or DEFAULT_WEIGHTS
    result = train(out, epochs=args.epochs, steps_per_epoch=args.steps_per_epoch, seed=args.seed,
                   device=args.device, threads=args.threads, data_dir=args.data, max_minutes=args.max_minutes,
                   n_validation=args.validation, init=args.init, lr=args.lr, refresh=args.refresh,
                   pool_size=args.pool)
    v = result.get("validation") or {}
    print(json.dumps({"weights": str(out), "steps": result["recipe"]["steps_done"],
                      "minutes": result["recipe"]["train_minutes"], "dice_la_mean": v.get("dice_la_mean"),
                      "dice_laa_mean": v.get("dice_laa_mean")}))
    return 0


def _segment(args) -> int:
    import numpy as np
    import SimpleITK as sitk

    from laa_core.io.scan import load_scan
    from laa_core.segmentation.inference import segment

    from laa_core.cohort.store import protected_paths
    from laa_core.io.files import atomic_write, check_output
    from laa_core.pipeline import check_labels

    check_output(args.out, force=args.force, protected=protected_paths(out=args.out))
    scan = load_scan(args.scan, series_uid=args.series)
    mask = segment(scan.image, device=args.device, progress=_progress(args.quiet), weights=args.weights)
    if not args.quiet:
        print(file=sys.stderr)
    check_labels(mask, Path(args.scan).name, scan.meta.get("warnings", []))  # no empty label file
    for w in scan.meta.get("warnings", []):  # (a refusal above carries them in its one line)
        print(f"warning: {w}", file=sys.stderr)
    atomic_write(args.out, lambda tmp: sitk.WriteImage(mask, str(tmp), useCompression=True))
    a = sitk.GetArrayFromImage(mask)
    vox_ml = float(np.prod(mask.GetSpacing())) / 1000
    print(json.dumps({"out": str(args.out), "atrium_ml": round(float((a > 0).sum() * vox_ml), 2),
                      "appendage_ml": round(float((a == 2).sum() * vox_ml), 2)}))
    return 0
