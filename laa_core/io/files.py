"""Writing files safely: atomic replacement, and outputs that never clobber what they should not.

``atomic_write(final, write)`` writes through a temporary file in the same folder, fsyncs it
and renames it onto ``final`` (``os.replace``): a reader, or a crash, sees the old file or the
new one, never half of one. ``check_output(path, force, protected)`` is the one place that
decides whether an export may write ``path``.
"""
from __future__ import annotations

import os
import uuid
from pathlib import Path


class OutputError(ValueError):
    """An output path that must not be written (a sentence saying why and what to do)."""


def fsync_dir(path: Path) -> None:
    """fsync a folder so that a rename in it survives a power cut (best effort)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temp_name(final: Path) -> Path:
    """A fresh hidden name beside ``final`` that keeps its suffix (SimpleITK and VTK pick the
    format from it)."""
    return final.with_name(f".tmp-{uuid.uuid4().hex[:8]}-{final.name}")


def atomic_write(final, write) -> Path:
    """Write a file atomically: ``write(tmp_path)``, fsync, ``os.replace`` onto ``final``.

    The folder of ``final`` is created if missing. On any error the temporary file is removed
    and ``final`` is left as it was. Returns ``final``.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(final)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        fsync_dir(final.parent)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return final


def is_within(path, folder) -> bool:
    """True when ``path`` (resolved, links followed) is ``folder`` or lies inside it."""
    p, f = Path(path).resolve(), Path(folder).resolve()
    return p == f or f in p.parents


def check_output(path, force: bool = False, protected=()) -> Path:
    """Check that an export may write file ``path``; returns it. Raises :class:`OutputError`.

    ``protected``: paths (files or folders) that no export may write into or over (a
    project's database and array folder). An existing file is replaced only with ``force``;
    a folder, or a path under a file, is refused.
    """
    path = Path(path)
    for prot in protected:
        if is_within(path, prot):
            raise OutputError(f"{path} is one of the project's own files ({Path(prot).name}); "
                              "write exports outside the project's database and arrays/ folder")
    if path.is_dir():
        raise OutputError(f"{path} is a folder; give a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"cannot write {path}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK):
                raise OutputError(f"cannot write {path}: the folder {parent} is not writable")
            break
    if path.exists() and not force:
        raise OutputError(f"{path} exists; pass --force to replace it (or choose another name)")
    return path


def export_file(path, write, force: bool = False, protected=()) -> Path:
    """Write an export safely: :func:`check_output` (``force``, ``protected``), then
    :func:`atomic_write` with ``write(tmp_path)``. Returns the path written."""
    path = check_output(path, force=force, protected=protected)
    return atomic_write(path, write)
