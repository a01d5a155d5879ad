"""Left-atrium segmentation: phantoms, the 3-D U-Net, training, inference, mask editing.

Public API (imported lazily, so that ``import laa_core.segmentation`` does not load torch):

- ``segment(image, device="cpu", progress=None, cancel=None) -> sitk.Image`` (uint8 labels
  0 background, 1 atrial body, 2 appendage; input geometry), ``SegmentationError``,
  ``SegmentationCancelled``, ``load_model``, ``weights_path``;
- ``make_phantom(seed, spacing, shape, ...) -> (image, label, truth_laa | None)``;
- ``train(out, epochs, ...)``, ``validate(weights)``;
- ``MaskEditor(mask)`` (brush, erase, fill, region_grow, keep_largest, undo, redo).
"""
from __future__ import annotations

from laa_core._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "segment": "inference", "load_model": "inference", "weights_path": "inference",
    "SegmentationError": "inference", "SegmentationCancelled": "inference",
    "make_phantom": "phantoms", "PhantomError": "phantoms", "FAMILIES": "phantoms",
    "train": "training", "validate": "training", "TrainingError": "training",
    "MaskEditor": "editing", "EditError": "editing",
})
