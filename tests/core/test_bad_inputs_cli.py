"""Every bad input through every CLI command that reads it: one error line, exit 2, and the
project store unchanged (a checksum of its rows and files before and after)."""
from __future__ import annotations

import shutil

import pytest
from tests.core.bad_inputs_kit import (bad_input_files, cohort_project, error_lines, file_checksum, good_ply, run,
                                       store_checksum)

from laa_core.cli import main
from laa_core.cohort.store import DB_NAME

STANDIN = "laa_core.cohort.standin:fake_match"


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A clustered 5-patient project (stand-in distances), the bad files, one good mesh."""
    mp = pytest.MonkeyPatch()
    mp.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    base = tmp_path_factory.mktemp("bad_cli")
    root = cohort_project(base / "project", n=5)
    assert main(["distances", str(root), "--preset", "test", "--workers", "1", "--quiet"]) == 0
    assert main(["cluster", str(root), "--k", "2", "--runs", "5"]) == 0
    files = bad_input_files(base / "bad")
    a_file = base / "notes.txt"
    a_file.write_text("keep me")
    yield {"root": root, "bad": files, "good": good_ply(base), "base": base, "a_file": a_file}
    mp.undo()


#: Commands that read an input file, with the file's place marked by ``F``.
FILE_COMMANDS = {
    "project add": ["project", "add", "ROOT", "F"],
    "import-atrium": ["import-atrium", "ROOT", "F", "--id", "NEW-1"],
    "import-ct": ["import-ct", "ROOT", "F", "--id", "NEW-1"],
    "place": ["place", "ROOT", "F", "--landmarks", "all"],
    "distance (source)": ["distance", "F", "GOOD", "--preset", "test"],
    "distance (target)": ["distance", "GOOD", "F", "--preset", "test"],
    "segment": ["segment", "F", "--out", "BASE/seg.nii.gz", "--quiet"],
    "report --placement": ["report", "ROOT", "--patient", "LAA-0001", "--placement", "F", "--out", "BASE/r.pdf"],
}

CASES = ["truncated binary ply", "corrupt binary vtk", "empty file", "random bytes as stl", "NaN vertices",
         "truncated nii.gz", "DICOM series, first slice truncated", "a folder", "missing file"]


def _argv(template, world, f):
    subs = {"ROOT": world["root"], "F": f, "GOOD": world["good"]}
    return [str(subs.get(a, a)).replace("BASE", str(world["base"])) for a in template]


def _refused(capsys, argv):
    rc, out, err = run(capsys, argv)
    lines = error_lines(err)
    assert rc == 2, (argv, out, err)
    assert len(lines) == 1, (argv, lines)
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("command", list(FILE_COMMANDS))
def test_bad_file_through_every_command(world, capsys, command, case, monkeypatch):
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    root = world["root"]
    before = store_checksum(root)
    line = _refused(capsys, _argv(FILE_COMMANDS[command], world, world["bad"][case]))
    assert world["bad"][case].name in line or "NaN" in line or "DICOM" in case or case == "missing file", line
    assert store_checksum(root) == before
    assert not (world["base"] / "seg.nii.gz").exists() and not (world["base"] / "r.pdf").exists()


#: Commands that write an output file, with the output's place marked by ``O``.
OUTPUT_COMMANDS = {
    "export": ["export", "ROOT", "--id", "LAA-0001", "--what", "plane", "--out", "O"],
    "export --all": ["export", "ROOT", "--all", "--what", "laa", "--out", "O"],
    "report": ["report", "ROOT", "--out", "O"],
    "cluster --json": ["cluster", "ROOT", "--k", "2", "--runs", "3", "--json", "O"],
    "place --json": ["place", "ROOT", "GOOD", "--json", "O"],
    "distance --path-out": ["distance", "GOOD", "GOOD", "--preset", "test", "--path-out", "O"],
    "segment --out": ["segment", "GOOD", "--out", "O"],
}

OUTPUTS = {
    "the database": lambda w: w["root"] / DB_NAME,
    "inside arrays/": lambda w: w["root"] / "arrays" / "out.pdf",
    "under a file": lambda w: w["a_file"] / "out.pdf",
    "an existing file": lambda w: w["a_file"],
}


@pytest.mark.parametrize("where", list(OUTPUTS))
@pytest.mark.parametrize("command", list(OUTPUT_COMMANDS))
def test_bad_output_through_every_command(world, capsys, command, where, monkeypatch):
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    root = world["root"]
    before, files_before = store_checksum(root), file_checksum(root / "arrays")
    target = OUTPUTS[where](world)
    if command == "distance --path-out" and where in ("the database", "an existing file"):
        pytest.skip("--path-out appends .npz: it writes a new file beside, never over, this one")
    argv = [str(target) if a == "O" else a for a in _argv(OUTPUT_COMMANDS[command], world, None)]
    _refused(capsys, argv)
    assert store_checksum(root) == before and file_checksum(root / "arrays") == files_before
    assert (root / DB_NAME).read_bytes()[:16] == b"SQLite format 3\x00"
    assert world["a_file"].read_text() == "keep me"


#: Every command that opens a project.
PROJECT_COMMANDS = {
    "project list": ["project", "list", "ROOT"],
    "project add": ["project", "add", "ROOT", "GOOD"],
    "distances": ["distances", "ROOT", "--workers", "1"],
    "cluster": ["cluster", "ROOT"],
    "place": ["place", "ROOT", "GOOD"],
    "report": ["report", "ROOT", "--out", "BASE/x.pdf"],
    "export": ["export", "ROOT", "--id", "LAA-0001", "--what", "laa", "--out", "BASE/x.stl"],
    "clip": ["clip", "ROOT", "--id", "LAA-0001", "--origin", "0", "0", "0", "--normal", "0", "0", "1"],
    "import-atrium": ["import-atrium", "ROOT", "GOOD", "--id", "LAA-0001", "--replace"],
}


def _zero_db(root):
    (root / DB_NAME).write_bytes(b"")


def _malformed_db(root):
    import sqlite3

    con = sqlite3.connect(root / DB_NAME)
    for i in range(300):
        con.execute("INSERT INTO settings (key, value) VALUES (?, ?)", (f"pad{i}", '"' + "x" * 300 + '"'))
    con.commit()
    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.execute("PRAGMA journal_mode = DELETE")
    con.close()
    with open(root / DB_NAME, "r+b") as fh:
        fh.seek(4096)
        fh.write(b"\0" * 8192)


def _not_a_database(root):
    (root / DB_NAME).write_bytes(b"these are notes, not a database\n" * 50)


DAMAGE = {"0-byte database beside arrays/": _zero_db, "8 KB of pages zeroed": _malformed_db,
          "not a database": _not_a_database}


@pytest.fixture(scope="module")
def damaged(world, tmp_path_factory):
    out = {}
    for name, damage in DAMAGE.items():
        root = tmp_path_factory.mktemp("damaged") / "p"
        shutil.copytree(world["root"], root)
        for side in ("-wal", "-shm"):
            (root / f"{DB_NAME}{side}").unlink(missing_ok=True)
        damage(root)
        out[name] = root
    return out


@pytest.mark.parametrize("damage", list(DAMAGE))
@pytest.mark.parametrize("command", list(PROJECT_COMMANDS))
def test_damaged_project_through_every_command(world, damaged, capsys, command, damage, monkeypatch):
    monkeypatch.setenv("LAA_STUDIO_MATCH_FN", STANDIN)
    root = damaged[damage]
    before = file_checksum(root)
    argv = _argv([str(root) if a == "ROOT" else a for a in PROJECT_COMMANDS[command]], world, None)
    line = _refused(capsys, argv)
    assert "restore" in line, line
    assert file_checksum(root) == before          # not one byte of the damaged project changed
    rc, out, err = run(capsys, ["project", "check", root])
    assert rc == 2 and len(error_lines(err)) == 1
