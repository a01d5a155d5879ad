"""Triangle meshes: the one mesh type that every part of laa_core passes around.

A mesh is plain arrays: ``verts`` (n, 3) float64 in millimetres and ``faces``
(f, 3) int64 vertex indices. Open surfaces (an LAA clipped at its ostium) and
closed ones are both allowed.
"""
from __future__ import annotations

import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MESH_SUFFIXES = (".ply", ".stl", ".obj", ".vtk", ".vtp", ".off")


class MeshError(ValueError):
    """A mesh that cannot be used, with a message a user can act on."""


def _as_n3(a, dtype, what: str, want: str) -> np.ndarray:
    """``a`` as a contiguous (k, 3) array; a flat array of length 3k is reshaped."""
    arr = np.asarray(a)
    if arr.size == 0:
        return np.zeros((0, 3), dtype=dtype)
    if (arr.ndim == 2 and arr.shape[1] != 3) or (arr.ndim == 1 and arr.size % 3) or arr.ndim > 2:
        raise MeshError(f"{what} must be {want}, got an array of shape {arr.shape}")
    if dtype is np.int64 and arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise MeshError(f"{what} must be integer vertex indices")
    return np.ascontiguousarray(arr, dtype=dtype).reshape(-1, 3)


@dataclass
class TriMesh:
    """A triangle mesh. ``verts``: (n, 3) float64, mm. ``faces``: (f, 3) int64."""

    verts: np.ndarray
    faces: np.ndarray
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        self.verts = _as_n3(self.verts, np.float64, "vertices", "an (n, 3) array of x, y, z in mm")
        self.faces = _as_n3(self.faces, np.int64, "faces", "triangles: an (f, 3) array of vertex indices")

    @property
    def n_verts(self) -> int:
        return int(self.verts.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def face_areas(self) -> np.ndarray:
        """(f,) triangle areas in mm^2."""
        v = self.verts[self.faces]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    @property
    def area(self) -> float:
        """Total surface area, mm^2."""
        return float(self.face_areas().sum())

    def copy(self) -> "TriMesh":
        return TriMesh(self.verts.copy(), self.faces.copy(), dict(self.meta))

    def to_pyvista(self):
        """A ``pyvista.PolyData`` of this mesh."""
        import pyvista as pv

        cells = np.hstack([np.full((self.n_faces, 1), 3, dtype=np.int64), self.faces]).ravel()
        return pv.PolyData(self.verts.copy(), cells)

    @classmethod
    def from_pyvista(cls, poly) -> "TriMesh":
        """From a ``pyvista.PolyData`` (or any VTK data set); polygons are triangulated."""
        import pyvista as pv

        poly = pv.wrap(poly)
        if not isinstance(poly, pv.PolyData):
            try:
                poly = poly.extract_surface(algorithm="dataset_surface")
            except TypeError:  # pyvista before 0.47 has no ``algorithm``
                poly = poly.extract_surface()
        if poly.n_cells == 0 or poly.n_points == 0:
            raise MeshError("the mesh has no faces")
        if not poly.is_all_triangles:
            poly = poly.triangulate()
        faces = poly.faces.reshape(-1, 4)
        if np.any(faces[:, 0] != 3):
            raise MeshError("the mesh has faces that are not triangles and could not be triangulated")
        return cls(np.asarray(poly.points, dtype=np.float64), faces[:, 1:])


#: Formats read with meshio (numpy only: a damaged file raises, it cannot crash the process).
_MESHIO_SUFFIXES = (".ply", ".stl", ".off")
#: Formats read with VTK, in a child process: VTK's readers can crash (segmentation fault) on a
#: damaged binary file, which must not take the CLI or the GUI down.
_VTK_SUFFIXES = (".vtk", ".vtp", ".obj")
#: Seconds a child process may take to read one mesh.
READ_TIMEOUT_S = 120.0

log = logging.getLogger(__name__)


def load_mesh(path) -> TriMesh:
    """Read a triangle mesh (.ply .stl .obj .vtk .vtp .off). Raises MeshError on bad files.

    Damaged files (truncated, corrupt) are one MeshError, never a crash: PLY, STL and OFF are
    read with numpy code (meshio); VTK, VTP and OBJ with VTK in a child process whose crash is
    reported as damage. Messages of the readers go to the log with paths redacted.
    ``mesh.meta["source"]`` is the path (in memory only; the store never records it).
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file" if not path.is_dir() else f"{path} is a folder, not a mesh file")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"{path.name}: unsupported mesh format (use one of {', '.join(MESH_SUFFIXES)})")
    if path.stat().st_size == 0:
        raise MeshError(f"{path.name}: the file is empty (0 bytes)")
    with open(path, "rb") as fh:
        start = fh.read(4)
    utf16_le = len(start) == 4 and start[1::2] == b"\x00\x00" and all(32 <= c < 127 or c in b"\t\r\n" for c in start[::2])
    if start[:2] in (b"\xff\xfe", b"\xfe\xff") or utf16_le:
        # a text mesh saved as UTF-16 ("Unicode" in Windows editors): the readers find no faces in it
        raise MeshError(f"{path.name}: the file is UTF-16 text; save it as plain (ASCII or UTF-8) text and "
                        "import again")
    try:
        if suffix in _MESHIO_SUFFIXES:
            verts, faces = _read_meshio(path)
        else:
            verts, faces = _read_vtk_isolated(path)
        mesh = TriMesh(verts, faces)
    except MeshError as exc:
        raise MeshError(f"{path.name}: {exc}") from None
    except Exception as exc:  # readers raise many types on corrupt files
        from laa_core.system import redact_paths

        raise MeshError(f"{path.name}: could not read the mesh, the file is damaged or not a {suffix} mesh "
                        f"({type(exc).__name__}: {redact_paths(str(exc), path)[:160]})") from None
    if mesh.n_faces == 0:
        raise MeshError(f"{path.name}: the mesh has no faces")
    mesh.meta["source"] = str(path)
    return mesh


def _triangles(cells) -> np.ndarray:
    """(f, 3) triangles from meshio cell blocks (triangles kept, quads and polygons fanned)."""
    out = []
    for c in cells:
        data = np.asarray(c.data)
        if c.type == "triangle":
            out.append(data.reshape(-1, 3))
        elif c.type == "quad" or (c.type.startswith("polygon") and data.ndim == 2 and data.shape[1] >= 3):
            k = data.shape[1]
            out += [data[:, [0, i, i + 1]] for i in range(1, k - 1)]
    if not out:
        raise MeshError("the file has no triangles or polygons (points or lines only)")
    return np.vstack(out)


def _ply_vertex_count(path: Path) -> int | None:
    """The ``element vertex N`` of a PLY header (None when the header does not say)."""
    with open(path, "rb") as fh:
        head = fh.read(8192)
    for line in head.split(b"\n"):
        words = line.strip().split()
        if words[:1] == [b"end_header"]:
            break
        if len(words) == 3 and words[:2] == [b"element", b"vertex"]:
            try:
                return int(words[2])
            except ValueError:
                return None
    return None


def _read_meshio(path: Path):
    import warnings

    import meshio

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # the format's own reader: meshio.read() prints and calls sys.exit on a file it cannot read
        reader = {".ply": meshio.ply.read, ".stl": meshio.stl.read, ".off": meshio.off.read}[path.suffix.lower()]
        if path.suffix.lower() == ".ply" and _ply_vertex_count(path) == 0:  # meshio: "'max_rows' must be at least 1"
            raise MeshError("the file holds no vertices (an empty mesh); export the mesh again")
        try:
            m = reader(str(path))
        except (ValueError, IndexError, KeyError, EOFError, UnicodeDecodeError, meshio.ReadError) as exc:
            raise MeshError(f"the file is truncated or damaged ({_first_line(exc)})") from None
    pts = np.asarray(m.points, dtype=np.float64)
    if pts.size == 0:  # e.g. an ASCII STL of "solid x / endsolid x"
        raise MeshError("the file holds no vertices (an empty mesh); export the mesh again")
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise MeshError(f"the points have shape {pts.shape}; 3-D points are needed")
    if pts.shape[1] == 2:
        pts = np.c_[pts, np.zeros(len(pts))]
    return pts, _triangles(m.cells)


def _first_line(exc) -> str:
    from laa_core.system import redact_paths

    text = str(exc).strip().splitlines()
    return redact_paths(text[0] if text else type(exc).__name__)[:160]


def _vtk_read_arrays(path: str, conn) -> None:
    """Child process: read ``path`` with VTK, send ``("ok", verts, faces, messages)`` or
    ``("error", message, messages)`` through ``conn``."""
    messages = []
    try:
        import faulthandler

        faulthandler.disable()  # a crash here is expected on damaged files: no stack dump on stderr
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
        import pyvista as pv
        from pyvista.core.utilities import VtkErrorCatcher

        with VtkErrorCatcher(raise_errors=False) as catcher:
            data = pv.read(path)
            mesh = TriMesh.from_pyvista(data)
        messages = [str(e.alert or e)[:300] for e in catcher.events]
        if any("error" in m.lower() for m in messages):
            conn.send(("error", "the file is truncated or damaged (the reader reported: "
                       + next(m for m in messages if "error" in m.lower()).replace("\n", " ") + ")", messages))
            return
        conn.send(("ok", mesh.verts, mesh.faces, messages))
    except MeshError as exc:
        conn.send(("error", str(exc), messages))
    except Exception as exc:  # noqa: BLE001 - any failure is sent back
        conn.send(("error", f"could not read the mesh ({type(exc).__name__}: {str(exc)[:200]})", messages))
    finally:
        conn.close()


def _read_vtk_isolated(path: Path):
    """Read a VTK-format mesh in a child process (fork where safe, else spawn); a crash or a hang
    of the reader becomes a MeshError."""
    import multiprocessing as mp
    import threading

    from laa_core.system import redact_paths

    # fork only on Linux and from a single-threaded process (macOS frameworks and threads do not
    # survive a fork); spawn elsewhere, ~1.5 s per file
    method = "fork" if (sys.platform.startswith("linux") and threading.active_count() == 1) else "spawn"
    if method == "fork":  # import VTK once here: each forked reader then starts in milliseconds
        import pyvista  # noqa: F401
    ctx = mp.get_context(method)
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_vtk_read_arrays, args=(str(path), child), daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(READ_TIMEOUT_S):
            raise MeshError(f"reading took more than {READ_TIMEOUT_S:.0f} s; the file is damaged or too large")
        try:
            msg = parent.recv()
        except EOFError:
            proc.join(5)
            code = proc.exitcode
            if code is not None and code < 0:  # killed by a signal: the reader crashed on the data
                raise MeshError(f"the file is damaged: the VTK reader crashed on it (signal {-code}); "
                                "export the mesh again") from None
            log.error("the mesh reader process (%s) ended with exit code %s before answering", method, code)
            raise MeshError(f"the mesh reader process could not run (exit {code}); the file was not read. "
                            "See the log file") from None
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join(5)
        parent.close()
    for m in msg[-1]:
        log.warning("VTK: %s", redact_paths(m.replace("\n", " "), path))
    if msg[0] != "ok":
        raise MeshError(redact_paths(msg[1], path))
    return msg[1], msg[2]


def save_mesh(mesh: TriMesh, path) -> Path:
    """Write a mesh; the format follows the suffix."""
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path.name}: unsupported mesh format (use one of {', '.join(MESH_SUFFIXES)})")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".off":
        import meshio

        meshio.write(path, meshio.Mesh(mesh.verts, [("triangle", mesh.faces)]))
    else:
        mesh.to_pyvista().save(path)
    return path
