"""One test per bad input of issue 14: each builds its damaged input, then checks the refusal
(one line, exit 2) and that nothing the user had was lost or changed."""
from __future__ import annotations

import json
import logging
import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from tests.core.bad_inputs_kit import (cohort_project, corrupt_binary_vtk, error_lines, file_checksum, good_ply, run,
                                       store_checksum, truncated_binary_ply, truncated_nii_gz)
from tests.core.cohort.cohort_testkit import cup

from laa_core.cohort import store as store_mod
from laa_core.cohort.store import DB_NAME, Project, ProjectError, RunLock
from laa_core.io.mesh import MeshError, load_mesh, save_mesh
from laa_core.io.scan import ScanError, check_gzip_complete, load_scan

STANDIN = "laa_core.cohort.standin:fake_match"


def one_error(rc, err, *words):
    lines = error_lines(err)
    assert rc == 2, err
    assert len(lines) == 1, lines
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


# ----------------------------------------------------------------------------- exports
def test_export_never_writes_the_projects_own_files(tmp_path, capsys):
    root = cohort_project(tmp_path / "p", n=2)
    with Project.open(root) as p:
        p.set_measurements("LAA-0001", {"volume_ml": 1.5})
    before, db_bytes = store_checksum(root), (root / DB_NAME).read_bytes()
    for target in (root / DB_NAME, root / f"{DB_NAME}-wal", root / "arrays" / "meshes" / "x.json",
                   root / "arrays"):   # (a folder: the file would go inside it)
        for force in ([], ["--force"]):
            rc, _, err = run(capsys, ["export", root, "--id", "LAA-0001", "--what", "measurements", "--out",
                                      target] + force)
            one_error(rc, err, "project's own files")
    assert (root / DB_NAME).read_bytes()[:16] == db_bytes[:16] == b"SQLite format 3\x00"
    assert store_checksum(root) == before


def test_export_refuses_to_overwrite_without_force_and_is_atomic(tmp_path, capsys, monkeypatch):
    root = cohort_project(tmp_path / "p", n=2)
    out = tmp_path / "out" / "laa.stl"
    assert run(capsys, ["export", root, "--id", "LAA-0001", "--what", "laa", "--out", out])[0] == 0
    first = out.read_bytes()
    out.write_bytes(b"the user's own file")
    rc, _, err = run(capsys, ["export", root, "--id", "LAA-0002", "--what", "laa", "--out", out])
    one_error(rc, err, "exists", "--force")
    assert out.read_bytes() == b"the user's own file"
    # a write that fails half-way leaves the old file and no temporary file
    import laa_core.pipeline as pipeline

    def broken_save(mesh, path):
        path.write_bytes(b"half a mesh")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pipeline, "save_mesh", broken_save)
    rc, _, err = run(capsys, ["export", root, "--id", "LAA-0002", "--what", "laa", "--out", out, "--force"])
    one_error(rc, err, "No space left")
    assert out.read_bytes() == b"the user's own file"
    assert sorted(x.name for x in out.parent.iterdir()) == ["laa.stl"]
    monkeypatch.undo()
    assert run(capsys, ["export", root, "--id", "LAA-0001", "--what", "laa", "--out", out, "--force"])[0] == 0
    assert out.read_bytes() == first


def test_export_under_a_file_and_report_into_a_folder_are_one_line(tmp_path, capsys):
    root = cohort_project(tmp_path / "p", n=2)
    a_file = tmp_path / "notes.txt"
    a_file.write_text("x")
    rc, _, err = run(capsys, ["export", root, "--id", "LAA-0001", "--what", "laa", "--out", a_file / "laa.stl"])
    one_error(rc, err, "is a file")
    rc, _, err = run(capsys, ["export", root, "--all", "--what", "laa", "--out", a_file])
    one_error(rc, err, "folder")
    rc, _, err = run(capsys, ["report", root, "--out", tmp_path])
    one_error(rc, err, "is a folder")
    rc, _, err = run(capsys, ["report", root, "--out", root / DB_NAME])
    one_error(rc, err)
    assert a_file.read_text() == "x"


# ----------------------------------------------------------------------------- scans
def test_truncated_nii_gz_is_refused(tmp_path, capsys):
    bad = truncated_nii_gz(tmp_path)
    with pytest.raises(ScanError, match="truncated"):
        load_scan(bad)
    with pytest.raises(ScanError, match="truncated"):
        check_gzip_complete(bad)
    root = cohort_project(tmp_path / "p", n=2)
    before = store_checksum(root)
    rc, _, err = run(capsys, ["import-ct", root, bad, "--id", "CT-1"])
    one_error(rc, err, "truncated")
    assert store_checksum(root) == before


def test_dicom_series_with_an_unreadable_edge_slice_is_refused(tmp_path, capsys):
    from tests.core.bad_inputs_kit import dicom_with_truncated_first_slice

    folder = dicom_with_truncated_first_slice(tmp_path)
    with pytest.raises(ScanError, match="1 DICOM file.* cannot be read .first: slice_0000.dcm"):
        load_scan(folder)
    one_error(*run(capsys, ["import-ct", tmp_path / "p", folder, "--id", "CT-1"])[::2], "incomplete")
    assert not (tmp_path / "p").exists()


def test_import_ct_has_series_option(tmp_path, capsys):
    import SimpleITK as sitk

    from laa_core.io.scan import write_dicom_series

    img = sitk.GetImageFromArray(np.zeros((3, 6, 6), np.int16) - 500)
    write_dicom_series(img, tmp_path / "dcm" / "a", series_description="A")
    write_dicom_series(img, tmp_path / "dcm" / "b", series_description="B")
    rc, _, err = run(capsys, ["import-ct", tmp_path / "p", tmp_path / "dcm", "--id", "CT-1"])
    one_error(rc, err, "2 DICOM series", "--series UID")
    rc, _, err = run(capsys, ["import-ct", tmp_path / "p", tmp_path / "dcm", "--id", "CT-1", "--series", "1.2.3"])
    one_error(rc, err, "series 1.2.3 is not in")


# ----------------------------------------------------------------------------- damaged projects
def test_empty_database_beside_array_files_is_damage_not_a_new_project(tmp_path, capsys):
    root = cohort_project(tmp_path / "p")
    files = sorted(p.name for p in (root / "arrays").rglob("*.npz"))
    assert len(files) == 4
    for name in ("-wal", "-shm"):
        (root / f"{DB_NAME}{name}").unlink(missing_ok=True)
    (root / DB_NAME).write_bytes(b"")
    with pytest.raises(ProjectError, match="empty .0 bytes. but arrays/ holds 4 files"):
        Project.open(root)
    before = file_checksum(root)
    rc, _, err = run(capsys, ["project", "add", root, good_ply(tmp_path)])
    one_error(rc, err, "restore")
    for argv in (["project", "list", root], ["distances", root], ["cluster", root]):
        one_error(*run(capsys, argv)[::2], "empty")
    assert file_checksum(root) == before
    (root / DB_NAME).unlink()     # no database at all: 'project create' does not start over the arrays
    one_error(*run(capsys, ["project", "create", root])[::2], "lost")
    assert not (root / DB_NAME).exists()
    assert sorted(p.name for p in (root / "arrays").rglob("*.npz")) == files   # nothing cleaned up


def test_schema_less_database_is_refused_and_orphan_cleanup_refuses_a_lost_database(tmp_path):
    root = cohort_project(tmp_path / "p")
    (root / DB_NAME).unlink()
    for name in ("-wal", "-shm"):
        (root / f"{DB_NAME}{name}").unlink(missing_ok=True)
    con = sqlite3.connect(root / DB_NAME)
    con.execute("CREATE TABLE unrelated (x)")
    con.execute("DROP TABLE unrelated")
    con.close()
    with pytest.raises(ProjectError, match="without the project tables"):
        Project.open(root)
    (root / DB_NAME).unlink()
    # a database that points at no file while arrays/ is full: clean-up deletes nothing
    with Project.create(tmp_path / "q") as q:
        pass
    import shutil

    shutil.copytree(root / "arrays", tmp_path / "q" / "arrays", dirs_exist_ok=True)
    with Project.open(tmp_path / "q") as q:
        with pytest.raises(ProjectError, match="lost database"):
            q.remove_orphan_files(min_age_s=0)
    assert len(list((tmp_path / "q" / "arrays").rglob("*.npz"))) == 4


def _zero_pages(db, start=4096, n=8192):
    with open(db, "r+b") as fh:
        fh.seek(start)
        fh.write(b"\0" * n)


def _checkpointed_cohort(root, n=12):
    """A project with enough rows to span several pages, its WAL folded into the database file."""
    cohort_project(root, n=n)
    with Project.open(root) as p:
        for i in range(200):
            p.set_setting(f"k{i}", "x" * 200)
    con = sqlite3.connect(root / DB_NAME)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.execute("PRAGMA journal_mode = DELETE")
    con.close()
    return root


def test_malformed_database_refuses_reads_and_writes_and_check_reports_it(tmp_path, capsys, monkeypatch):
    root = _checkpointed_cohort(tmp_path / "p")
    _zero_pages(root / DB_NAME)
    before = file_checksum(root)
    with pytest.raises(ProjectError, match="damaged"):
        Project.open(root)
    rc, _, err = run(capsys, ["project", "list", root])
    one_error(rc, err, "damaged", "project check", "backup")
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    for argv in (["cluster", root], ["distances", root, "--workers", "1"],
                 ["project", "add", root, good_ply(tmp_path)]):
        one_error(*run(capsys, argv)[::2], "damaged")
    assert file_checksum(root) == before          # not one byte written
    rc, out, err = run(capsys, ["project", "check", root])
    assert rc == 2 and "problem:" in out and len(error_lines(err)) == 1
    with Project.open(root, allow_damaged=True) as p:
        with pytest.raises(ProjectError, match="damaged"):
            p.set_setting("x", 1)
    assert file_checksum(root) == before


def test_damage_that_reads_would_not_notice_is_found_on_open(tmp_path, capsys):
    """An index page zeroed: the tables still read, so without the check on opening 'list' would
    print a table and 'cluster' would write into the damaged file."""
    root = _checkpointed_cohort(tmp_path / "p")
    with Project.open(root) as p:
        for a in p.patient_ids():
            for b in p.patient_ids():
                if a != b:
                    p.save_pair(a, b, "K", {"distance": 1.0})
    con = sqlite3.connect(root / DB_NAME)
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.execute("PRAGMA journal_mode = DELETE")
    page = con.execute("SELECT rootpage FROM sqlite_master WHERE name = 'sqlite_autoindex_pairs_1'").fetchone()[0]
    size = con.execute("PRAGMA page_size").fetchone()[0]
    con.close()
    _zero_pages(root / DB_NAME, start=(page - 1) * size, n=size)
    con = sqlite3.connect(f"file:{root / DB_NAME}?mode=ro", uri=True)
    assert con.execute("SELECT COUNT(*) FROM patients").fetchone()[0] == 12   # reads still work
    assert con.execute("PRAGMA quick_check").fetchone()[0] != "ok"
    con.close()
    before = file_checksum(root)
    one_error(*run(capsys, ["project", "list", root])[::2], "damaged", "project check")
    one_error(*run(capsys, ["project", "add", root, good_ply(tmp_path)])[::2], "damaged")
    assert file_checksum(root) == before


def test_project_check_finds_missing_damaged_and_stale_files(tmp_path, capsys):
    root = cohort_project(tmp_path / "p")
    rc, out, _ = run(capsys, ["project", "check", root])
    assert rc == 0 and "ok (4 patients" in out
    with Project.open(root) as p:
        p.save_pair("LAA-0001", "LAA-0002", "K", {"distance": 1.0})
        files = {r[0]: r[2] for r in p._q("SELECT patient_id, kind, file FROM meshes")}
        p._conn.execute("UPDATE pairs SET source_sha = 'changed'")   # a result on an older mesh
    (root / files["LAA-0003"]).unlink()
    (root / files["LAA-0004"]).write_bytes(b"PK\x03\x04 not a zip")
    rc, out, err = run(capsys, ["project", "check", root])
    assert rc == 2, out
    assert "missing file" in out and "LAA-0003" in out
    assert "damaged file" in out and "LAA-0004" in out
    assert "1 stale pair results" in out
    one_error(rc, err, "3 problems")
    rc, out, err = run(capsys, ["project", "check", root, "--remove-stale"])
    assert "removed 1 stale pair results" in out and "stale" not in out.split("results", 1)[1]
    one_error(rc, err, "2 problems")
    with Project.open(root) as p:
        assert p.pair_results() == []


def test_project_backup_is_a_complete_project(tmp_path, capsys):
    root = cohort_project(tmp_path / "p")
    with Project.open(root) as p:
        p.save_pair("LAA-0001", "LAA-0002", "K", {"distance": 1.5, "path": np.zeros((2, 51, 3)),
                                                  "faces": cup().faces})
    dest = tmp_path / "copy"
    rc, out, _ = run(capsys, ["project", "backup", root, "--out", dest])
    assert rc == 0 and "5 array files" in out
    assert store_checksum(dest) == store_checksum(root)
    with Project.open(dest) as q:
        assert q.check(deep=True) == [] and q.distance_matrix("K")[2][0, 1] == 1.5
    one_error(*run(capsys, ["project", "backup", root, "--out", dest])[::2], "exists")
    one_error(*run(capsys, ["project", "backup", root, "--out", root / "inside"])[::2], "inside")


def test_read_only_project_opens_read_only(tmp_path, capsys, monkeypatch):
    root = cohort_project(tmp_path / "p")
    before = store_checksum(root)
    # running as root, chmod cannot make a folder read-only: the probe is what decides
    monkeypatch.setattr(store_mod, "_writable", lambda r: False)
    with Project.open(root) as p:
        assert p.read_only and len(p.patients()) == 4
        with pytest.raises(ProjectError, match="read-only"):
            p.add_patient()
        with pytest.raises(ProjectError, match="read-only"):
            p.set_mesh("LAA-0001", "laa", cup(radius=3))
    rc, out, err = run(capsys, ["project", "list", root])
    assert rc == 0 and "4 patients" in out and "read-only" in err
    one_error(*run(capsys, ["project", "add", root, good_ply(tmp_path)])[::2], "read-only")
    one_error(*run(capsys, ["distances", root])[::2], "read-only")
    assert store_checksum(root) == before


# ----------------------------------------------------------------------------- distances
def test_failed_distance_run_leaves_the_settings(tmp_path, capsys, monkeypatch):
    root = cohort_project(tmp_path / "p", n=3)
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    assert run(capsys, ["distances", root, "--preset", "test", "--workers", "1"])[0] == 0
    with Project.open(root) as p:
        settings, n_ok = p.settings(), len(p.pair_results(status="ok"))
    assert n_ok == 6
    assert settings["preset"] == "test" and settings["distance_key"]["preset"] == "test"  # a run that ran
    before = store_checksum(root)
    from laa_core.cohort import jobs

    def unreachable(*a, **k):   # as _run_dask says when the scheduler does not answer (after 30 s)
        raise ProjectError("cannot reach the Dask scheduler at tcp://127.0.0.1:9")

    monkeypatch.setattr(jobs, "_run_dask", unreachable)
    rc, _, err = run(capsys, ["distances", root, "--preset", "laa", "--scheduler", "tcp://127.0.0.1:9"])
    one_error(rc, err, "Dask scheduler")
    assert store_checksum(root) == before
    with Project.open(root) as p:   # a missing mesh file: refused before any setting changes
        (root / p._q("SELECT file FROM meshes LIMIT 1")[0][0]).unlink()
    one_error(*run(capsys, ["distances", root, "--preset", "laa", "--workers", "1"])[::2], "missing or damaged")
    with Project.open(root) as p:
        assert p.settings() == settings and len(p.pair_results(status="ok")) == 6
    assert before != store_checksum(root)   # (only the deleted file differs)


def test_cuda_without_a_gpu_is_an_error_before_any_pair(tmp_path, capsys, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    root = cohort_project(tmp_path / "p", n=3)
    before = store_checksum(root)
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    rc, _, err = run(capsys, ["distances", root, "--device", "cuda", "--preset", "test"])
    one_error(rc, err, "no CUDA GPU", "--device cpu")
    one_error(*run(capsys, ["distances", root, "--device", "tpu"])[::2], "unknown")
    assert store_checksum(root) == before


def test_run_lock_names_its_holder_and_stale_locks_are_taken_over(tmp_path, capsys, monkeypatch):
    root = cohort_project(tmp_path / "p", n=3)
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    with RunLock(root, "distances"):
        rc, _, err = run(capsys, ["distances", root, "--preset", "test", "--workers", "1"])
        one_error(rc, err, "another distances run", f"process {os.getpid()}")
    with Project.open(root) as p:
        assert p.pair_results() == []
    # a lock left by a process that is gone (kill -9) does not block the next run
    (root / ".distances.lock").write_text(json.dumps({"pid": 2 ** 22 + 7, "host": os.uname().nodename,
                                                      "started": "then"}))
    assert run(capsys, ["distances", root, "--preset", "test", "--workers", "1"])[0] == 0
    assert not (root / ".distances.lock").exists()


# ----------------------------------------------------------------------------- meshes
def test_truncated_and_corrupt_binary_meshes_are_one_line_not_a_crash(tmp_path, capsys):
    root = cohort_project(tmp_path / "p", n=2)
    before = store_checksum(root)
    for bad, words in ((truncated_binary_ply(tmp_path), ("truncated or damaged",)),
                       (corrupt_binary_vtk(tmp_path), ("damaged",))):
        with pytest.raises(MeshError):
            load_mesh(bad)
        rc, _, err = run(capsys, ["project", "add", root, bad])
        assert rc == 2 and len(error_lines(err)) == 1 and "rejected" in err and words[0] in err
        one_error(*run(capsys, ["import-atrium", root, bad, "--id", "A-1"])[::2], *words)
        one_error(*run(capsys, ["distance", bad, good_ply(tmp_path)])[::2], *words)
    assert store_checksum(root) == before


def test_large_mesh_is_decimated_to_the_budget_with_a_message(tmp_path, capsys, monkeypatch):
    from laa_core.io import mesh_check

    monkeypatch.setattr(mesh_check, "LAA_FACE_BUDGET", 1500)
    big = save_mesh(cup(n_around=60, n_rings=40), tmp_path / "big.ply")    # 4,740 faces
    root = tmp_path / "p"
    assert run(capsys, ["project", "create", root])[0] == 0
    rc, out, _ = run(capsys, ["project", "add", root, big])
    assert rc == 0 and "decimated from 4740 to" in out and "budget is 1500 faces" in out
    with Project.open(root) as p:
        m = p.get_mesh("LAA-0001")
    assert 1000 < m.n_faces <= 1500
    from laa_core.io.mesh_check import boundary_loops

    assert len(boundary_loops(m)) == 1       # still an open LAA, ostium kept


# ----------------------------------------------------------------------------- privacy
def test_library_messages_and_the_store_carry_no_file_names(tmp_path, capsys, caplog):
    folder = tmp_path / "Doe_Jane_MRN0012345"
    folder.mkdir()
    bad = corrupt_binary_vtk(folder)
    trunc = folder / "Doe_Jane.vtk"
    data = save_mesh(cup(n_around=30, n_rings=20), tmp_path / "t.vtk").read_bytes()
    trunc.write_bytes(data[: len(data) // 2])
    with caplog.at_level(logging.DEBUG):
        for p in (bad, trunc):
            with pytest.raises(MeshError) as exc:
                load_mesh(p)
            assert "MRN0012345" not in str(exc.value)
    assert caplog.records and "Doe" not in caplog.text and "MRN" not in caplog.text
    from laa_core.system import RedactFilter

    rec = logging.LogRecord("vtk", logging.WARNING, __file__, 1, "cannot open %s", (str(trunc),), None)
    RedactFilter().filter(rec)
    assert "Doe" not in rec.getMessage() and "<path>" in rec.getMessage()
    root = tmp_path / "p"
    run(capsys, ["project", "create", root])
    good = save_mesh(cup(), folder / "Doe_Jane_laa.ply")
    assert run(capsys, ["project", "add", root, good])[0] == 0
    con = sqlite3.connect(root / DB_NAME)
    dump = "\n".join(con.iterdump())
    con.close()
    assert "Doe" not in dump and "MRN" not in dump and "file-" in dump
    assert not [p for p in root.rglob("*") if "Doe" in p.name]


# ----------------------------------------------------------------------------- smaller
def test_import_atrium_over_an_existing_patient_needs_replace(tmp_path, capsys):
    root = cohort_project(tmp_path / "p", n=3)
    with Project.open(root) as p:
        p.save_pair("LAA-0001", "LAA-0002", "K", {"distance": 1.0})
        p.save_pair("LAA-0002", "LAA-0001", "K", {"distance": 1.0})
    before = store_checksum(root)
    atrium = save_mesh(cup(n_around=20, n_rings=10), tmp_path / "atrium.ply")
    rc, _, err = run(capsys, ["import-atrium", root, atrium, "--id", "LAA-0001"])
    one_error(rc, err, "already exists", "--replace", "2 pair distances")
    assert store_checksum(root) == before


def _clustered_project(tmp_path, capsys, monkeypatch) -> Path:
    """A 6-patient project with its distances (stand-in matcher) and a K = 2 clustering."""
    root = cohort_project(tmp_path / "p", n=6)
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    assert run(capsys, ["distances", root, "--preset", "test", "--workers", "1"])[0] == 0
    assert run(capsys, ["cluster", root, "--k", "2", "--runs", "5"])[0] == 0
    return root


def test_place_validates_landmarks(tmp_path, capsys, monkeypatch):
    root = _clustered_project(tmp_path, capsys, monkeypatch)
    before = store_checksum(root)
    new = good_ply(tmp_path, radius=9.5)
    for bad, words in (("0", ("too few", "at least 3")), ("-5", ("too few",)), ("2", ("too few",)),
                       ("auto", ("'all'",)), ("many", ("'all'",))):
        one_error(*run(capsys, ["place", root, new, "--landmarks", bad])[::2], *words)
    rc, out, _ = run(capsys, ["place", root, new, "--landmarks", "3"])
    assert rc == 0 and "matched against 3 members" in out
    assert run(capsys, ["place", root, new, "--landmarks", "all"])[0] == 0
    assert store_checksum(root) == before       # placing never changes the cohort


def test_export_file_refuses_any_enclosing_projects_files_and_writes_atomically(tmp_path):
    """The helper behind the GUI's report and animation exports and the CLI's outputs."""
    from laa_core.cohort.store import protected_paths
    from laa_core.io.files import OutputError, export_file

    root = cohort_project(tmp_path / "p", n=2)
    before = store_checksum(root)
    for target in (root / DB_NAME, root / "arrays" / "meshes" / "anim.gif", root / "arrays" / "new" / "x.gif"):
        with pytest.raises(OutputError, match="project's own files"):
            export_file(target, lambda tmp: tmp.write_bytes(b"GIF89a"), force=True,
                        protected=protected_paths(out=target))
    assert store_checksum(root) == before and not (root / "arrays" / "new").exists()
    out = export_file(root / "anim.gif", lambda tmp: tmp.write_bytes(b"GIF89a"), protected=protected_paths(out=root))
    assert out.read_bytes() == b"GIF89a" and not list(root.glob(".tmp-*"))
    with pytest.raises(OutputError, match="exists"):
        export_file(out, lambda tmp: tmp.write_bytes(b"x"))
    assert out.read_bytes() == b"GIF89a"


def test_import_atrium_replace_says_what_is_recomputed_and_does_it(tmp_path, capsys, monkeypatch):
    from tests.core.surface.surface_shapes import ball_with_finger

    from laa_core.surface import mask_to_mesh

    img, tip, _ = ball_with_finger(spacing=1.5)
    atrium = save_mesh(mask_to_mesh(img), tmp_path / "atrium.vtp")
    root = cohort_project(tmp_path / "p", n=2)
    assert run(capsys, ["import-atrium", root, atrium, "--id", "PAT-1", "--apex", *tip])[0] == 0
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    assert run(capsys, ["distances", root, "--preset", "test", "--workers", "1"])[0] == 0
    with Project.open(root) as p:
        assert len(p.pair_results()) == 6
    before = store_checksum(root)
    one_error(*run(capsys, ["import-atrium", root, atrium, "--id", "PAT-1", "--apex", *tip])[::2],
              "--replace", "deletes its 4 pair distances")
    assert store_checksum(root) == before
    rc, out, err = run(capsys, ["import-atrium", root, atrium, "--id", "PAT-1", "--replace", "--apex", *tip])
    assert rc == 0 and "replacing its atrium" in err and "0 of PAT-1's 4 pair distances deleted (the LAA did not " \
        "change)" in err
    img2, tip2, _ = ball_with_finger(spacing=1.5, r_finger=6.0, length=28.0)   # another appendage
    other = save_mesh(mask_to_mesh(img2), tmp_path / "atrium2.vtp")
    rc, out, err = run(capsys, ["import-atrium", root, other, "--id", "PAT-1", "--replace", "--apex", *tip2])
    assert rc == 0 and "4 of PAT-1's 4 pair distances deleted; compute them again" in err
    with Project.open(root) as p:
        left = [(r["source"], r["target"]) for r in p.pair_results()]
    assert left == [("LAA-0001", "LAA-0002"), ("LAA-0002", "LAA-0001")]   # PAT-1's 4 are gone


# ----------------------------------------------------------------------------- empty segmentations
def _noise_ct(tmp_path, name="noise.nii.gz", value=None):
    """A 24 x 24 x 20 volume of 1 mm voxels: noise in HU, or every voxel ``value``."""
    import SimpleITK as sitk

    arr = (np.random.default_rng(0).normal(size=(20, 24, 24)) * 300).clip(-1000, 2000).astype(np.int16)
    if value is not None:
        arr[:] = value
    path = tmp_path / name
    sitk.WriteImage(sitk.GetImageFromArray(arr), str(path), True)
    return path


def _labels_like(image, value):
    import SimpleITK as sitk

    lab = sitk.Image(image.GetSize(), sitk.sitkUInt8) + int(value)
    lab.CopyInformation(image)
    return lab


def _one_patient_given(tmp_path, atrium=None, scan=True):
    """``(root, pid, checksum)``: a 2-patient cohort project whose first patient has ``atrium``
    (a TriMesh, when given) and a noise scan (``scan``); the checksum of its store before the
    test acts."""
    root = cohort_project(tmp_path / "p", n=2)
    with Project.open(root) as p:
        pid = p.patient_ids()[0]
        if atrium is not None:
            p.set_mesh(pid, "atrium", atrium)
        if scan:
            p.set_scan(pid, load_scan(_noise_ct(tmp_path, "old.nii.gz")).image)
    return root, pid, store_checksum(root)


@pytest.mark.parametrize("value, words", [(0, "no left atrium was found in noise.nii.gz"),
                                          (1, "marks 100 % of the scan as atrium")])
def test_an_empty_or_all_ones_segmentation_stores_nothing_and_replaces_nothing(tmp_path, value, words):
    # import_ct stored the scan and the empty mask first: a new patient was left half imported,
    # and an existing patient's scan and mask were overwritten by the refused import.
    from laa_core.pipeline import PipelineError, import_ct

    root, pid, before = _one_patient_given(tmp_path)
    ct = _noise_ct(tmp_path)
    for who in ("NEW-1", pid):
        with pytest.raises(PipelineError, match=words):
            import_ct(root, ct, who, segmenter=lambda img: _labels_like(img, value))
        assert store_checksum(root) == before, who
    with Project.open(root) as p:
        assert "NEW-1" not in p.patient_ids() and p.check() == []


def test_accept_mask_refuses_a_mask_of_the_whole_scan(tmp_path):
    from laa_core.pipeline import PipelineError, accept_mask

    root = cohort_project(tmp_path / "p", n=2)
    with Project.open(root) as p:
        pid = p.patient_ids()[0]
        p.set_scan(pid, load_scan(_noise_ct(tmp_path)).image)
        scan = p.get_scan(pid)
    before = store_checksum(root)
    with pytest.raises(PipelineError, match="marks 100 %"):
        accept_mask(root, pid, _labels_like(scan, 1))
    assert store_checksum(root) == before


def test_segment_cli_writes_no_label_file_when_no_atrium_is_found(tmp_path, capsys):
    # It wrote an empty label file and exited 0 ({"atrium_ml": 0.0}).
    ct = _noise_ct(tmp_path, "flat.nii.gz", value=0)
    rc, out, err = run(capsys, ["segment", ct, "--out", tmp_path / "seg.nii.gz", "--quiet"])
    one_error(rc, err, "no left atrium was found in flat.nii.gz", "do not look like a contrast CT")
    assert not (tmp_path / "seg.nii.gz").exists()


# ----------------------------------------------------------------------------- place: the LAA checks
def test_place_refuses_the_meshes_project_add_refuses(tmp_path, capsys, monkeypatch):
    # place only repaired the mesh: an LAA in metres (0.03 mm across), one scaled x1000 and a whole
    # atrium were placed in a cluster, 'confidence 1.000', where 'project add' refuses each of them.
    from laa_core.io.mesh import TriMesh

    root = _clustered_project(tmp_path, capsys, monkeypatch)
    before = store_checksum(root)
    laa = cup(radius=9.5)
    bad = {"metres.ply": (TriMesh(laa.verts / 1000.0, laa.faces), "metres"),
           "x1000.ply": (TriMesh(laa.verts * 1000.0, laa.faces), "x1000"),
           "atrium.vtp": (load_mesh(Path(__file__).parents[1] / "data" / "real_ct_atrium.vtp"), "whole atrium")}
    for name, (mesh, words) in bad.items():
        path = save_mesh(mesh, tmp_path / name)
        for argv in (["place", root, path], ["project", "add", root, path]):
            line = one_error(*run(capsys, argv)[::2], words)
            assert name in line, line
    assert run(capsys, ["place", root, good_ply(tmp_path, radius=9.5)])[0] == 0
    assert store_checksum(root) == before


# ----------------------------------------------------------------------------- a typo in --apex
@pytest.mark.parametrize("apex", [["nan", "0", "0"], ["0", "inf", "0"]])
def test_a_non_finite_apex_replaces_nothing(tmp_path, capsys, apex):
    # import-atrium stored (with --replace: replaced) the atrium before the tip was checked, and
    # said 'the atrium is stored ... place it with laa-studio clip'; the old LAA, plane and
    # distances then belonged to another atrium. A new patient was created from the typo.
    from laa_core.io.mesh import TriMesh
    from laa_core.pipeline import PipelineError, import_atrium

    atrium = Path(__file__).parents[1] / "data" / "real_ct_atrium.vtp"
    m = load_mesh(atrium)
    other = save_mesh(TriMesh((m.verts - m.verts.mean(0)) * 1.1 + m.verts.mean(0), m.faces), tmp_path / "big.ply")
    root, pid, before = _one_patient_given(tmp_path, atrium=m, scan=False)
    for argv in (["import-atrium", root, other, "--id", pid, "--replace", "--apex", *apex],
                 ["import-atrium", root, other, "--id", "NEW-1", "--apex", *apex]):
        one_error(*run(capsys, argv)[::2], "three finite numbers")
        assert store_checksum(root) == before, argv
    with pytest.raises(PipelineError, match="three finite numbers"):
        import_atrium(root, pid, other, apex=[float(a) for a in apex])
    assert store_checksum(root) == before


def test_a_refused_ostium_on_replace_removes_what_was_cut_from_the_old_atrium(tmp_path, capsys):
    # import-atrium --replace stored the new atrium, and when its ostium was refused the patient's
    # old plane, LAA, measurements and distances stayed beside an atrium they were not cut from
    # (the cohort went on comparing an LAA of the replaced atrium). Now they are removed, and said.
    import pyvista as pv

    from laa_core.io.mesh import TriMesh

    m = load_mesh(Path(__file__).parents[1] / "data" / "real_ct_atrium.vtp")
    s = pv.Sphere(radius=25.0, theta_resolution=60, phi_resolution=60).triangulate()
    ball = save_mesh(TriMesh(np.asarray(s.points, float) + m.verts.mean(0), s.faces.reshape(-1, 4)[:, 1:]),
                     tmp_path / "ball.ply")  # a body with no protrusion: no appendage to propose
    root = cohort_project(tmp_path / "p", n=3)
    with Project.open(root) as p:
        pid, other, third = p.patient_ids()
        p.set_mesh(pid, "atrium", m)
        p.set_plane(pid, m.verts.mean(0), (1.0, 0.0, 0.0))
        p.set_measurements(pid, {"volume_ml": 3.0})
        for a, b in ((pid, other), (other, pid), (other, third)):
            p.save_pair(a, b, "K", {"distance": 1.0})
        kept_laa = p.get_mesh(other, "laa").n_verts
    rc, _, err = run(capsys, ["import-atrium", root, ball, "--id", pid, "--replace"])
    assert rc == 2 and "replacing its atrium, ostium plane, LAA and measurements" in err
    line = error_lines(err)[-1]
    assert "the atrium is stored but no ostium plane was proposed" in line
    assert "its old LAA, ostium plane and measurements and 2 pair distances were removed" in line
    with Project.open(root) as p:
        assert p.get_mesh(pid, "atrium").n_verts == s.n_points
        assert p.get_mesh(pid, "laa") is None and p.get_plane(pid) is None and p.get_measurements(pid) is None
        assert [(r["source"], r["target"]) for r in p.pair_results()] == [(other, third)]
        assert p.get_mesh(other, "laa").n_verts == kept_laa  # the others keep theirs
        assert p.check(deep=True) == []
    # A new patient: the atrium stays stored for a plane placed by hand; nothing is said removed.
    rc, _, err = run(capsys, ["import-atrium", root, ball, "--id", "NEW-1"])
    line = one_error(rc, err, "the atrium is stored but no ostium plane was proposed")
    assert "removed" not in line


def test_segment_cli_prints_the_scans_warnings(tmp_path, capsys, monkeypatch):
    # 'segment' never showed the scan's warnings (intensities that are not HU, another modality).
    from laa_core.segmentation import inference

    ct = _noise_ct(tmp_path, "flat.nii.gz", value=0)
    monkeypatch.setattr(inference, "segment", lambda image, **kw: _cube(image))
    rc, out, err = run(capsys, ["segment", ct, "--out", tmp_path / "seg.nii.gz", "--quiet"])
    assert rc == 0, err
    assert "warning: intensities 0..0 do not look like a contrast CT" in err


def _cube(image):
    import SimpleITK as sitk

    arr = np.zeros(sitk.GetArrayViewFromImage(image).shape, np.uint8)
    arr[1:19, 2:22, 2:22] = 1  # 34 mm across: at least an atrium's size (ATRIUM_REFUSE)
    lab = sitk.GetImageFromArray(arr)
    lab.CopyInformation(image)
    return lab


def test_plane_and_measurements_are_exported_as_json_only(tmp_path, capsys):
    # export --what measurements --out m.stl wrote JSON into m.stl without a word.
    root = cohort_project(tmp_path / "p", n=2)
    with Project.open(root) as p:
        p.set_measurements("LAA-0001", {"volume_ml": 1.5})
    before = store_checksum(root)
    for name in ("m.stl", "m.nii.gz", "m.txt"):
        one_error(*run(capsys, ["export", root, "--id", "LAA-0001", "--what", "measurements", "--out",
                                tmp_path / name])[::2], f"{name}: the measurements are written as .json")
        assert not (tmp_path / name).exists()
    rc, out, _ = run(capsys, ["export", root, "--id", "LAA-0001", "--what", "measurements", "--out", tmp_path / "m.JSON"])
    assert rc == 0 and json.loads((tmp_path / "m.JSON").read_text())["volume_ml"] == 1.5
    assert store_checksum(root) == before


def test_every_command_a_message_suggests_exists(tmp_path, capsys):
    # The patient report said "`laa-studio list` shows the IDs": there is no such command
    # ('laa-studio project list DIR').
    import re

    from laa_core.cli import command_names

    repo = Path(__file__).parents[2]
    names = command_names()
    actions = {"create", "add", "check", "backup", "list"}
    for f in sorted((repo / "laa_core").rglob("*.py")) + sorted((repo / "app").rglob("*.py")):
        for cmd, sub in re.findall(r"laa-studio ([a-z][a-z-]+)(?: ([a-z][a-z-]+))?", f.read_text()):
            assert cmd in names, (f.name, cmd)
            if cmd == "project":
                assert sub in actions, (f.name, sub)
    root = cohort_project(tmp_path / "p", n=2)
    line = one_error(*run(capsys, ["report", root, "--patient", "NOPE", "--out", tmp_path / "r.pdf"])[::2])
    assert f"'laa-studio project list {root}' shows the IDs" in line, line


def test_import_ct_into_a_damaged_project_is_refused_before_segmenting(tmp_path):
    from laa_core.pipeline import import_ct

    root = cohort_project(tmp_path / "p", n=2)
    for side in ("-wal", "-shm"):
        (root / f"{DB_NAME}{side}").unlink(missing_ok=True)
    (root / DB_NAME).write_bytes(b"these are notes, not a database\n" * 50)
    before = file_checksum(root)
    with pytest.raises(Exception, match="restore"):
        import_ct(root, _noise_ct(tmp_path), "NEW-1",
                  segmenter=lambda img: pytest.fail("segmented for a project that cannot store the result"))
    assert file_checksum(root) == before


# ----------------------------------------------------------------------------- an LAA in cm
def _ct_fixture_laa():
    """The LAA cut from the shipped CT atrium at the reader's plane (69 mm across, 5.9 mL)."""
    from laa_core.surface import Plane, clip_laa

    ref = json.loads((Path(__file__).parents[2] / "benchmarks" / "ostium_reference.json").read_text())
    ref = next(c for c in ref["cases"] if c["case"] == "ct_cnn")
    atrium = load_mesh(Path(__file__).parents[1] / "data" / "real_ct_atrium.vtp")
    return clip_laa(atrium, Plane(ref["origin"], ref["normal"]))


def test_an_laa_in_centimetres_is_refused_and_a_small_one_in_mm_is_not(tmp_path, capsys):
    # An LAA in cm (2.6-6.9 mm across for the 47 LAAs cut from our atria) was added with only a
    # warning ('unusual ... check its units') above the 4 mm bound: a cohort member a tenth of
    # its size, its distances to every other patient meaningless. Here the largest such LAA.
    from laa_core.io.mesh import TriMesh

    laa = _ct_fixture_laa()
    root = cohort_project(tmp_path / "p", n=2)
    before = store_checksum(root)
    cm = save_mesh(TriMesh(laa.verts / 10.0, laa.faces), tmp_path / "laa_cm.ply")
    line = one_error(*run(capsys, ["project", "add", root, cm])[::2], "laa_cm.ply", "6.90 mm across",
                     "probably in centimetres (x10: 69 mm across)", "convert it to mm")
    assert store_checksum(root) == before, line
    # The smallest legitimate LAA we produce is 26 mm across (kit_ssm_la_01 scaled x0.8): a copy
    # of the fixture's LAA scaled to 26 mm is added, with no size warning.
    small = save_mesh(TriMesh(laa.verts * (26.0 / 69.0), laa.faces), tmp_path / "small.ply")
    rc, out, err = run(capsys, ["project", "add", root, small])
    assert rc == 0 and "across" not in out + err, out + err


# ----------------------------------------------------------------------------- a tip far away
def test_an_apex_far_from_the_atrium_replaces_nothing(tmp_path, capsys):
    # --apex 1 km away (finite) was checked only by the ostium search, after import-atrium had
    # stored the new atrium: with --replace the patient's atrium was replaced and its old LAA,
    # plane, measurements and distances removed because of a typo in the tip.
    from laa_core.io.mesh import TriMesh
    from laa_core.pipeline import PipelineError, import_atrium, import_ct

    m = load_mesh(Path(__file__).parents[1] / "data" / "real_ct_atrium.vtp")
    other = save_mesh(TriMesh((m.verts - m.verts.mean(0)) * 1.1 + m.verts.mean(0), m.faces), tmp_path / "big.ply")
    root, pid, before = _one_patient_given(tmp_path, atrium=m, scan=False)
    far = [str(m.verts[0, 0] + 1e6), str(m.verts[0, 1]), str(m.verts[0, 2])]
    for argv in (["import-atrium", root, other, "--id", pid, "--replace", "--apex", *far],
                 ["import-atrium", root, other, "--id", "NEW-1", "--apex", *far]):
        rc, _, err = run(capsys, argv)
        assert rc == 2 and "Traceback" not in err, err
        line = error_lines(err)[-1]
        assert "mm from the atrium surface (at most 15 mm)" in line and "nothing was stored" in line, line
        assert store_checksum(root) == before, argv
    with pytest.raises(PipelineError, match="mm from the atrium surface"):
        import_atrium(root, pid, other, apex=[float(a) for a in far])
    # import_ct: a tip outside the scan is refused before the CNN runs.
    with pytest.raises(PipelineError, match="mm outside the scan"):
        import_ct(root, _noise_ct(tmp_path), pid, apex=[1e6, 0.0, 0.0],
                  segmenter=lambda img: pytest.fail("segmented with a tip outside the scan"))
    assert store_checksum(root) == before


def test_import_ct_refuses_an_apex_far_from_the_segmented_atrium_before_storing(tmp_path):
    # Inside the scan's box but 15+ mm from the atrium the CNN found: refused before the scan and
    # mask are stored (the ostium search refused it only after they had been).
    from laa_core.pipeline import PipelineError, import_ct

    import SimpleITK as sitk

    root = cohort_project(tmp_path / "p", n=2)
    before = store_checksum(root)
    ct = tmp_path / "ct.nii.gz"  # 60 mm cube of 1 mm voxels from the origin
    sitk.WriteImage(sitk.GetImageFromArray(np.full((60, 60, 60), 300, np.int16)), str(ct))

    def atrium(image):  # voxels 20..49 (27 mL, above MIN_ATRIUM_ML): the atrium 30 mm from the scan's corner
        arr = np.zeros((60, 60, 60), np.uint8)
        arr[20:50, 20:50, 20:50] = 1
        lab = sitk.GetImageFromArray(arr)
        lab.CopyInformation(image)
        return lab

    with pytest.raises(PipelineError, match="mm from the atrium surface"):
        import_ct(root, ct, "NEW-1", apex=[2.0, 2.0, 2.0], segmenter=atrium)
    assert store_checksum(root) == before


# ----------------------------------------------------------------------------- 'replacing ...' only when it happens
def test_replacing_is_said_only_when_the_replacement_happens(tmp_path, capsys, monkeypatch):
    # 'replacing its scan, segmentation, ...' was printed before the import's checks, so a refused
    # import (an empty segmentation, an atrium in cm) said it replaced what it then left alone.
    import laa_core.segmentation as seg
    from laa_core.io.mesh import TriMesh

    m = load_mesh(Path(__file__).parents[1] / "data" / "real_ct_atrium.vtp")
    root, pid, before = _one_patient_given(tmp_path, atrium=m)
    monkeypatch.setattr(seg, "segment", lambda image, **kw: _labels_like(image, 0), raising=False)
    rc, _, err = run(capsys, ["import-ct", root, _noise_ct(tmp_path), "--id", pid, "--replace"])
    one_error(rc, err, "no left atrium was found")
    assert "replacing" not in err
    cm = save_mesh(TriMesh(m.verts / 10.0, m.faces), tmp_path / "atrium_cm.ply")
    rc, _, err = run(capsys, ["import-atrium", root, cm, "--id", pid, "--replace"])
    one_error(rc, err, "centimetres")
    assert "replacing" not in err
    assert store_checksum(root) == before
    # A replacement that happens still says so, before its result.
    big = save_mesh(TriMesh((m.verts - m.verts.mean(0)) * 1.1 + m.verts.mean(0), m.faces), tmp_path / "big.ply")
    rc, out, err = run(capsys, ["import-atrium", root, big, "--id", pid, "--replace"])
    assert "replacing its atrium, ostium plane, LAA and measurements of patient" in err, (rc, out, err)


# ----------------------------------------------------------------------------- a speck for an atrium
@pytest.mark.parametrize("specks, words", [(1, "the segmentation marks only 64 voxels, 7 mm across"),
                                           (2, "the segmentation marks only 0.1 mL")])
def test_a_segmentation_of_a_speck_stores_nothing(tmp_path, specks, words):
    # import_ct stored the scan and the mask, then the atrium check refused the speck's surface
    # ('the file is probably in centimetres'): a new patient was left with a scan and no atrium,
    # an existing one with a new scan and mask beside its old atrium and LAA.
    import SimpleITK as sitk

    from laa_core.pipeline import PipelineError, import_ct

    root, pid, before = _one_patient_given(tmp_path)
    ct = tmp_path / "ct.nii.gz"
    sitk.WriteImage(sitk.GetImageFromArray(np.full((40, 40, 40), 300, np.int16)), str(ct))

    def seg(image):  # 4 x 4 x 4 voxels (1 mm), and with two: another 30 mm away
        arr = np.zeros((40, 40, 40), np.uint8)
        arr[2:6, 2:6, 2:6] = 1
        if specks == 2:
            arr[30:33, 30:33, 30:33] = 1
        lab = sitk.GetImageFromArray(arr)
        lab.CopyInformation(image)
        return lab

    for who in ("NEW-1", pid):
        with pytest.raises(PipelineError, match=words):
            import_ct(root, ct, who, segmenter=seg)
        assert store_checksum(root) == before, who


def test_a_heart_mask_imported_as_the_ct_stores_nothing(tmp_path):
    # The shared CT's heart mask (0/1 values, beside the CT in its folder) imported as the CT: the
    # CNN marked a 2 mm thin sheet, 0.6 mL and 33 mm across (past the speck bound): the scan, mask
    # and atrium were stored, then the ostium failed ('encloses almost no volume'). Stand-in for
    # the CNN here: such a sheet (20 x 14 x 1 voxels of 1.5 mm, 37 mm across).
    import SimpleITK as sitk

    from laa_core.pipeline import PipelineError, import_ct

    root, pid, before = _one_patient_given(tmp_path)
    arr = np.zeros((40, 40, 40), np.int16)
    arr[10:30, 10:30, 10:30] = 1                  # a label map, not HU
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((1.5, 1.5, 1.5))
    ct = tmp_path / "heart_mask.nii.gz"
    sitk.WriteImage(img, str(ct))

    def seg(image):
        lab = np.zeros((40, 40, 40), np.uint8)
        lab[20, 5:25, 5:19] = 1
        out = sitk.GetImageFromArray(lab)
        out.CopyInformation(image)
        return out

    for who in ("NEW-1", pid):
        with pytest.raises(PipelineError) as e:
            import_ct(root, ct, who, segmenter=seg)
        msg = str(e.value)
        assert "no left atrium was found in heart_mask.nii.gz: the segmentation marks only 0.9 mL" in msg
        assert "do not look like a contrast CT in Hounsfield units" in msg      # the scan's own warning
        assert store_checksum(root) == before, who


def test_an_atrium_in_centimetres_is_refused_even_a_large_one(tmp_path, capsys):
    # The atrium's bound was 15 mm: a large atrium in cm (the asc2018 one, 184 mm, is 18 'mm')
    # was stored with a warning, then the ostium search failed on it ('the atrium is stored ...').
    from laa_core.io.mesh import TriMesh

    m = load_mesh(Path(__file__).parents[1] / "data" / "real_ct_atrium.vtp")  # 131 mm across
    c = m.verts.mean(0)
    cm = save_mesh(TriMesh(((m.verts - c) * 1.4 + c) / 10.0, m.faces), tmp_path / "atrium_cm.ply")
    root = cohort_project(tmp_path / "p", n=2)
    before = store_checksum(root)
    line = one_error(*run(capsys, ["import-atrium", root, cm, "--id", "NEW-1"])[::2], "18.39 mm across", "probably in centimetres (x10: 184 mm across)")
    assert store_checksum(root) == before, line


# ----------------------------------------------------------------------------- distance: the project's repairs
def test_distance_cli_repairs_duplicated_faces_as_project_add_does(tmp_path, capsys):
    # 'laa-studio distance' matched the file as read: a cup with 50 of its faces listed twice was
    # 70 from a slightly larger cup, the same cup 3.3 (the matcher counts a duplicated face twice),
    # where 'project add' removes the duplicates first. Now the same repairs, and a note.
    from laa_core.io.mesh import TriMesh

    a = cup(radius=9.5)
    clean = save_mesh(a, tmp_path / "clean.ply")
    dup = save_mesh(TriMesh(a.verts, np.vstack([a.faces, a.faces[:50]])), tmp_path / "dup.ply")
    target = save_mesh(cup(radius=10.0), tmp_path / "target.ply")
    rc, out, err = run(capsys, ["distance", clean, target, "--preset", "test"])
    assert rc == 0, err
    rc2, out2, err2 = run(capsys, ["distance", dup, target, "--preset", "test"])
    assert rc2 == 0 and "note: dup.ply: removed 50 duplicate faces" in err2, err2
    assert float(out2.split()[0]) == pytest.approx(float(out.split()[0]), rel=1e-6)


def test_an_empty_ascii_ply_says_it_is_empty(tmp_path, capsys):
    # Was: "the file is truncated or damaged ('max_rows' must be at least 1.)" (numpy's words).
    path = tmp_path / "empty.ply"
    path.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                    "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    root = cohort_project(tmp_path / "p", n=2)
    before = store_checksum(root)
    rc, _, err = run(capsys, ["project", "add", root, path])
    assert rc == 2 and "empty.ply: the file holds no vertices (an empty mesh)" in err and "max_rows" not in err, err
    with pytest.raises(MeshError, match="holds no vertices"):
        load_mesh(path)
    assert store_checksum(root) == before


def test_a_database_that_is_a_folder_is_named_as_such(tmp_path, capsys):
    # 'project list' said 'no project.sqlite; create it with ...' and 'project create' then said
    # 'already holds a project; open it instead'.
    root = tmp_path / "p"
    (root / DB_NAME).mkdir(parents=True)
    for argv in (["project", "list", root], ["import-atrium", root, Path(__file__).parents[1] / "data" /
                                             "real_ct_atrium.vtp", "--id", "A"]):
        one_error(*run(capsys, argv)[::2], "project.sqlite is a folder, not the project's database")
    assert (root / DB_NAME).is_dir() and not any((root / DB_NAME).iterdir())


def test_a_float_volume_far_outside_hu_is_warned(tmp_path):
    # A float volume with values of 1e30 (a fill value, another quantity) loaded without a warning:
    # its minimum was below -500 and its maximum above 150, so it "looked like" HU.
    import SimpleITK as sitk

    arr = (np.random.default_rng(0).normal(size=(20, 24, 24)) * 300).clip(-1000, 2000).astype(np.float32)
    arr[0, 0, :5] = 1e30
    path = tmp_path / "fill.nii.gz"
    sitk.WriteImage(sitk.GetImageFromArray(arr), str(path))
    warnings = load_scan(path).meta["warnings"]
    assert any("1e+30 lie far outside Hounsfield units" in w for w in warnings), warnings
    ok = tmp_path / "ok.nii.gz"
    sitk.WriteImage(sitk.GetImageFromArray(arr.clip(-1000, 2000)), str(ok))
    assert load_scan(ok).meta["warnings"] == []


@pytest.mark.parametrize("suffix, bom", [(".obj", True), (".obj", False), (".off", True)])
def test_a_utf16_text_mesh_says_so(tmp_path, capsys, suffix, bom):
    # Was: 'the mesh has no faces' (OBJ, with VTK's warnings on stderr) for a text mesh saved as UTF-16.
    text = {".obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n",
            ".off": "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 2 3\n"}[suffix]
    path = tmp_path / f"mesh{suffix}"
    path.write_bytes(text.encode("utf-16" if bom else "utf-16-le"))
    with pytest.raises(MeshError, match="the file is UTF-16 text; save it as plain"):
        load_mesh(path)
    path.write_text(text)  # the same mesh as plain text reads
    assert load_mesh(path).n_faces == 4


def test_a_binary_stl_with_a_zero_header_is_not_taken_for_utf16(tmp_path):
    m = cup()
    path = save_mesh(m, tmp_path / "zero.stl")  # binary STL
    data = bytearray(path.read_bytes())
    data[:80] = bytes(80)  # a blank 80-byte header (as some exporters write)
    path.write_bytes(bytes(data))
    assert load_mesh(path).n_faces == m.n_faces
