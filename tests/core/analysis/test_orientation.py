"""The common orientation of the cohort map (issue 15, item 5): every LAA moved onto the
cohort's centre by the engine's rigid motion (stored with a pair, inverted from the reverse
pair, or computed once and cached), then turned with the centre's canonical frame."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from laa_core.analysis import orientation as ori

KEY = "k1"


@pytest.fixture()
def project(tmp_path):
    """A (reference), B = A rotated and moved, C another shape; pairs with no motion yet."""
    from laa_core.cohort.store import Project
    from laa_core.io.mesh import TriMesh
    from laa_core.synthetic import make_laa

    a = make_laa("windsock", seed=3, n_verts=400)
    R0 = Rotation.from_euler("xyz", [40, -70, 125], degrees=True).as_matrix()
    t0 = np.array([12.0, -30.0, 55.0])
    b = TriMesh(a.verts @ R0.T + t0, a.faces.copy())
    p = Project.create(tmp_path / "p")
    for pid, m in (("A", a), ("B", b), ("C", make_laa("cactus", seed=1, n_verts=400))):
        p.add_patient(pid)
        p.set_mesh(pid, "laa", m)
    yield p, R0, t0
    p.close()


def _frame(p):
    from laa_core.render import canonical_frame

    return canonical_frame(p.get_mesh("A", "laa"))


def test_the_pairs_motion_or_its_inverse_puts_b_on_a(project):
    p, R0, t0 = project
    a, b = p.get_mesh("A", "laa"), p.get_mesh("B", "laa")
    # the engine's motion of B -> A: A = (B - t0) R0 = B R0 + (-t0 R0), i.e. rotation R0^T
    p.save_pair("B", "A", KEY, {"distance": 1.0, "params": {"rotation": R0.T.tolist(),
                                                             "translation": (-t0 @ R0).tolist()}})
    mot = ori.stored_motions(p, KEY, "A", ["A", "B", "C"])
    assert mot["A"]["source"] == "reference" and mot["B"]["source"] == "pair" and "C" not in mot
    fr = _frame(p)
    assert np.allclose(ori.map_vertices(b, mot["B"], fr), ori.map_vertices(a, mot["A"], fr), atol=1e-8)
    # only the reverse pair A -> B (rotation R0, translation t0): its inverse does the same
    with p._tx() as c:
        c.execute("DELETE FROM pairs")
    p.save_pair("A", "B", KEY, {"distance": 1.0, "params": {"rotation": R0.tolist(), "translation": t0.tolist()}})
    mot = ori.stored_motions(p, KEY, "A", ["A", "B"])
    assert mot["B"]["source"] == "inverse"
    assert np.allclose(ori.map_vertices(b, mot["B"], fr), ori.map_vertices(a, mot["A"], fr), atol=1e-8)
    # the reference ends ostium down, its long axis up (canonical z)
    from laa_core.io.mesh_check import boundary_loops

    local = ori.map_vertices(a, mot["A"], fr)
    loop = max(boundary_loops(a), key=len)
    assert local[loop, 2].mean() < local[:, 2].mean()


def test_missing_motions_are_computed_once_and_cached(project, monkeypatch):
    p, R0, t0 = project
    a, b = p.get_mesh("A", "laa"), p.get_mesh("B", "laa")
    seen = []
    mot = ori.compute_motions(p, KEY, "A", ["A", "B", "C"], progress=lambda f, m: seen.append(f))
    assert mot["B"]["source"] == "computed" and mot["C"]["source"] == "computed" and seen[-1] == 1.0
    fr = _frame(p)
    moved = ori.map_vertices(b, mot["B"], fr)
    ref = ori.map_vertices(a, mot["A"], fr)
    diam = float(np.linalg.norm(np.ptp(a.verts, axis=0)))
    # the engine's alignment finds the pose of the copy: within 1 % of the size, vertex by vertex
    assert np.abs(moved - ref).max() < 0.01 * diam
    # C (another shape) is moved next to A, not left at its scanner position
    assert cKDTree(ref).query(ori.map_vertices(p.get_mesh("C", "laa"), mot["C"], fr))[0].mean() < 0.2 * diam
    import laa_core.elastic.align as al

    monkeypatch.setattr(al, "rigid_align", lambda *a, **k: 1 / 0)
    again = ori.compute_motions(p, KEY, "A", ["A", "B", "C"])       # cached in the project: no new alignment
    assert again["B"]["source"] == "computed"
    assert np.allclose(again["B"]["rotation"], mot["B"]["rotation"])
    assert ori.stored_motions(p, "other-key", "A", ["B"]).keys() == {"A"}   # per distance key
