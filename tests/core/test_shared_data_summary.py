"""Without ../shared/data the real-anatomy tests skip; the test summary must then say so loudly
(a green run without them proves nothing about real scans and atria). Runs tests/conftest.py, as a
plugin, in a separate pytest on a two-test file."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

TESTS = '''
def test_on_real_data(shared_data):
    assert shared_data.is_dir()


def test_synthetic():
    assert True
'''


def _run(tmp_path, data_dir):
    (tmp_path / "test_two.py").write_text(TESTS)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "LAA_SHARED_DATA": str(data_dir)}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "tests.conftest", "-p", "no:cacheprovider",
                           "-p", "no:xvfb", "-p", "no:randomly", "test_two.py"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stdout + proc.stderr


def test_skipped_real_anatomy_tests_are_named_in_a_loud_summary(tmp_path):
    rc, out = _run(tmp_path, tmp_path / "no-such-folder")
    assert rc == 0, out
    assert "1 passed, 1 skipped" in out
    assert "REAL-ANATOMY TESTS NOT RUN" in out
    assert f"1 test(s) on real CT / real atria were SKIPPED: {tmp_path / 'no-such-folder'} is missing." in out
    assert "skipped: test_two.py::test_on_real_data" in out and "Set LAA_SHARED_DATA" in out


def test_no_banner_when_the_shared_data_is_there(tmp_path):
    (tmp_path / "data").mkdir()
    rc, out = _run(tmp_path, tmp_path / "data")
    assert rc == 0 and "2 passed" in out, out
    assert "REAL-ANATOMY" not in out and "SKIPPED" not in out
