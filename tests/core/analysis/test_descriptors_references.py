"""Shape descriptors on tubes built here (known bend and length), lobe persistence on a known
graph, and the reference library's nearest-morphology bookkeeping."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from laa_core.analysis import analyse
from laa_core.analysis.descriptors import describe, lobe_persistence
from laa_core.analysis.references import nearest, reference_distances
from laa_core.io.mesh import TriMesh


def tube(centreline: np.ndarray, radius: float, ring: int = 24) -> TriMesh:
    """An open-ended (at the first point) tube along ``centreline`` (k, 3), closed by a point at the end."""
    C = np.asarray(centreline, float)
    T = np.gradient(C, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    ref = np.array([0.0, 1.0, 0.0])
    verts, faces = [], []
    k = len(C)
    for i in range(k - 1):
        u = np.cross(T[i], ref)
        u /= np.linalg.norm(u)
        w = np.cross(T[i], u)
        r = radius * min(1.0, 3.0 * (k - 1 - i) / k) ** 0.5
        a = np.linspace(0, 2 * np.pi, ring, endpoint=False)
        verts += list(C[i] + r * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * w))
    verts.append(C[-1])
    for i in range(k - 2):
        for j in range(ring):
            a, b = i * ring + j, i * ring + (j + 1) % ring
            faces += [[a, b, b + ring], [a, b + ring, a + ring]]
    tip = len(verts) - 1
    base = (k - 2) * ring
    faces += [[base + j, base + (j + 1) % ring, tip] for j in range(ring)]
    return TriMesh(np.array(verts), np.array(faces))


def _arc(angle_deg: float, length: float, n: int = 60):
    """A straight segment of length/2 then a circular arc turning by angle_deg over length/2."""
    s = np.linspace(0, length / 2, n // 2)
    P1 = np.column_stack([0 * s, 0 * s, s])
    if angle_deg == 0:
        s2 = np.linspace(length / 2, length, n // 2 + 1)[1:]
        return np.vstack([P1, np.column_stack([0 * s2, 0 * s2, s2])])
    th = np.radians(angle_deg) * np.linspace(0, 1, n // 2 + 1)[1:]
    R = (length / 2) / np.radians(angle_deg)
    P2 = np.column_stack([R * (1 - np.cos(th)), 0 * th, length / 2 + R * np.sin(th)])
    return np.vstack([P1, P2])


def test_straight_tube_is_straight_and_one_lobe():
    d = describe(tube(_arc(0, 40), 5.0))
    assert d["bend_deg"] < 10 and d["n_lobes"] == 1
    assert 32 < d["length_mm"] < 42                    # the band centroids stop short of the tip
    assert 3.0 < d["length_width"] < 6.0


@pytest.mark.parametrize("angle", [90, 150])
def test_bent_tube_bend_angle(angle):
    """A straight half then an arc turning by ``angle``: the bend of O-B-T is about half the
    turn for a gradual arc (O-B-T sees the arc as one corner); never more than the turn."""
    d = describe(tube(_arc(angle, 50), 4.0))
    assert angle * 0.35 <= d["bend_deg"] <= angle * 1.05
    assert d["n_lobes"] == 1


def test_bend_grows_with_the_turn():
    bends = [describe(tube(_arc(a, 50), 4.0))["bend_deg"] for a in (0, 60, 120, 170)]
    assert np.all(np.diff(bends) > 10)


def test_lobe_persistence_on_a_path_with_two_peaks():
    # values along a path graph: peaks 10 (deep lobe) and 7, joined at the valley 3
    g = np.array([0, 4, 10, 5, 3, 6, 7, 2], dtype=float)
    edges = np.array([[i, i + 1] for i in range(len(g) - 1)])
    assert lobe_persistence(g, edges) == [10.0, 4.0]


def test_describe_needs_an_opening():
    import pyvista as pv

    closed = TriMesh.from_pyvista(pv.Sphere(radius=5).triangulate())
    with pytest.raises(ValueError, match="no opening"):
        describe(closed)


def test_nearest_reference_family_for_patients_and_clusters():
    """Stand-in distances: each patient is close to the references of its own family."""
    from types import SimpleNamespace

    fam_of = {"a1": "windsock", "a2": "windsock", "b1": "cactus", "b2": "cactus", "c1": "cactus"}
    refs = [(f"ref_{f}_{k}", f, f) for f in ("windsock", "cactus", "cauliflower") for k in (1, 2)]
    meshes = {pid: fam for pid, fam in fam_of.items()}

    def match(a, b, preset="test"):
        return SimpleNamespace(distance=1.0 if a == b else 5.0)

    dist = reference_distances(meshes, refs, match, "test")
    assert dist["ref_cactus_1"]["b1"] == 1.0 and dist["ref_windsock_2"]["b1"] == 5.0
    D = np.array([[0 if fam_of[i] == fam_of[j] and i == j else (1 if fam_of[i] == fam_of[j] else 4)
                   for j in fam_of] for i in fam_of], dtype=float)
    r = analyse(D, list(fam_of), k=2, n_runs=5)
    out = nearest(r, {"families": {r_: f for r_, f, _ in refs}, "distances": dist})
    assert out["patients"]["a1"]["family"] == "windsock" and out["patients"]["a1"]["distance"] == 1.0
    assert out["patients"]["c1"]["family"] == "cactus"
    ca = r["labels"]["b1"]
    assert out["clusters"][str(ca)]["family"] == "cactus" and out["clusters"][str(ca)]["mean_distance"] == 1.0
    assert set(out["positions"]) == {r_ for r_, _, _ in refs}


def test_references_are_matched_with_the_preset_of_the_distances(tmp_path):
    """The reference distances must be comparable with the cohort's: they use the preset whose key
    the clustering's distances carry, not a preset chosen later in the project's settings."""
    from types import SimpleNamespace

    from laa_core.analysis.references import compute_references
    from laa_core.cohort.store import Project
    from laa_core.elastic.presets import preset_key
    from laa_core.synthetic import make_laa

    key = preset_key("test")
    with Project.create(tmp_path / "p") as p:
        for k, fam in enumerate(("windsock", "cactus", "cauliflower")):
            p.add_patient(f"P{k}")
            p.set_mesh(f"P{k}", "laa", make_laa(fam, seed=k, n_verts=300))
        p.set_setting("distance_key", {"preset": "test", "key": key})
        p.set_setting("preset", "laa")                  # changed after the distances were computed
        r = analyse(np.array([[0, 1, 4], [1, 0, 4], [4, 4, 0.0]]), ["P0", "P1", "P2"], k=2, n_runs=5)
        r["key"] = key
        used = []

        def match(a, b, preset=None, **kw):
            used.append(preset)
            return SimpleNamespace(distance=1.0)

        refs = [("ref_w", "windsock", make_laa("windsock", seed=9, n_verts=300))]
        rec = compute_references(p, match_fn=match, result=r, refs=refs)
        assert set(used) == {"test"} and rec["preset"] == "test" and len(used) == 6
