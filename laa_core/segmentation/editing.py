"""Editing a label mask during review, with cheap labelled undo/redo.

``MaskEditor(mask)`` edits a uint8 label volume (z, y, x) *in place* (a GUI slice
view can show the same array). Each edit is stored as a sparse diff: the flat
indices of the voxels it changed with their old and new values, so the memory
of an edit is proportional to the voxels it changed (about 6 bytes each), never
a copy of the volume. The history is bounded (``max_edits``, ``max_bytes``).

A brush stroke (press, move, release in a view) is one edit: ``begin_stroke()``,
any number of brush/erase dabs, ``end_stroke()`` merge the dabs' diffs into one
undo step (each voxel keeps its value before the stroke and its value after it).
``revision`` counts the edits applied since the mask was loaded (undo lowers it),
so ``modified`` says whether the mask differs from what was loaded or last saved
(``mark_saved()``).

Indices are array indices in (z, y, x) order (``sitk.GetArrayFromImage`` order).
A 2-D operation works in the slice through the seed perpendicular to
``axis`` (0: axial slice z = const, 1: coronal y = const, 2: sagittal x = const).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy import ndimage


class EditError(ValueError):
    """An edit that cannot be applied (a message the user can act on)."""


@dataclass
class Edit:
    """One edit: ``label`` for a menu; ``index`` flat voxel indices; ``old``/``new`` values."""

    label: str
    index: np.ndarray
    old: np.ndarray
    new: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.index.nbytes + self.old.nbytes + self.new.nbytes)


class MaskEditor:
    """Brush, erase, flood fill, region growing and keep-largest on a uint8 (z, y, x) mask.

    Every operation returns the number of voxels it changed (0: nothing recorded).
    """

    def __init__(self, mask: np.ndarray, max_edits: int = 100, max_bytes: int = 256 * 2 ** 20):
        if not isinstance(mask, np.ndarray) or mask.ndim != 3:
            raise EditError("MaskEditor needs a 3-D numpy label array (z, y, x)")
        if mask.dtype != np.uint8:
            raise EditError(f"MaskEditor needs a uint8 label array, got {mask.dtype}; use mask.astype(np.uint8)")
        if not mask.flags.c_contiguous:
            raise EditError("MaskEditor needs a C-contiguous array; use np.ascontiguousarray(mask)")
        self.mask = mask
        self.max_edits = int(max_edits)
        self.max_bytes = int(max_bytes)
        self._undo: deque[Edit] = deque()
        self._redo: list[Edit] = []
        self._itype = np.int32 if mask.size < 2 ** 31 else np.int64
        self._stroke: list[Edit] | None = None  # the dabs of the stroke being drawn
        self._stroke_label = ""
        self.revision = 0      # edits applied since loading (undo counts down, redo up)
        self._saved_revision = 0

    # ---------------------------------------------------------------- modified
    @property
    def modified(self) -> bool:
        """True when the mask is not the one loaded (or last marked saved)."""
        return self.revision != self._saved_revision

    def mark_saved(self):
        """The mask as it is now was stored: ``modified`` is False until the next edit."""
        self._saved_revision = self.revision

    # ---------------------------------------------------------------- strokes
    @property
    def in_stroke(self) -> bool:
        return self._stroke is not None

    def begin_stroke(self, label: str = "Stroke"):
        """Start a stroke: the edits until :meth:`end_stroke` become one undo step."""
        if self._stroke is not None:
            self.end_stroke()
        self._stroke, self._stroke_label = [], str(label)

    def end_stroke(self) -> int:
        """Finish the stroke: record its merged diff as one edit. Returns the voxels it changed."""
        dabs, self._stroke = self._stroke, None
        if not dabs:
            return 0
        index = np.concatenate([d.index for d in dabs])
        old = np.concatenate([d.old for d in dabs])
        new = np.concatenate([d.new for d in dabs])
        # a voxel painted by several dabs: its value before the first, after the last
        uniq, first = np.unique(index, return_index=True)
        _, last_rev = np.unique(index[::-1], return_index=True)
        last = index.size - 1 - last_rev
        e = Edit(f"{self._stroke_label} ({len(dabs)} dabs)", uniq.astype(self._itype),
                 old[first].copy(), new[last].copy())
        keep = e.old != e.new
        if not keep.all():
            e = Edit(e.label, e.index[keep], e.old[keep], e.new[keep])
        if e.index.size == 0:
            self.revision -= 1  # the stroke put every voxel back: nothing to undo
            return 0
        self._push(e)
        return int(e.index.size)

    # ---------------------------------------------------------------- history
    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def history_labels(self) -> list[str]:
        """Labels of the edits that can be undone, oldest first (the last one is undone next)."""
        return [e.label for e in self._undo]

    def redo_labels(self) -> list[str]:
        """Labels of the edits that can be redone, next first."""
        return [e.label for e in reversed(self._redo)]

    @property
    def history_nbytes(self) -> int:
        """Memory held by the undo and redo history, bytes."""
        return sum(e.nbytes for e in self._undo) + sum(e.nbytes for e in self._redo)

    def undo(self) -> str | None:
        """Undo the last edit; returns its label (None when there is nothing to undo)."""
        if self._stroke is not None:
            self.end_stroke()
        if not self._undo:
            return None
        e = self._undo.pop()
        self.mask.reshape(-1)[e.index] = e.old
        self._redo.append(e)
        self.revision -= 1
        return e.label

    def redo(self) -> str | None:
        """Redo the last undone edit; returns its label (None when there is nothing to redo)."""
        if self._stroke is not None:
            self.end_stroke()
        if not self._redo:
            return None
        e = self._redo.pop()
        self.mask.reshape(-1)[e.index] = e.new
        self._undo.append(e)
        self.revision += 1
        return e.label

    def _commit(self, label: str, flat_index: np.ndarray, value) -> int:
        """Set ``mask.flat[flat_index] = value`` and record the voxels that actually changed."""
        flat = self.mask.reshape(-1)
        flat_index = np.asarray(flat_index, dtype=np.int64).ravel()
        new = np.broadcast_to(np.asarray(value, np.uint8), flat_index.shape)
        old = flat[flat_index]
        changed = old != new
        if not changed.any():
            return 0
        idx = flat_index[changed].astype(self._itype)
        e = Edit(label, idx, old[changed].copy(), np.ascontiguousarray(new[changed]))
        flat[idx] = e.new
        if self._stroke is not None:
            if not self._stroke:
                self.revision += 1  # a stroke is one edit, counted at its first change
                self._redo.clear()
            self._stroke.append(e)
        else:
            self.revision += 1
            self._push(e)
        return int(idx.size)

    def _push(self, e: Edit):
        """Record an applied edit as the next undo step (drops the redo list, bounds the history)."""
        self._undo.append(e)
        self._redo.clear()
        while self._undo and (len(self._undo) > self.max_edits or self.history_nbytes > self.max_bytes):
            self._undo.popleft()

    # ---------------------------------------------------------------- helpers
    def _check_point(self, p, name="seed"):
        p = tuple(int(round(float(v))) for v in p)
        if len(p) != 3 or any(not 0 <= v < s for v, s in zip(p, self.mask.shape)):
            raise EditError(f"{name} {p} is outside the volume of shape {self.mask.shape} (z, y, x)")
        return p

    @staticmethod
    def _check_value(value):
        if not 0 <= int(value) <= 255:
            raise EditError(f"label value must be 0-255, got {value}")
        return int(value)

    def _slice_box(self, seed, axis):
        """Index tuple of the 2-D slice through ``seed`` perpendicular to ``axis`` (or all for None)."""
        if axis is None:
            return (slice(None),) * 3
        if axis not in (0, 1, 2):
            raise EditError(f"axis must be 0, 1, 2 or None, got {axis}")
        box = [slice(None)] * 3
        box[axis] = slice(seed[axis], seed[axis] + 1)
        return tuple(box)

    def _region_to_flat(self, box, region: np.ndarray) -> np.ndarray:
        """Flat indices in the full mask of the True voxels of ``region`` (the sub-array at ``box``)."""
        offs = [b.start or 0 for b in box]
        loc = np.nonzero(region)
        return np.ravel_multi_index(tuple(l + o for l, o in zip(loc, offs)), self.mask.shape)

    # ---------------------------------------------------------------- operations
    def brush(self, center_zyx, radius_vox: float, value: int = 1, axis: int | None = None,
              spacing_zyx=(1.0, 1.0, 1.0)) -> int:
        """Paint a ball of ``radius_vox`` voxels around ``center_zyx`` with ``value`` (0 erases).

        ``axis`` given: a disc in the slice through the centre. ``spacing_zyx`` (mm) makes the
        ball round in millimetres on anisotropic grids (the radius is then in units of the
        smallest spacing).
        """
        c = np.asarray([float(v) for v in center_zyx])
        if c.shape != (3,):
            raise EditError("brush centre must be (z, y, x)")
        value = self._check_value(value)
        if radius_vox < 0:
            raise EditError("brush radius must be >= 0")
        sp = np.asarray(spacing_zyx, float) / min(spacing_zyx)
        half = np.floor(radius_vox / sp).astype(int)
        ci = np.round(c).astype(int)
        if axis is not None:
            half[axis] = 0
        lo = np.maximum(ci - half, 0)
        hi = np.minimum(ci + half + 1, self.mask.shape)
        if np.any(lo >= hi):
            return 0
        box = tuple(slice(a, b) for a, b in zip(lo, hi))
        grids = np.ogrid[box]
        d2 = sum(((g - cc) * s) ** 2 for g, cc, s in zip(grids, c, sp))
        region = d2 <= radius_vox ** 2 + 1e-9
        what = "Erase" if value == 0 else f"Brush {value}"
        return self._commit(f"{what} r={radius_vox:g} at {tuple(ci.tolist())}", self._region_to_flat(box, region), value)

    def erase(self, center_zyx, radius_vox: float, axis: int | None = None, spacing_zyx=(1.0, 1.0, 1.0)) -> int:
        """``brush`` with value 0."""
        return self.brush(center_zyx, radius_vox, 0, axis, spacing_zyx)

    def fill(self, seed_zyx, value: int = 1, axis: int | None = None) -> int:
        """Flood-fill the 6-connected region of voxels equal to the seed's value (3-D, or in a slice)."""
        seed = self._check_point(seed_zyx)
        value = self._check_value(value)
        box = self._slice_box(seed, axis)
        sub = self.mask[box]
        same = sub == self.mask[seed]
        lab, _ = ndimage.label(same)
        local = tuple(s - (b.start or 0) for s, b in zip(seed, box))
        region = lab == lab[local]
        where = "3-D" if axis is None else f"slice {'zyx'[axis]}={seed[axis]}"
        return self._commit(f"Fill {value} ({where}) at {seed}", self._region_to_flat(box, region), value)

    def region_grow(self, seed_zyx, image: np.ndarray, lo_hu: float, hi_hu: float, value: int = 1,
                    axis: int | None = None) -> int:
        """Set ``value`` on the 6-connected region of voxels with ``lo_hu <= image <= hi_hu`` holding the seed.

        ``image``: the CT (z, y, x) in HU, same shape as the mask. A seed outside the
        threshold window changes nothing (returns 0).
        """
        seed = self._check_point(seed_zyx)
        value = self._check_value(value)
        image = np.asarray(image)
        if image.shape != self.mask.shape:
            raise EditError(f"image shape {image.shape} differs from the mask's {self.mask.shape}")
        if lo_hu > hi_hu:
            raise EditError(f"lower threshold {lo_hu} HU is above the upper {hi_hu} HU")
        if not lo_hu <= image[seed] <= hi_hu:
            return 0
        box = self._slice_box(seed, axis)
        sub = image[box]
        inside = (sub >= lo_hu) & (sub <= hi_hu)
        lab, _ = ndimage.label(inside)
        local = tuple(s - (b.start or 0) for s, b in zip(seed, box))
        region = lab == lab[local]
        return self._commit(f"Grow {value} {lo_hu:g}..{hi_hu:g} HU at {seed}",
                            self._region_to_flat(box, region), value)

    def keep_largest(self, value: int | None = None) -> int:
        """Remove all but the largest 26-connected component.

        ``value`` None: of the whole foreground (all non-zero labels; removed parts become 0);
        else of the voxels labelled ``value`` only.
        """
        fg = self.mask > 0 if value is None else self.mask == self._check_value(value)
        lab, n = ndimage.label(fg, structure=np.ones((3, 3, 3), bool))
        if n <= 1:
            return 0
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        drop = fg & (lab != int(np.argmax(sizes)))
        what = "all labels" if value is None else f"label {value}"
        return self._commit(f"Keep largest ({what})", np.flatnonzero(drop), 0)
