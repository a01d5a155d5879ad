"""MaskEditor: exact undo/redo, sparse diffs, thresholds respected, bounded history."""
from __future__ import annotations

import numpy as np
import pytest

from laa_core.segmentation.editing import EditError, MaskEditor


def _mask(shape=(40, 50, 60)):
    m = np.zeros(shape, np.uint8)
    m[10:30, 10:30, 10:30] = 1
    m[12:18, 12:18, 32:40] = 2
    return m


def test_undo_redo_restore_exactly():
    m = _mask()
    ed = MaskEditor(m)
    states = [m.copy()]
    assert ed.brush((20, 25, 35), 6, 2) > 0
    states.append(m.copy())
    assert ed.erase((20, 20, 20), 4) > 0
    states.append(m.copy())
    assert ed.fill((2, 2, 2), 3, axis=0) == 50 * 60   # the whole background of slice z=2
    states.append(m.copy())
    assert ed.keep_largest() == 50 * 60 + 6 * 6 * 8   # the filled slice and the detached label-2 block
    states.append(m.copy())
    assert ed.history_labels()[0].startswith("Brush 2") and len(ed.history_labels()) >= 3
    n = len(ed.history_labels())
    for k in range(n, 0, -1):
        assert ed.undo() is not None
        np.testing.assert_array_equal(m, states[k - 1])
    assert not ed.can_undo and ed.undo() is None
    for k in range(1, n + 1):
        ed.redo()
        np.testing.assert_array_equal(m, states[k])
    assert not ed.can_redo
    ed.undo()
    ed.brush((5, 5, 5), 1, 1)                      # a new edit clears the redo list
    assert not ed.can_redo


def test_brush_diff_memory_is_proportional_to_changed_voxels():
    m = np.zeros((200, 256, 256), np.uint8)       # 13 MB volume
    ed = MaskEditor(m)
    n = ed.brush((100, 128, 128), 5, 1)
    ball = int((m == 1).sum())
    assert n == ball and 4 / 3 * np.pi * 125 * 0.8 < ball < 4 / 3 * np.pi * 125 * 1.25
    assert ed.history_nbytes <= 6 * ball + 64        # int32 index + old + new per voxel
    assert ed.brush((100, 128, 128), 5, 1) == 0      # nothing changed: nothing recorded
    assert len(ed.history_labels()) == 1
    # a disc in a slice changes only that slice
    ed.brush((50, 40, 40), 6, 2, axis=0)
    zs = np.unique(np.nonzero(m == 2)[0])
    assert zs.tolist() == [50]


def test_region_grow_respects_thresholds():
    img = np.full((30, 30, 30), -100.0)
    img[5:25, 5:25, 5:15] = 400.0      # bright region
    img[5:25, 5:25, 15:25] = 150.0     # touching region below the window
    img[12, 12, 8] = 900.0             # a voxel above the window inside the bright region
    m = np.zeros(img.shape, np.uint8)
    ed = MaskEditor(m)
    n = ed.region_grow((10, 10, 10), img, 250, 600, 1)
    assert n == 20 * 20 * 10 - 1
    assert m[img == 150].max() == 0 and m[12, 12, 8] == 0 and m[img == -100].max() == 0
    assert ed.region_grow((0, 0, 0), img, 250, 600, 1) == 0     # seed outside the window
    with pytest.raises(EditError, match="above"):
        ed.region_grow((10, 10, 10), img, 600, 250, 1)
    # in a slice only
    m2 = np.zeros(img.shape, np.uint8)
    n2 = MaskEditor(m2).region_grow((10, 10, 10), img, 100, 600, 2, axis=0)
    assert n2 == 20 * 20 and np.unique(np.nonzero(m2)[0]).tolist() == [10]


def test_keep_largest_and_bounded_history():
    m = np.zeros((20, 20, 20), np.uint8)
    m[2:8, 2:8, 2:8] = 1
    m[12:14, 12:14, 12:14] = 2
    ed = MaskEditor(m, max_edits=3)
    assert ed.keep_largest() == 8 and m[12:14, 12:14, 12:14].max() == 0
    for i in range(5):
        ed.brush((15, 15, 15), 1 + i, 1)
    assert len(ed.history_labels()) == 3
    with pytest.raises(EditError, match="outside"):
        ed.fill((25, 0, 0), 1)
    with pytest.raises(EditError, match="uint8"):
        MaskEditor(np.zeros((4, 4, 4), np.int32))


def test_a_stroke_of_many_dabs_is_one_undo_step():
    m = _mask()
    before = m.copy()
    ed = MaskEditor(m)
    ed.brush((20, 5, 5), 2, 1, axis=0)                 # an edit before the stroke
    after_first = m.copy()
    ed.begin_stroke("Brush 2")
    for x in range(5, 45):                              # 40 overlapping dabs along a line
        ed.brush((20, 40, x), 3, 2, axis=0)
    ed.erase((20, 40, 44), 2, axis=0)                   # and an erase inside the same stroke
    assert ed.end_stroke() > 0
    stroked = m.copy()
    assert len(ed.history_labels()) == 2 and ed.history_labels()[1].startswith("Brush 2")
    assert ed.modified and ed.revision == 2
    # each voxel keeps its value from before the stroke and after it: undo and redo are exact
    assert ed.undo() is not None
    np.testing.assert_array_equal(m, after_first)
    assert ed.redo() is not None
    np.testing.assert_array_equal(m, stroked)
    e = ed._undo[-1]
    assert np.unique(e.index).size == e.index.size      # one entry per voxel, not per dab
    assert e.index.size == int((stroked != after_first).sum())
    ed.undo()
    ed.undo()
    np.testing.assert_array_equal(m, before)
    assert not ed.modified and not ed.can_undo


def test_a_stroke_that_changes_nothing_records_nothing_and_saved_state():
    m = _mask()
    ed = MaskEditor(m)
    ed.begin_stroke()
    ed.brush((20, 20, 20), 3, 1)                         # inside label 1 already: no change
    assert ed.end_stroke() == 0 and not ed.can_undo and not ed.modified
    ed.begin_stroke()
    ed.brush((2, 2, 2), 1, 1)
    ed.erase((2, 2, 2), 1)                              # painted and erased again in one stroke
    assert ed.end_stroke() == 0 and not ed.can_undo and not ed.modified
    ed.brush((2, 2, 2), 1, 1)
    assert ed.modified
    ed.mark_saved()
    assert not ed.modified
    ed.undo()
    assert ed.modified                                  # differs from what was saved
