"""The few helpers the GUI needs around ``laa_core`` (no algorithm lives here).

Views call ``laa_core`` functions directly (``laa_core.pipeline.reclip``,
``laa_core.surface.clip_laa``, ...), importing the heavy ones (torch, VTK,
scikit-learn) inside the function that needs them so that the window opens fast.
What is left here is what only the GUI needs: which files it can import, one
readable sentence for an error, the demo folder, and where the cohort view keeps
its placements.
"""
from __future__ import annotations

from pathlib import Path

from laa_core.cohort import demo
from laa_core.cohort.store import DB_NAME, Project, ProjectError

CT_SUFFIXES = (".nii", ".nii.gz", ".mha", ".mhd", ".nrrd", ".dcm")
MESH_SUFFIXES = (".ply", ".stl", ".obj", ".vtk", ".vtp", ".off")
#: Project setting: ``{patient id: placement dict}`` of the patients placed on the cohort map.
PLACED_KEY = "gui.placements"


def is_project_dir(path) -> bool:
    return (Path(path) / DB_NAME).is_file()


def is_ct_path(path) -> bool:
    p = Path(path)
    name = p.name.lower()
    return p.is_dir() or any(name.endswith(s) for s in CT_SUFFIXES)


def is_mesh_path(path) -> bool:
    return Path(path).suffix.lower() in MESH_SUFFIXES


def demo_project_path() -> Path:
    """The user's copy of the shipped demo cohort; a small stand-in demo when none is shipped."""
    try:
        return demo.demo_project_path()
    except ProjectError:
        return demo.standin_demo()


def placement_of(project: Project, pid: str) -> dict | None:
    """The stored placement of ``pid`` on the cohort map (None when it was not placed)."""
    return (project.get_setting(PLACED_KEY, {}) or {}).get(pid)


def user_message(exc: BaseException) -> str:
    """One readable sentence for an exception shown to the user."""
    if isinstance(exc, (ValueError, FileNotFoundError, PermissionError)):
        return str(exc) or type(exc).__name__
    return f"{type(exc).__name__}: {exc}"
