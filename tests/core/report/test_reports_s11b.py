"""Report leftovers of the session-11 review (second pass): the map's ID labels, one-member
clusters, K = 1, a cohort of poor fits, the hint on a read-only project."""
from __future__ import annotations

import numpy as np

from laa_core.report import figures


def test_map_id_labels_do_not_overlap_in_a_dense_centre(monkeypatch):
    """Held-out cohort page 1: HX-021/013/014 and HX-001/022 were written over each other."""
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.normal(scale=2.0, size=(16, 2)), rng.normal(loc=(25, 10), scale=8.0, size=(6, 2))])
    pos = {f"HX-{j + 1:03d}": p for j, p in enumerate(pts)}
    labels = {i: 1 + j % 3 for j, i in enumerate(pos)}
    seen = {}
    monkeypatch.setattr(figures, "_png", lambda fig: seen.setdefault("fig", fig) and b"")
    figures.mds_map(pos, labels, show_ids=True, size=(7.0, 3.9))
    fig = seen["fig"]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    r = FigureCanvasAgg(fig).get_renderer()
    fig.draw(r)
    boxes = [Text.get_window_extent(t, r) for t in fig.axes[0].texts if t.get_text() in pos]
    assert len(boxes) == len(pos)
    hits = [(a, b) for k, a in enumerate(boxes) for b in boxes[k + 1:] if a.overlaps(b)]
    assert not hits, f"{len(hits)} overlapping ID labels"
