"""Bad inputs made on the spot, a store checksum, and a CLI runner: shared by the bad-input tests.

Each ``make_*`` writes one damaged file into a folder and returns its path; nothing here reads
shared data, so the tests run on a fresh clone.
"""
from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import numpy as np

from laa_core.cli import main
from laa_core.cohort.store import ARRAYS, DB_NAME, Project
from laa_core.io.mesh import save_mesh
from tests.core.cohort.cohort_testkit import cohort_meshes, cup


# ----------------------------------------------------------------------------- damaged files
def good_ply(folder: Path, name="good.ply", **kw) -> Path:
    return save_mesh(cup(**kw), Path(folder) / name)


def truncated_binary_ply(folder: Path) -> Path:
    """A binary PLY cut to 60 % (VTK's reader crashed with a segmentation fault on it)."""
    src = Path(folder) / "src_binary.ply"
    cup(n_around=30, n_rings=20).to_pyvista().save(src, binary=True)
    data = src.read_bytes()
    out = Path(folder) / "truncated.ply"
    out.write_bytes(data[: int(0.6 * len(data))])
    src.unlink()
    return out


def corrupt_binary_vtk(folder: Path) -> Path:
    """A legacy binary .vtk whose 6th cell offset is negative: VTK crashes (segmentation fault)
    when the cells are used, as an in-process reader did."""
    src = Path(folder) / "src.vtk"
    cup(n_around=40, n_rings=30).to_pyvista().save(src, binary=True)
    data = bytearray(src.read_bytes())
    tag = b"OFFSETS vtktypeint64\n"
    i = data.index(tag) + len(tag) + 8 * 5
    data[i:i + 8] = (-(10 ** 9)).to_bytes(8, "big", signed=True)
    out = Path(folder) / "corrupt.vtk"
    out.write_bytes(bytes(data))
    src.unlink()
    return out


def empty_file(folder: Path, name="empty.stl") -> Path:
    p = Path(folder) / name
    p.write_bytes(b"")
    return p


def garbage_stl(folder: Path) -> Path:
    p = Path(folder) / "garbage.stl"
    p.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8)))
    return p


def nan_obj(folder: Path) -> Path:
    p = Path(folder) / "nan.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n")
    return p


def truncated_nii_gz(folder: Path) -> Path:
    """A CT-like .nii.gz cut to a third (SimpleITK zero-filled the rest and read it 'fine')."""
    import SimpleITK as sitk

    arr = (np.random.default_rng(0).normal(size=(24, 30, 32)) * 300).astype(np.int16)
    src = Path(folder) / "full.nii.gz"
    sitk.WriteImage(sitk.GetImageFromArray(arr), str(src), True)
    data = src.read_bytes()
    out = Path(folder) / "truncated.nii.gz"
    out.write_bytes(data[: len(data) // 3])
    src.unlink()
    return out


def dicom_with_truncated_first_slice(folder: Path) -> Path:
    """A 6-slice DICOM series whose first file is cut to 40 %: GDCM left it out silently and the
    scan loaded as an evenly spaced 5-slice volume."""
    import SimpleITK as sitk

    from laa_core.io.scan import write_dicom_series

    arr = (np.random.default_rng(0).normal(size=(6, 16, 16)) * 300).clip(-1000, 2000).astype(np.int16)
    files = write_dicom_series(sitk.GetImageFromArray(arr), Path(folder) / "dicom_truncated")
    data = files[0].read_bytes()
    files[0].write_bytes(data[: int(0.4 * len(data))])
    return files[0].parent


def bad_input_files(folder: Path) -> dict[str, Path]:
    """Every damaged input file, by case name."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return {
        "truncated binary ply": truncated_binary_ply(folder),
        "corrupt binary vtk": corrupt_binary_vtk(folder),
        "empty file": empty_file(folder),
        "random bytes as stl": garbage_stl(folder),
        "NaN vertices": nan_obj(folder),
        "truncated nii.gz": truncated_nii_gz(folder),
        "DICOM series, first slice truncated": dicom_with_truncated_first_slice(folder),
        "a folder": _mkdir(folder / "a_folder.ply"),
        "missing file": folder / "does_not_exist.ply",
    }


def _mkdir(p: Path) -> Path:
    p.mkdir(exist_ok=True)
    return p


# ----------------------------------------------------------------------------- projects
def cohort_project(root: Path, n=4) -> Path:
    with Project.create(root) as p:
        for m in cohort_meshes(n):
            p.set_mesh(p.add_patient(meta={"source": "test"}), "laa", m)
    return root


def store_checksum(root: Path) -> str:
    """A hash of every row of every table (in a fixed order) and of every file under the project
    folder except SQLite's own WAL and shared-memory files (checkpoints rewrite those)."""
    root = Path(root)
    h = hashlib.sha256()
    con = sqlite3.connect(f"file:{root / DB_NAME}?mode=ro", uri=True)
    try:
        tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
        for t in tables:
            h.update(t.encode())
            for row in sorted(repr(tuple(r)) for r in con.execute(f"SELECT * FROM {t}")):
                h.update(row.encode())
        h.update(str(con.execute("PRAGMA user_version").fetchone()[0]).encode())
    finally:
        con.close()
    for p in sorted((root / ARRAYS).rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def file_checksum(root: Path) -> str:
    """A hash of every file's bytes in the project folder (for damaged stores that SQLite cannot read)."""
    h = hashlib.sha256()
    for p in sorted(Path(root).rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def run(capsys, argv) -> tuple[int, str, str]:
    """Run the CLI in this process: ``(exit code, stdout, stderr)``."""
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def error_lines(err: str) -> list[str]:
    """The lines of stderr that are not logging records or progress."""
    import re

    progress = re.compile(r"^\s*(\[\s*\d+/\d+\]|\d+(\.\d+)?%)")
    return [ln for ln in err.replace("\r", "\n").splitlines()
            if ln.strip() and not ln.startswith(("WARNING ", "INFO ")) and not progress.match(ln)]
