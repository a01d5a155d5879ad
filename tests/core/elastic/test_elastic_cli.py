"""The ``laa-studio distance`` command."""
import json

import numpy as np
import pytest

from laa_core.cli import main
from laa_core.elastic.shapes import tube
from laa_core.io.mesh import TriMesh, save_mesh


@pytest.fixture()
def two_files(tmp_path):
    v, f = tube(12, 10)
    vb, _ = tube(12, 10, bend=0.8)
    a = save_mesh(TriMesh(v, f), tmp_path / "a.ply")
    b = save_mesh(TriMesh(vb, f), tmp_path / "b.vtp")
    return a, b


def test_cli_json_and_path(two_files, tmp_path, capsys):
    a, b = two_files
    out = tmp_path / "path.npz"
    rc = main(["distance", str(a), str(b), "--json", "--preset", "test", "--no-align", "--path-out", str(out)])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    for k in ("distance", "energy", "varifold", "iterations", "seconds", "device"):
        assert k in d
    assert d["distance"] > 0 and d["device"] == "cpu"
    assert d["distance"] == pytest.approx(np.sqrt(d["energy"]))
    z = np.load(out)
    assert z["path"].shape[1:] == (len(tube(12, 10)[0]), 3) and z["faces"].shape[1] == 3


def test_cli_plain_prints_a_number(two_files, capsys):
    a, b = two_files
    assert main(["distance", str(a), str(a), "--preset", "test"]) == 0
    assert float(capsys.readouterr().out.split()[0]) < 1e-3


def _one_line(capsys) -> str:
    """stderr of the last command: exactly one non-empty line (no traceback), returned."""
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one error line, got {len(lines)}:\n{err}"
    assert "Traceback" not in err and out == ""
    return lines[0]


def test_cli_errors_are_one_line(two_files, tmp_path, capsys):
    a, _ = two_files
    capsys.readouterr()
    assert main(["distance", str(a), str(tmp_path / "missing.ply")]) == 2
    line = _one_line(capsys)
    assert "error" in line and "missing.ply" in line
    assert main(["distance", str(a), str(a), "--preset", "nope"]) == 2
    assert "unknown elastic preset" in _one_line(capsys)
    v, f = tube(12, 10)
    metres = save_mesh(TriMesh(v / 1000.0, f), tmp_path / "m.ply")
    assert main(["distance", str(a), str(metres), "--preset", "test"]) == 2
    assert "different units" in _one_line(capsys)
