"""Shared fixtures. Tests that read ../shared/data skip cleanly when it is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("LAA_SHARED_DATA", ROOT.parent / "shared" / "data"))
ARTIFACTS = ROOT / "test-artifacts"

# Keep the 2-core machine usable and results deterministic.
os.environ.setdefault("OMP_NUM_THREADS", "2")
# Tests never write into the real user's folders (settings, logs, demo copy).
if "LAA_STUDIO_HOME" not in os.environ:
    import tempfile

    os.environ["LAA_STUDIO_HOME"] = tempfile.mkdtemp(prefix="laa-studio-test-home-")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The project's shared real-anatomy data folder; skips when it is not there."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data folder not found at {SHARED_DATA} (set LAA_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def artifacts() -> Path:
    """A folder for screenshots and other test outputs a person can look at."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


SHARED_DATA_SKIP = "shared data folder not found"


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Say loudly when the real-anatomy tests did not run (no ../shared/data): a green run without
    them proves nothing about real scans and atria."""
    skipped = [r for r in terminalreporter.stats.get("skipped", [])
               if SHARED_DATA_SKIP in str(getattr(r, "longrepr", ""))]
    if not skipped:
        return
    tr = terminalreporter
    tr.section("REAL-ANATOMY TESTS NOT RUN", sep="!", red=True, bold=True)
    tr.line(f"{len(skipped)} test(s) on real CT / real atria were SKIPPED: {SHARED_DATA} is missing.",
            red=True, bold=True)
    tr.line("Set LAA_SHARED_DATA to the shared data folder to run them.", red=True)
    for r in skipped[:20]:
        tr.line(f"  skipped: {r.nodeid}")
