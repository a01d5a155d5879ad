"""The analysis on real elastic distances: the shipped demo cohort.

resources/demo holds 20 synthetic LAAs (5 per morphology family, ~1,000 vertices) with all
380 ordered distances computed by the engine at the ``laa`` preset (its README says how it
was built). Recomputing them takes ~10 minutes, so the test reads the stored matrix.
"""
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from laa_core.analysis import analyse
from laa_core.cohort.store import Project

DEMO = Path(__file__).resolve().parents[3] / "resources" / "demo"


@pytest.fixture(scope="module")
def demo_matrix(tmp_path_factory):
    import shutil

    if not (DEMO / "project.sqlite").is_file():
        pytest.skip("the demo cohort is not built (resources/demo)")
    copy = tmp_path_factory.mktemp("demo") / "demo"
    shutil.copytree(DEMO, copy)  # never open the shipped project for writing
    p = Project.open(copy)
    ids, D, _ = p.distance_matrix(p.current_key())
    fam = [p.get_patient(i).meta.get("family") for i in ids]
    return ids, D, fam


def test_demo_distances_are_complete_and_symmetric(demo_matrix):
    ids, D, fam = demo_matrix
    assert len(ids) == 20 and sorted(set(fam)) == ["cactus", "cauliflower", "chicken_wing", "windsock"]
    assert np.all(np.isfinite(D)) and np.allclose(D, D.T) and np.all(np.diag(D) == 0)
    assert np.all(D[~np.eye(len(ids), dtype=bool)] > 0)


def test_nearest_neighbour_is_own_family(demo_matrix):
    ids, D, fam = demo_matrix
    n = len(ids)
    nn = [int(np.argmin(np.where(np.arange(n) == i, np.inf, D[i]))) for i in range(n)]
    assert np.mean([fam[i] == fam[j] for i, j in enumerate(nn)]) >= 0.9


def test_default_rule_finds_the_four_families_in_the_plane(demo_matrix):
    """Issue 15: on four well-separated synthetic families, the default rule (the knee) at the
    paper's m = 2 chooses K = 4 by itself and the clusters are the families."""
    ids, D, fam = demo_matrix
    r = analyse(D, ids)
    assert r["m"] == 2 and r["k_method"] == "knee" and r["k"] == 4
    assert adjusted_rand_score(fam, [r["labels"][i] for i in ids]) >= 0.9
    assert adjusted_rand_score(fam, [r["agglomerative"]["labels"][i] for i in ids]) >= 0.9
    assert r["ari"]["mean"] >= 0.9


def test_the_papers_elbow_stays_reproducible(demo_matrix):
    """The paper's rule (max |second difference| of the inertia) on request, in every dimension:
    its K is the formula applied to the reported curve, and in 3-D it finds the families too
    (in the plane it may merge them: docs/ANALYSIS.md)."""
    ids, D, fam = demo_matrix
    for m in (2, 3):
        r = analyse(D, ids, k="elbow", m=m)
        I = np.asarray(r["inertia"])
        d2 = I[:-2] - 2 * I[1:-1] + I[2:]
        assert r["k_method"] == "elbow" and r["k"] == int(np.argmax(np.abs(d2))) + 2
        assert r["k_rules"]["choices"]["elbow"] == r["k"]
        if m == 3:
            assert r["k"] == 4
            assert adjusted_rand_score(fam, [r["labels"][i] for i in ids]) >= 0.9


def test_four_clusters_recover_the_families(demo_matrix):
    ids, D, fam = demo_matrix
    r = analyse(D, ids, k=4)
    labels = [r["labels"][i] for i in ids]
    assert adjusted_rand_score(fam, labels) >= 0.9
    # each cluster's medoid is a member of the cluster
    assert all(r["labels"][m] == int(c) for c, m in r["medoids"].items())


def test_shipped_demo_meshes_are_the_current_synthetic_families(tmp_path):
    """The stored matrix stands for today's ``laa_core.synthetic``: a change to the families
    must come with a rebuilt demo (its README says how)."""
    from laa_core.synthetic import make_cohort

    if not (DEMO / "project.sqlite").is_file():
        pytest.skip("the demo cohort is not built (resources/demo)")
    import shutil

    shutil.copytree(DEMO, tmp_path / "demo")  # never open the shipped project for writing
    p = Project.open(tmp_path / "demo")
    try:
        settings = p.get_setting("demo")
        # the first two shapes of each family (8 of the 20, a third of the time): they depend on the
        # family generators and on the per-shape seed
        n = settings["n_per_family"]
        fresh = make_cohort(min(2, n), seed=settings["seed"], n_verts=settings["n_verts"])
        stored = {p.get_patient(i).meta["synthetic"]: p.get_mesh(i, "laa") for i in p.laa_ids()}
    finally:
        p.close()
    assert len(stored) == 4 * n and {name for name, _, _ in fresh} <= set(stored)
    for name, _, mesh in fresh:
        assert stored[name].faces.shape == mesh.faces.shape
        assert np.allclose(stored[name].verts, mesh.verts, atol=1e-4)
