"""Property-based checks of the store (hypothesis): any valid mesh, matrix of pair results or
setting comes back exactly; any invalid mesh is refused without changing what was stored."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from laa_core.cohort.store import Project, ProjectError, mesh_sha
from laa_core.io.mesh import TriMesh

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@st.composite
def meshes(draw, min_faces=4):
    n = draw(st.integers(4, 40))
    verts = draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-500, 500, allow_nan=False)))
    f = draw(st.integers(min_faces, 60))
    faces = draw(hnp.arrays(np.int64, (f, 3), elements=st.integers(0, n - 1)))
    return TriMesh(verts, faces)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    p = Project.create(tmp_path_factory.mktemp("prop") / "p")
    p.add_patient("A")
    p.add_patient("B")
    yield p
    p.close()


@SETTINGS
@given(m=meshes())
def test_any_valid_mesh_round_trips_exactly(store, m):
    store.set_mesh("A", "laa", m)
    got = store.get_mesh("A", "laa")
    np.testing.assert_array_equal(got.verts, m.verts)
    np.testing.assert_array_equal(got.faces, m.faces)
    assert mesh_sha(got) == mesh_sha(m) == store.mesh_shas("laa")["A"]
    assert store.check() == []


def test_a_mesh_whose_bytes_equal_the_stored_ones_but_not_its_shape_is_written(store):
    """Found by the property above: 28 zero vertices with 4 zero faces, then 4 with 28, have the same
    bytes (the same hash); the second must still replace the first."""
    first = TriMesh(np.zeros((28, 3)), np.zeros((4, 3), np.int64))
    second = TriMesh(np.zeros((4, 3)), np.zeros((28, 3), np.int64))
    assert mesh_sha(first) == mesh_sha(second)
    store.set_mesh("A", "laa", first)
    store.set_mesh("A", "laa", second)
    got = store.get_mesh("A", "laa")
    assert got.verts.shape == (4, 3) and got.faces.shape == (28, 3)
    assert store.check() == []


@SETTINGS
@given(m=meshes(), bad=st.sampled_from(["nan", "inf", "index", "negative", "few"]))
def test_any_invalid_mesh_is_refused_and_the_old_one_kept(store, m, bad):
    store.set_mesh("B", "laa", m)
    v, f = m.verts.copy(), m.faces.copy()
    if bad == "nan":
        v[0, 1] = np.nan
    elif bad == "inf":
        v[-1, 2] = np.inf
    elif bad == "index":
        f[0, 0] = len(v)
    elif bad == "negative":
        f[-1, 2] = -1
    else:
        f = f[:3]
    with pytest.raises(ProjectError):
        store.set_mesh("B", "laa", TriMesh(v, f))
    np.testing.assert_array_equal(store.get_mesh("B", "laa").verts, m.verts)


@SETTINGS
@given(d=st.floats(0, 1e6, allow_nan=False) | st.just(math.nan) | st.just(math.inf),
       back=st.floats(0, 1e6, allow_nan=False))
def test_pair_results_symmetrise_as_the_mean_or_nan(store, d, back):
    for pid, r in (("A", 10.0), ("B", 12.0)):
        verts = np.random.default_rng(int(r)).normal(size=(8, 3)) * r
        store.set_mesh(pid, "laa", TriMesh(verts, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [4, 5, 6], [5, 6, 7]]))
    store.save_pair("A", "B", "K", {"distance": d})
    store.save_pair("B", "A", "K", {"distance": back})
    _, D, Dd = store.distance_matrix("K")
    if math.isfinite(d):
        assert Dd[0, 1] == d and D[0, 1] == pytest.approx((d + back) / 2) and D[1, 0] == D[0, 1]
    else:
        assert np.isnan(Dd[0, 1]) and np.isnan(D[0, 1])
        assert store.pair_results("K", status="failed")[0]["source"] == "A"
    assert Dd[1, 0] == back
    store.invalidate_pairs(key="K")


@SETTINGS
@given(value=st.recursive(st.none() | st.booleans() | st.integers(-2**53, 2**53) | st.text(max_size=20)
                          | st.floats(allow_nan=False, allow_infinity=False),
                          lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids,
                                                                                     max_size=4),
                          max_leaves=12))
def test_any_json_setting_round_trips(store, value):
    store.set_setting("prop.value", value)
    assert store.get_setting("prop.value") == value
