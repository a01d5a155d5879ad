"""Fixtures of the cohort tests: small projects of tiny open meshes."""
from __future__ import annotations

import pytest
from tests.core.cohort.cohort_testkit import cohort_meshes

from laa_core.cohort.store import Project


@pytest.fixture
def project(tmp_path):
    """An empty project, closed after the test."""
    p = Project.create(tmp_path / "proj")
    yield p
    p.close()


@pytest.fixture
def cohort_project(tmp_path):
    """The folder of a project with 4 patients (LAA-0001..LAA-0004) that have LAA meshes."""
    root = tmp_path / "cohort"
    with Project.create(root) as p:
        for m in cohort_meshes(4):
            p.set_mesh(p.add_patient(), "laa", m)
    return root


@pytest.fixture(scope="module")
def dask_cluster():
    """An in-process Dask cluster of two single-thread workers, one per test module."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                                  silence_logs=50) as cluster:
        yield cluster
