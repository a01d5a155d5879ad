"""Out-of-sample MDS and placing a new patient against a clustered cohort."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from laa_core.analysis import AnalysisError, MissingStepError, analyse, assign, place, place_point
from laa_core.analysis.placement import choose_landmarks, place_distances
from laa_core.errors import Cancelled



def test_held_out_point_lands_near_it():
    rng = np.random.default_rng(4)
    P = rng.normal(scale=10, size=(31, 2))
    X, new = P[:30], P[30]
    x, stress = place_point(X, np.linalg.norm(X - new, axis=1))
    assert np.linalg.norm(x - new) < 1e-5 and stress < 1e-6
    # with only 6 landmarks and 2% noise on the distances it is still close
    d = np.linalg.norm(X[:6] - new, axis=1) * (1 + 0.02 * rng.standard_normal(6))
    x6, _ = place_point(X[:6], d)
    assert np.linalg.norm(x6 - new) < 0.1 * np.linalg.norm(X[:6] - new, axis=1).min() + 0.5


def test_cohort_member_placed_as_new_lands_near_its_point(block_matrix):
    D, fam, ids = block_matrix(noise=0.5)
    r = analyse(D, ids, k=4, n_runs=10)
    X = np.array([r["mds"][i] for i in ids])
    spread = np.median(cdist(X, X))
    for j in (0, 7, 13):
        out = place_distances(r, {ids[i]: D[j, i] for i in range(len(ids))})
        assert np.linalg.norm(np.array(out["position"]) - X[j]) < 0.15 * spread
        assert out["cluster"] == r["labels"][ids[j]]
        assert out["confidence"] > 0.9
        assert out["medoid_distances"][str(r["labels"][ids[j]])] == pytest.approx(
            D[j, ids.index(r["medoids"][str(r["labels"][ids[j]])])])


def test_assign_is_soft_between_clusters(block_matrix):
    D, fam, ids = block_matrix()
    r = analyse(D, ids, k=4, n_runs=5)
    X = np.array([r["mds"][i] for i in ids])
    lab = np.array([r["labels"][i] for i in ids])
    c1, c2 = X[lab == 1].mean(0), X[lab == 2].mean(0)
    mid = assign(r, (c1 + c2) / 2)
    assert mid["confidence"] < 0.6
    at = assign(r, c1)
    assert at["cluster"] == 1 and at["confidence"] > 0.99
    assert sum(at["probabilities"].values()) == pytest.approx(1.0)


def test_landmarks_include_medoids_and_are_capped(block_matrix):
    D, fam, ids = block_matrix(n_per=10)
    r = analyse(D, ids, k=4, n_runs=5)
    lm = choose_landmarks(r, max_landmarks=8)
    assert len(lm) == 8 and len(set(lm)) == 8
    assert set(r["medoids"].values()) <= set(lm)
    assert sorted(choose_landmarks(r, None)) == sorted(ids)


class FakeProject:
    """The two store methods that ``place`` reads."""

    def __init__(self, result, meshes):
        self.result, self.meshes = result, meshes
        self.root = "fake"

    def latest_clustering(self):
        return self.result

    def get_mesh(self, pid, kind):
        return self.meshes.get(pid)

    def get_setting(self, key, default=None):
        return default


def test_place_against_project_uses_both_directions(block_matrix):
    D, fam, ids = block_matrix()
    r = analyse(D, ids, k=4, n_runs=5)
    # "meshes" are stand-ins carrying their row of D; the fake engine looks the distance up
    meshes = {pid: SimpleNamespace(row=D[j]) for j, pid in enumerate(ids)}
    calls = []

    def fake_match(a, b, preset, **kw):
        calls.append(preset)
        other = b if hasattr(b, "pid") else a
        return SimpleNamespace(distance=new.row[ids.index(other.pid)] * (1.1 if a is new else 0.9))

    for j, pid in enumerate(ids):
        meshes[pid].pid = pid
    new = SimpleNamespace(row=D[3])
    out = place(FakeProject(r, meshes), new, match_fn=fake_match, max_landmarks=10)
    assert len(calls) == 20 and set(calls) == {"laa"}
    assert out["cluster"] == r["labels"][ids[3]]
    assert set(out["landmarks"]) == set(out["distances"])
    for pid, d in out["distances"].items():   # the mean of the 1.1× and 0.9× directions
        assert d == pytest.approx(D[3, ids.index(pid)])


def test_place_stops_at_a_cancel_and_matches_nothing_after_it(block_matrix):
    """Cancel pressed while the second landmark is matched: no further match starts (each one is
    minutes with the real engine), and no placement comes back."""
    D, fam, ids = block_matrix()
    r = analyse(D, ids, k=4, n_runs=5)
    meshes = {pid: SimpleNamespace(pid=pid) for pid in ids}
    calls = []

    def fake_match(a, b, preset, **kw):
        calls.append((a, b))
        return SimpleNamespace(distance=1.0)

    with pytest.raises(Cancelled, match="placement cancelled"):
        place(FakeProject(r, meshes), SimpleNamespace(), match_fn=fake_match, max_landmarks=10,
              cancel=lambda: len(calls) >= 4)
    assert len(calls) == 4                     # two landmarks, both directions; then nothing
    calls.clear()
    with pytest.raises(Cancelled):
        place(FakeProject(r, meshes), SimpleNamespace(), match_fn=fake_match, cancel=lambda: True)
    assert calls == []


def test_place_without_clustering_names_the_step():
    with pytest.raises(MissingStepError, match="laa-studio cluster"):
        place(FakeProject(None, {}), object(), match_fn=lambda *a, **k: None)
    with pytest.raises(AnalysisError, match="one distance per landmark"):
        place_point(np.zeros((3, 2)), np.zeros(2))
