"""``laa-studio project ...`` and ``laa-studio distances``: adding meshes, listing, Ctrl-C and kill -9."""
from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest
from tests.core.cohort.cohort_testkit import cohort_meshes, cup

from laa_core.cli import main
from laa_core.elastic.presets import preset_key
from laa_core.cohort.standin import fake_distance
from laa_core.cohort.store import Project
from laa_core.io.mesh import save_mesh


@pytest.mark.filterwarnings("ignore:The VTK reader")
def test_create_add_list(tmp_path, capsys):
    root = tmp_path / "proj"
    assert main(["project", "create", str(root)]) == 0
    good = [save_mesh(m, tmp_path / f"laa{i}.ply") for i, m in enumerate(cohort_meshes(2))]
    corrupt = tmp_path / "broken.ply"
    corrupt.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 9\nthis is not a mesh\n")
    import pyvista as pv

    lines_only = tmp_path / "lines.vtk"
    pv.PolyData(np.random.default_rng(0).normal(size=(6, 3)), lines=[6, 0, 1, 2, 3, 4, 5]).save(lines_only)
    capsys.readouterr()
    rc = main(["project", "add", str(root), str(good[0]), str(corrupt), str(lines_only), str(good[1])])
    out, err = capsys.readouterr()
    assert rc == 2                              # one exit code for every rejection
    assert "rejected" in err and "broken.ply" in err and "lines.vtk" in err
    assert "added LAA-0001" in out and "added LAA-0002" in out
    assert main(["project", "add", str(root), str(good[0]), "--id", "P-9"]) == 0
    assert main(["project", "add", str(root), str(good[0]), "--id", "P-9"]) == 2   # duplicate ID
    assert "already exists" in capsys.readouterr().err
    assert main(["project", "add", str(root), str(good[0]), str(good[1]), "--id", "X"]) == 2  # 1 id, 2 meshes
    capsys.readouterr()
    assert main(["project", "list", str(root), "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [p["id"] for p in listed] == ["LAA-0001", "LAA-0002", "P-9"]
    assert all(p["state"]["laa"] and not p["state"]["scan"] for p in listed)
    assert listed[0]["laa_vertices"] == cohort_meshes(1)[0].n_verts
    assert main(["project", "list", str(root)]) == 0
    table = capsys.readouterr().out
    assert "LAA-0002" in table and "distances" in table and "3 patients" in table
    with Project.open(root) as p:
        assert p.check() == [] and len(p.patients()) == 3
    assert main(["project", "list", str(tmp_path / "nothing")]) == 2
    assert "not an LAA Studio project" in capsys.readouterr().err


def test_distances_command_and_empty_project(tmp_path, capsys, monkeypatch):
    root = tmp_path / "p"
    assert main(["project", "create", str(root)]) == 0
    assert main(["distances", str(root), "--preset", "test"]) == 2
    assert "add at least two" in capsys.readouterr().err
    with Project.open(root) as p:
        for m in cohort_meshes(3):
            p.set_mesh(p.add_patient(), "laa", m)
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    assert main(["distances", str(root), "--preset", "test", "--workers", "1"]) == 0
    out, err = capsys.readouterr()
    assert "[6/6] 100%" in err and "ETA" in err and "6 pairs computed (6 ok, 0 failed)" in out
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "no.such.module:f")
    capsys.readouterr()
    assert main(["distances", str(root)]) == 0   # the project's preset (test): nothing missing, no matcher needed
    assert "0 pairs computed" in capsys.readouterr().out


def _rows(db) -> int:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30)
    try:
        return con.execute("SELECT COUNT(*) FROM pairs").fetchone()[0]
    except sqlite3.OperationalError:
        return 0
    finally:
        con.close()


def _start(root, env):
    # Ctrl-C acts as in a terminal even when the tests run as a background job, whose SIGINT the
    # shell ignores (inherited: Python then installs no KeyboardInterrupt handler)
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from laa_core.cli import main; sys.exit(main(sys.argv[1:]))")
    return subprocess.Popen([sys.executable, "-c", code, "distances", str(root), "--preset", "test",
                             "--workers", "2"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _wait_rows(proc, db, n, timeout=60.0):
    t0 = time.monotonic()
    while _rows(db) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "the distances run made no progress"
        time.sleep(0.05)


def _reap_group(proc):
    """Wait for the killed run's worker processes to go; SIGKILL any that linger (our own group)."""
    proc.wait(10)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_then_kill_9_then_resume(tmp_path, monkeypatch, capsys):
    root = tmp_path / "p"
    meshes = cohort_meshes(4)
    with Project.create(root) as p:
        for m in meshes:
            p.set_mesh(p.add_patient(), "laa", m)
    db = root / "project.sqlite"
    env = dict(os.environ, LAA_STUDIO_MATCH_FN="laa_core.cohort.standin:fake_match",
               LAA_STUDIO_STANDIN_DELAY="0.2", OMP_NUM_THREADS="1")

    # 1. Ctrl-C: a clean stop that says how to resume
    proc = _start(root, env)
    _wait_rows(proc, db, 2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    _reap_group(proc)
    assert proc.returncode == 130, err
    assert "resume with: laa-studio distances" in err
    n1 = _rows(db)
    assert 2 <= n1 < 12

    # 2. kill -9 in the middle of the resumed run
    proc = _start(root, env)
    _wait_rows(proc, db, n1 + 3)
    os.kill(proc.pid, signal.SIGKILL)
    _reap_group(proc)
    assert proc.returncode == -signal.SIGKILL
    n2 = _rows(db)
    assert n1 + 3 <= n2 < 12
    with Project.open(root) as p:
        assert p.check() == []                     # integrity_check ok, every path file present
        assert len(p.missing_pairs(preset_key("test"))) == 12 - n2

    # 3. run again: exactly the missing pairs, none twice, the same matrix as one clean run
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", "laa_core.cohort.standin:fake_match")
    monkeypatch.delenv("LAA_STUDIO_STANDIN_DELAY", raising=False)
    assert main(["distances", str(root), "--preset", "test"]) == 0
    assert f"{12 - n2} pairs computed" in capsys.readouterr().out
    with Project.open(root) as p:
        rows = p.pair_results()
        assert len(rows) == 12 and len({(r["source"], r["target"]) for r in rows}) == 12
        assert all(r["status"] == "ok" for r in rows)
        ids, D, Dd = p.distance_matrix(preset_key("test"))
        exp = np.array([[0.0 if i == j else fake_distance(meshes[i], meshes[j]) for j in range(4)]
                        for i in range(4)])
        np.testing.assert_allclose(Dd, exp, rtol=1e-12)
        assert p.check() == []
        assert p.remove_orphan_files(min_age_s=0) <= 2        # at most the files of the pairs in flight at the kill
