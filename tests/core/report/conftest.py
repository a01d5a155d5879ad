"""Fixtures of the report tests."""
from __future__ import annotations

import pytest

from tests.core.report.report_fixtures import build_project


@pytest.fixture(scope="session")
def cohort_project(tmp_path_factory):
    """A stored project of 8 small LAAs with distances and a clustering (read-only for tests)."""
    return build_project(tmp_path_factory.mktemp("report") / "cohort", real_shapes=False)
