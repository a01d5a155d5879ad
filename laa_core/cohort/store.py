"""The project store: one folder per cohort, an SQLite database plus files for large arrays.

Layout of a project folder::

    project.sqlite          the database (WAL mode, foreign keys on, schema version in user_version)
    arrays/meshes/          LAA and atrium meshes, .npz (verts (n, 3) float64 mm, faces (f, 3) int64)
    arrays/images/          CT scans and masks, NIfTI (.nii.gz) via SimpleITK
    arrays/paths/           geodesic paths of pair results, .npz (path (T+1, n, 3) float32 mm, faces)

Crash safety: an array file is written under a fresh unique name (temp file, fsync,
``os.replace``) *before* the database row that points at it is committed; the old file is
removed only after the commit. A crash at any point therefore leaves either the old or the new
state, plus at most an orphan file (:meth:`Project.remove_orphan_files` sweeps those). Every
database write is one short ``BEGIN IMMEDIATE`` transaction; readers (the GUI) never block
writers (worker results) thanks to WAL, and ``busy_timeout`` absorbs the brief write locks.

Pair results are keyed by ``(source, target, key)`` where ``key`` is
:func:`laa_core.elastic.preset_key` of the parameters: results of different parameters are
never mixed (:meth:`Project.distance_matrix` filters by key). Both directions are stored
separately; the symmetric matrix is the mean of the two (docs/METHOD.md §4). Replacing a patient's
LAA mesh deletes every pair result that involves that patient (all keys), with its path files.
"""
from __future__ import annotations

import importlib
import json
import math
import os
import re
import sqlite3
import threading
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from laa_core.elastic.presets import preset_key
from laa_core.io.files import atomic_write as _atomic_write
from laa_core.io.mesh import TriMesh

DB_NAME = "project.sqlite"
ARRAYS = "arrays"
MESH_KINDS = ("laa", "atrium")
MASK_KINDS = ("model", "user")
STATE_KEYS = ("scan", "mask_model", "mask_user", "reviewed", "atrium", "plane", "laa", "distances")
PLANE_SOURCES = ("auto", "user")
_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
_AUTO_ID_RE = re.compile(r"^LAA-(\d+)$")
BUSY_TIMEOUT_MS = 30_000


class ProjectError(ValueError):
    """A project folder or request that cannot be used, with a sentence that says what to do."""


@dataclass
class Patient:
    """One patient of a project. ``state`` maps each of :data:`STATE_KEYS` to True/False."""

    id: str
    name: str | None
    created: str
    meta: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Schema: MIGRATIONS[i] takes a database from user_version i to i + 1.
# v1: the first release (no device/varifold/converged columns, no mesh hashes, no clustering runs).
# v2: pair results record device, varifold term and convergence, and the mesh hashes they were
#     computed on; meshes record their hash; clustering runs are stored.
# --------------------------------------------------------------------------------------------
_V1 = """
CREATE TABLE patients (
    id TEXT PRIMARY KEY,
    name TEXT,
    created TEXT NOT NULL,
    meta TEXT NOT NULL DEFAULT '{}',
    reviewed INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE meshes (
    patient_id TEXT NOT NULL REFERENCES patients(id) ON DELETE CASCADE,
    kind TEXT NOT NULL,
    file TEXT NOT NULL,
    n_verts INTEGER NOT NULL,
    n_faces INTEGER NOT NULL,
    updated TEXT NOT NULL,
    PRIMARY KEY (patient_id, kind)
);
CREATE TABLE images (
    patient_id TEXT NOT NULL REFERENCES patients(id) ON DELETE CASCADE,
    kind TEXT NOT NULL,
    file TEXT NOT NULL,
    updated TEXT NOT NULL,
    PRIMARY KEY (patient_id, kind)
);
CREATE TABLE planes (
    patient_id TEXT PRIMARY KEY REFERENCES patients(id) ON DELETE CASCADE,
    origin TEXT NOT NULL,
    normal TEXT NOT NULL,
    source TEXT NOT NULL,
    updated TEXT NOT NULL
);
CREATE TABLE measurements (
    patient_id TEXT PRIMARY KEY REFERENCES patients(id) ON DELETE CASCADE,
    data TEXT NOT NULL,
    updated TEXT NOT NULL
);
CREATE TABLE settings (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE pairs (
    id INTEGER PRIMARY KEY,
    source TEXT NOT NULL REFERENCES patients(id) ON DELETE CASCADE,
    target TEXT NOT NULL REFERENCES patients(id) ON DELETE CASCADE,
    key TEXT NOT NULL,
    params TEXT NOT NULL DEFAULT '{}',
    distance REAL,
    energy REAL,
    iterations INTEGER,
    seconds REAL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    error TEXT,
    path_file TEXT,
    created TEXT NOT NULL,
    UNIQUE (source, target, key)
);
CREATE INDEX pairs_key ON pairs(key);
"""

_V2 = """
ALTER TABLE pairs ADD COLUMN varifold REAL;
ALTER TABLE pairs ADD COLUMN device TEXT;
ALTER TABLE pairs ADD COLUMN converged INTEGER;
ALTER TABLE pairs ADD COLUMN source_sha TEXT;
ALTER TABLE pairs ADD COLUMN target_sha TEXT;
ALTER TABLE meshes ADD COLUMN sha TEXT;
CREATE TABLE clusterings (
    id INTEGER PRIMARY KEY,
    created TEXT NOT NULL,
    key TEXT,
    data TEXT NOT NULL
);
"""

MIGRATIONS = [_V1, _V2]
SCHEMA_VERSION = len(MIGRATIONS)

# --------------------------------------------------------------------------------------------
# Feature schemas: a module that owns tables of its own (one feature, e.g. clinical covariates)
# defines ``SCHEMA_NAME`` and ``SCHEMA_MIGRATIONS`` (script i takes its tables from version i to
# i + 1) and is listed here. Its version is kept in the table ``feature_schemas``, apart from
# user_version above, so a feature's tables evolve without renumbering the main schema. An
# older LAA Studio ignores tables it does not know.
# --------------------------------------------------------------------------------------------
FEATURE_SCHEMAS = ("laa_core.cohort.covariates", "laa_core.analysis.reader_robustness")


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, (set, tuple)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _dumps(value) -> str:
    try:
        return json.dumps(value, default=_json_default, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise ProjectError(f"cannot store this value as JSON ({exc}); use numbers, strings, lists "
                           "and dicts") from None


def mesh_sha(mesh: TriMesh) -> str:
    """A short content hash of a mesh's vertex and face bytes (changes whenever their values do; the
    shapes are not hashed, so stored hashes stay valid: the store keeps the counts beside it)."""
    import hashlib

    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.verts, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]



def _writable(root: Path) -> bool:
    """Can this process write the project folder and its database? (a probe file, not ``os.access``:
    that ignores read-only mounts and is always True for root)."""
    probe = root / f".write-probe-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError:
        return False
    db = root / DB_NAME
    return not db.exists() or os.access(db, os.W_OK)


def _sqlite_connect(db: Path, read_only: bool) -> sqlite3.Connection:
    """Connect with the project's settings; read-only projects through a ``mode=ro`` URI (or
    ``immutable=1`` when SQLite cannot create its shared-memory file in a read-only folder)."""
    from urllib.parse import quote

    def connect(uri):
        conn = sqlite3.connect(uri, uri=True, timeout=BUSY_TIMEOUT_MS / 1000, isolation_level=None,
                               check_same_thread=False)
        conn.row_factory = sqlite3.Row
        conn.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
        return conn

    base = "file:" + quote(str(db.resolve()))
    if not read_only:  # journal mode etc. are set by the caller once the file is known to be sound
        return connect(base)
    conn = connect(base + "?mode=ro")
    try:
        conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
    except sqlite3.OperationalError:
        conn.close()
        conn = connect(base + "?immutable=1")
    return conn


def _quick_check(conn: sqlite3.Connection) -> list[str]:
    """Problems reported by ``PRAGMA quick_check`` ([] when the database is sound)."""
    return [r[0] for r in conn.execute("PRAGMA quick_check").fetchall() if r[0] != "ok"]


def _array_files(root: Path) -> list[Path]:
    """The files under the project's ``arrays/`` folder (temporary ones excluded)."""
    folder = root / ARRAYS
    if not folder.is_dir():
        return []
    return [p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".tmp-")]


LOCK_SUFFIX = ".lock"


def _process_start(pid: int) -> str | None:
    """A token of when process ``pid`` started (Linux ``/proc``), to tell a reused PID apart; None
    where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _alive(pid: int) -> bool:
    """Is process ``pid`` running? (Never signals it: on Windows ``os.kill(pid, 0)`` would end it.)"""
    if os.name == "nt":
        import ctypes

        kernel32 = ctypes.windll.kernel32
        handle = kernel32.OpenProcess(0x1000, False, int(pid))  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return False
        code = ctypes.c_ulong()
        try:
            ok = kernel32.GetExitCodeProcess(handle, ctypes.byref(code))
        finally:
            kernel32.CloseHandle(handle)
        return bool(ok) and code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: it exists
        return True
    except OSError:
        return False
    return True


class RunLock:
    """An exclusive lock file ``<name>.lock`` in the project folder, holding its owner's PID, host,
    start time and command. A lock whose owner process is gone (same host) is stale and taken over.

    Use as a context manager; :meth:`acquire` raises :class:`ProjectError` naming the holder.
    """

    def __init__(self, root, name: str):
        self.path = Path(root) / f".{name}{LOCK_SUFFIX}"
        self.name = name
        self.took_over: dict | None = None   # the stale lock replaced, if any

    def holder(self) -> dict | None:
        """The lock's content (``pid``, ``host``, ``started``, ``command``), or None when free."""
        try:
            return json.loads(self.path.read_text() or "{}")
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}

    def _stale(self, info: dict) -> bool:
        import socket
        import time

        if not info:  # empty or unreadable: a crash between creating and writing it
            try:
                return time.time() - self.path.stat().st_mtime > 60
            except OSError:
                return True
        if info.get("host") != socket.gethostname():
            return False  # another machine's process: cannot tell
        pid = int(info.get("pid", -1))
        if pid <= 0 or not _alive(pid):
            return True
        token = info.get("proc_start")
        return token is not None and _process_start(pid) not in (None, token)

    def acquire(self) -> "RunLock":
        import socket
        import sys

        info = {"pid": os.getpid(), "host": socket.gethostname(), "started": _now(),
                "proc_start": _process_start(os.getpid()),
                "command": " ".join(Path(sys.argv[0]).name.split() + sys.argv[1:2])[:80]}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                held = self.holder()
                if held is None:
                    continue
                if self._stale(held):
                    self.took_over = held
                    self.path.unlink(missing_ok=True)
                    continue
                who = (f"process {held.get('pid', '?')} on {held.get('host', '?')}, started "
                       f"{held.get('started', '?')}") if held else "a process that is starting"
                raise ProjectError(f"another {self.name} run holds the project {self.path.parent} ({who}); "
                                   f"wait for it to finish or stop it. If no run is going on, delete "
                                   f"{self.path}") from None
            except OSError as exc:
                raise ProjectError(f"cannot take the {self.name} lock in {self.path.parent} "
                                   f"({exc.strerror or exc})") from None
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps(info))
            self._mine = info
            return self
        raise ProjectError(f"cannot take the {self.name} lock {self.path}: it keeps changing; try again")

    def release(self) -> None:
        if getattr(self, "_mine", None) and self.holder() == self._mine:
            self.path.unlink(missing_ok=True)
        self._mine = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def protected_paths(root=None, out=None) -> list[Path]:
    """The project's own files, which no export may write into or over: the database (with
    SQLite's side files) and the ``arrays/`` folder, of project ``root`` and of any project
    folder that encloses the output path ``out``."""
    roots = [Path(root)] if root is not None else []
    if out is not None:
        roots += [a for a in Path(out).resolve().parents if (a / DB_NAME).is_file()]
    return [r / name for r in roots for name in
            (DB_NAME, f"{DB_NAME}-wal", f"{DB_NAME}-shm", f"{DB_NAME}-journal", ARRAYS)]


def damage_message(root: Path, problems: list[str]) -> str:
    """One sentence: the project's database is damaged, what was found, and how to recover."""
    first = problems[0].splitlines()[0][:160] if problems else "unknown damage"
    more = f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""
    return (f"the project database {Path(root) / DB_NAME} cannot be read: it is damaged ({first}{more}); "
            "nothing was changed "
            f"and no change will be written. Run 'laa-studio project check {root}' for details, then "
            f"restore {DB_NAME} from a backup ('laa-studio project backup' copies a project)")


def _require_image(image, what: str) -> None:
    """Raise ProjectError unless ``image`` is a ``SimpleITK.Image``."""
    import SimpleITK as sitk

    if not isinstance(image, sitk.Image):
        raise ProjectError(f"{what}: expected a SimpleITK.Image, got {type(image).__name__}")


def validate_mesh(mesh: TriMesh, what: str = "mesh") -> TriMesh:
    """Raise ProjectError unless ``mesh`` is a usable triangle mesh (finite, >= 4 faces, valid indices)."""
    if not isinstance(mesh, TriMesh):
        raise ProjectError(f"{what}: expected a TriMesh, got {type(mesh).__name__}")
    v, f = np.asarray(mesh.verts), np.asarray(mesh.faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ProjectError(f"{what}: a triangle mesh needs verts (n, 3) and faces (f, 3); got "
                           f"{v.shape} and {f.shape}")
    if f.shape[0] < 4:
        raise ProjectError(f"{what}: only {f.shape[0]} faces; a usable LAA mesh has hundreds")
    if not np.all(np.isfinite(v)):
        raise ProjectError(f"{what}: vertex coordinates contain NaN or infinity; repair or re-export it")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ProjectError(f"{what}: face indices out of range (0..{v.shape[0] - 1}); the file is corrupt")
    return mesh


class Project:
    """A cohort project folder. Use :meth:`create` or :meth:`open`; close with :meth:`close`.

    One ``Project`` object may be shared between threads (calls are serialised by a lock).
    Separate processes open their own ``Project`` on the same folder.
    """

    def __init__(self, root: Path, conn: sqlite3.Connection, read_only: bool = False,
                 damage: list[str] | None = None):
        self.root = Path(root)
        self._conn = conn
        self._lock = threading.RLock()
        #: True when the folder or database is not writable: reads work, every write is refused.
        self.read_only = bool(read_only)
        #: Problems found on opening (``PRAGMA quick_check``); non-empty: every write is refused.
        self.damage = list(damage or [])

    # ---------------------------------------------------------------- opening and closing
    @classmethod
    def create(cls, root) -> "Project":
        """Create a new project in folder ``root`` (made if missing; must not hold a project)."""
        root = Path(root)
        if (root / DB_NAME).exists():
            raise ProjectError(f"{root} already holds a project; open it instead")
        if root.exists() and not root.is_dir():
            raise ProjectError(f"{root} is a file; choose a folder for the project")
        if root.is_dir() and (root / ARRAYS).is_dir() and _array_files(root):
            raise ProjectError(f"{root} has no {DB_NAME} but its {ARRAYS}/ folder holds files: it is a "
                               f"project whose database was lost; restore {DB_NAME} from a backup instead "
                               "of creating a new project over it")
        try:
            root.mkdir(parents=True, exist_ok=True)
            (root / ARRAYS).mkdir(exist_ok=True)
        except OSError as exc:
            raise ProjectError(f"cannot create the project folder {root} ({exc.strerror or exc})") from None
        return cls._connect(root)

    @classmethod
    def open(cls, root, allow_damaged: bool = False) -> "Project":
        """Open an existing project (migrating an older schema). Raises ProjectError.

        The database is checked on opening (``PRAGMA quick_check``); a damaged one is refused
        with a message that says how to recover, unless ``allow_damaged`` (``project check``
        and ``project backup`` use it): then reads are attempted and every write is refused.
        A folder or database that is not writable opens read-only (:attr:`read_only`).
        """
        root = Path(root)
        if (root / DB_NAME).exists() and not (root / DB_NAME).is_file():
            raise ProjectError(f"{root / DB_NAME} is a folder, not the project's database: the project is "
                               f"damaged; restore {DB_NAME} from a backup (or, for a new project, remove the "
                               "folder and create the project again)")
        if not (root / DB_NAME).is_file():
            raise ProjectError(f"{root} is not an LAA Studio project (no {DB_NAME}); create it with "
                               f"'laa-studio project create {root}'")
        return cls._connect(root, allow_damaged=allow_damaged)

    @classmethod
    def _connect(cls, root: Path, allow_damaged: bool = False) -> "Project":
        db = root / DB_NAME
        read_only = not _writable(root)
        conn = None
        try:
            conn = _sqlite_connect(db, read_only)
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            n_tables = conn.execute("SELECT COUNT(*) FROM sqlite_master WHERE type = 'table'").fetchone()[0]
            damage = [] if version == 0 and n_tables == 0 else _quick_check(conn)
        except sqlite3.DatabaseError as exc:
            if conn is None or not allow_damaged:
                if conn is not None:
                    conn.close()
                raise ProjectError(damage_message(root, [str(exc)])) from None
            version, n_tables, damage = SCHEMA_VERSION, -1, [str(exc)]
        if version == 0 and n_tables == 0 and _array_files(root):
            conn.close()
            raise ProjectError(
                f"{db} is {'empty (0 bytes)' if db.stat().st_size == 0 else 'a database without the project tables'}"
                f" but {ARRAYS}/ holds {len(_array_files(root))} files: the project database was lost or "
                f"truncated. Nothing was changed; restore {DB_NAME} from a backup (do not add patients first)")
        if version > SCHEMA_VERSION:
            conn.close()
            raise ProjectError(f"{root} was written by a newer LAA Studio (schema v{version}, this "
                               f"one knows v{SCHEMA_VERSION}); update LAA Studio to open it")
        if damage and not allow_damaged:
            conn.close()
            raise ProjectError(damage_message(root, damage))
        if read_only and version < SCHEMA_VERSION:
            conn.close()
            raise ProjectError(f"{root} is read-only and was written by an older LAA Studio (schema "
                               f"v{version}); copy it to a writable folder so that it can be upgraded")
        project = cls(root, conn, read_only=read_only, damage=damage)
        if not read_only and not damage:
            try:
                conn.execute("PRAGMA journal_mode = WAL")
                conn.execute("PRAGMA synchronous = NORMAL")
                conn.execute("PRAGMA foreign_keys = ON")
                project._migrate(version)
            except sqlite3.DatabaseError as exc:
                conn.close()
                raise project._db_error(exc) from None
            except BaseException:
                conn.close()
                raise
            (root / ARRAYS).mkdir(exist_ok=True)
        return project

    def _migrate(self, version: int) -> None:
        for target in range(version, SCHEMA_VERSION):
            script = MIGRATIONS[target]
            # executescript commits any open transaction, so wrap the whole step ourselves
            statements = [s.strip() for s in script.split(";") if s.strip()]
            with self._tx() as c:
                for stmt in statements:
                    c.execute(stmt)
                c.execute(f"PRAGMA user_version = {target + 1}")
        for module in FEATURE_SCHEMAS:
            self._migrate_feature(importlib.import_module(module))

    def _migrate_feature(self, mod) -> None:
        """Bring the tables of one feature module (see FEATURE_SCHEMAS) to its latest version."""
        name, scripts = mod.SCHEMA_NAME, mod.SCHEMA_MIGRATIONS

        def stored(c) -> int:
            if not c.execute("SELECT 1 FROM sqlite_master WHERE name = 'feature_schemas'").fetchone():
                return 0
            row = c.execute("SELECT version FROM feature_schemas WHERE name = ?", (name,)).fetchone()
            return row[0] if row else 0

        if stored(self._conn) == len(scripts):  # up to date: no write lock taken on open
            return
        with self._tx() as c:  # read again inside the write lock: two openers never both migrate
            c.execute("CREATE TABLE IF NOT EXISTS feature_schemas (name TEXT PRIMARY KEY, version INTEGER NOT NULL)")
            version = stored(c)
            if version > len(scripts):
                raise ProjectError(f"{self.root} was written by a newer LAA Studio ({name} tables v{version}, "
                                   f"this one knows v{len(scripts)}); update LAA Studio to open it")
            for script in scripts[version:]:
                for stmt in (s.strip() for s in script.split(";")):
                    if stmt:
                        c.execute(stmt)
            c.execute("INSERT OR REPLACE INTO feature_schemas (name, version) VALUES (?, ?)", (name, len(scripts)))

    @property
    def schema_version(self) -> int:
        return int(self._q("PRAGMA user_version")[0][0])

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        return f"Project({str(self.root)!r})"

    def _writable_or_raise(self) -> None:
        if self.damage:
            raise ProjectError(damage_message(self.root, self.damage))
        if self.read_only:
            raise ProjectError(f"the project {self.root} is read-only (the folder or its database cannot be "
                               "written): it was opened read-only and nothing was changed; copy it to a "
                               "writable folder to change it")

    def _db_error(self, exc: sqlite3.DatabaseError) -> ProjectError:
        if isinstance(exc, sqlite3.OperationalError) and "readonly" in str(exc).replace(" ", ""):
            return ProjectError(f"the project {self.root} cannot be written ({exc}); nothing was changed")
        if isinstance(exc, sqlite3.OperationalError) and "locked" in str(exc):
            return ProjectError(f"the project {self.root} is busy (another program holds a write lock for "
                                f"more than {BUSY_TIMEOUT_MS // 1000} s); try again")
        return ProjectError(damage_message(self.root, [str(exc)]))

    @contextmanager
    def _tx(self):
        """One short write transaction (BEGIN IMMEDIATE ... COMMIT, rolled back on error).

        Refused on a read-only or damaged project; SQLite errors become ProjectError.
        """
        with self._lock:
            if self._conn is None:
                raise ProjectError(f"the project {self.root} is closed; open it again")
            self._writable_or_raise()
            c = self._conn
            try:
                c.execute("BEGIN IMMEDIATE")
            except sqlite3.DatabaseError as exc:
                raise self._db_error(exc) from None
            try:
                yield c
            except BaseException as exc:
                try:
                    c.execute("ROLLBACK")
                except sqlite3.DatabaseError:
                    pass
                if isinstance(exc, sqlite3.DatabaseError) and not isinstance(exc, sqlite3.IntegrityError):
                    raise self._db_error(exc) from None
                raise
            else:
                try:
                    c.execute("COMMIT")
                except sqlite3.DatabaseError as exc:
                    raise self._db_error(exc) from None

    def _q(self, sql: str, args=()) -> list[sqlite3.Row]:
        with self._lock:
            if self._conn is None:
                raise ProjectError(f"the project {self.root} is closed; open it again")
            try:
                return self._conn.execute(sql, args).fetchall()
            except sqlite3.DatabaseError as exc:
                raise self._db_error(exc) from None

    def _tuples(self, sql: str, args=()) -> list[tuple]:
        """Like :meth:`_q` but plain tuples (fast for the many rows of a large cohort's pairs)."""
        with self._lock:
            if self._conn is None:
                raise ProjectError(f"the project {self.root} is closed; open it again")
            cur = self._conn.cursor()
            cur.row_factory = None
            try:
                return cur.execute(sql, args).fetchall()
            except sqlite3.DatabaseError as exc:
                raise self._db_error(exc) from None

    def _file(self, rel: str | None) -> Path | None:
        return None if rel is None else self.root / rel

    def _new_rel(self, folder: str, pid: str, tag: str, suffix: str) -> str:
        return f"{ARRAYS}/{folder}/{pid}-{tag}-{uuid.uuid4().hex[:10]}{suffix}"

    def _write_mesh_file(self, pid: str, kind: str, mesh: TriMesh) -> str:
        """Write ``mesh`` to a new array file (atomically); returns its relative path."""
        rel = self._new_rel("meshes", pid, kind, ".npz")
        _atomic_write(self.root / rel, lambda p: np.savez(p, verts=mesh.verts, faces=mesh.faces))
        return rel

    def _write_image_file(self, pid: str, kind: str, image) -> str:
        """Write a SimpleITK image to a new compressed NIfTI file (atomically); returns its relative path."""
        import SimpleITK as sitk

        rel = self._new_rel("images", pid, kind, ".nii.gz")
        _atomic_write(self.root / rel, lambda p: sitk.WriteImage(image, str(p), True))
        return rel

    def _remove_files(self, rels) -> None:
        for rel in rels:
            if rel:
                (self.root / rel).unlink(missing_ok=True)

    # ---------------------------------------------------------------- patients
    def _require(self, pid: str) -> None:
        if not self._q("SELECT 1 FROM patients WHERE id = ?", (pid,)):
            raise ProjectError(f"no patient {pid!r} in the project {self.root}")

    def add_patient(self, patient_id: str | None = None, name: str | None = None,
                    meta: dict | None = None, scan=None, meshes: dict | None = None) -> str:
        """Add a patient; returns its ID (``LAA-0001``, ``LAA-0002``, ... when none is given).

        ``patient_id``: a pseudonymous ID (letters, digits, ``_ . -``, at most 64 characters).
        ``name``: only if the user enters one; it never reaches exports.
        ``scan`` (a ``SimpleITK.Image`` in HU) and ``meshes`` (``{"laa" | "atrium": TriMesh}``, mm)
        are stored with the patient in the same transaction: the patient appears with all of
        them or not at all, so an import that fails or is cancelled leaves no half patient.
        """
        if patient_id is not None:
            patient_id = str(patient_id).strip()
            if not _ID_RE.match(patient_id):
                raise ProjectError(f"patient ID {patient_id!r} is not allowed: use letters, digits, "
                                   "'_', '.', '-' (at most 64 characters, starting with a letter or digit)")
        meshes = dict(meshes or {})
        for kind, mesh in meshes.items():
            if kind not in MESH_KINDS:
                raise ProjectError(f"mesh kind {kind!r} unknown; use one of {MESH_KINDS}")
            validate_mesh(mesh, f"{kind} mesh of the new patient")
        if scan is not None:
            _require_image(scan, "scan of the new patient")
        meta_json = _dumps(meta or {})
        self._writable_or_raise()
        tag = patient_id or "new"  # file names only; the rows below hold the ID
        rows, written = [], []
        try:
            for kind, mesh in meshes.items():
                rel = self._write_mesh_file(tag, kind, mesh)
                written.append(rel)
                rows.append(("INSERT INTO meshes (patient_id, kind, file, n_verts, n_faces, updated, sha) "
                             "VALUES (?, ?, ?, ?, ?, ?, ?)",
                             (kind, rel, mesh.n_verts, mesh.n_faces, _now(), mesh_sha(mesh))))
            if scan is not None:
                rel = self._write_image_file(tag, "scan", scan)
                written.append(rel)
                rows.append(("INSERT INTO images (patient_id, kind, file, updated) VALUES (?, ?, ?, ?)",
                             ("scan", rel, _now())))
            with self._tx() as c:
                if patient_id is None:
                    nums = [int(m.group(1)) for (pid,) in c.execute("SELECT id FROM patients")
                            if (m := _AUTO_ID_RE.match(pid))]
                    patient_id = f"LAA-{(max(nums) + 1 if nums else 1):04d}"
                elif c.execute("SELECT 1 FROM patients WHERE id = ?", (patient_id,)).fetchone():
                    raise ProjectError(f"patient {patient_id!r} already exists in the project; choose another ID")
                c.execute("INSERT INTO patients (id, name, created, meta) VALUES (?, ?, ?, ?)",
                          (patient_id, name, _now(), meta_json))
                for sql, args in rows:
                    c.execute(sql, (patient_id, *args))
        except BaseException:
            self._remove_files(written)
            raise
        return patient_id

    def patient_ids(self) -> list[str]:
        """All patient IDs in the order they were added."""
        return [r[0] for r in self._q("SELECT id FROM patients ORDER BY rowid")]

    def patients(self) -> list[Patient]:
        """All patients (order of addition), each with its ``state`` flags."""
        return self._patients(self._q("SELECT * FROM patients ORDER BY rowid"))

    def get_patient(self, pid: str) -> Patient:
        rows = self._q("SELECT * FROM patients WHERE id = ?", (pid,))
        if not rows:
            raise ProjectError(f"no patient {pid!r} in the project {self.root}")
        return self._patients(rows)[0]

    def _patients(self, rows) -> list[Patient]:
        """Patients of ``rows`` with their state, from a handful of bulk queries."""
        have: dict[str, set] = {}
        for r in self._q("SELECT patient_id, kind FROM meshes UNION ALL SELECT patient_id, kind FROM images "
                         "UNION ALL SELECT patient_id, 'plane' FROM planes"):
            have.setdefault(r[0], set()).add(r[1])
        laa = {pid for pid, kinds in have.items() if "laa" in kinds}
        key = self.current_key() if laa else None
        n_ok: dict[str, int] = {}
        if key is not None:  # results exist only between LAA patients (stored with both meshes present)
            n_ok = {r[0]: r[1] for r in self._q(
                "SELECT pid, COUNT(*) FROM (SELECT source AS pid FROM pairs WHERE key = ? AND status = 'ok' "
                "UNION ALL SELECT target FROM pairs WHERE key = ? AND status = 'ok') GROUP BY pid", (key, key))}
        out = []
        for row in rows:
            pid, kinds = row["id"], have.get(row["id"], set())
            state = {
                "scan": "scan" in kinds,
                "mask_model": "mask_model" in kinds,
                "mask_user": "mask_user" in kinds,
                "reviewed": bool(row["reviewed"]),
                "atrium": "atrium" in kinds,
                "plane": "plane" in kinds,
                "laa": pid in laa,
                # every other LAA patient matched in both directions under the current key
                "distances": pid in laa and len(laa) > 1 and n_ok.get(pid, 0) >= 2 * (len(laa) - 1),
            }
            out.append(Patient(pid, row["name"], row["created"], json.loads(row["meta"] or "{}"), state))
        return out

    def update_patient(self, pid: str, name=..., meta: dict | None = None) -> None:
        """Change a patient's name (None clears it) and/or replace its ``meta`` dict."""
        self._require(pid)
        with self._tx() as c:
            if name is not ...:
                c.execute("UPDATE patients SET name = ? WHERE id = ?", (name, pid))
            if meta is not None:
                c.execute("UPDATE patients SET meta = ? WHERE id = ?", (_dumps(meta), pid))

    def set_reviewed(self, pid: str, reviewed: bool = True) -> None:
        """Mark the patient's segmentation as reviewed by an expert (state key ``reviewed``)."""
        self._require(pid)
        with self._tx() as c:
            c.execute("UPDATE patients SET reviewed = ? WHERE id = ?", (int(bool(reviewed)), pid))

    def remove_patient(self, pid: str) -> None:
        """Delete a patient, its data rows, its pair results and its files."""
        self._require(pid)
        files = [r[0] for r in self._q("SELECT file FROM meshes WHERE patient_id = ? UNION ALL "
                                       "SELECT file FROM images WHERE patient_id = ? UNION ALL "
                                       "SELECT path_file FROM pairs WHERE source = ? OR target = ?",
                                       (pid, pid, pid, pid))]
        with self._tx() as c:
            c.execute("DELETE FROM patients WHERE id = ?", (pid,))  # cascades to every table
        self._remove_files(files)

    # ---------------------------------------------------------------- meshes
    def set_mesh(self, pid: str, kind: str, mesh: TriMesh) -> None:
        """Store a mesh (``kind``: ``laa`` or ``atrium``; verts mm).

        Replacing the LAA mesh with a different one deletes that patient's pair results.
        """
        if kind not in MESH_KINDS:
            raise ProjectError(f"mesh kind {kind!r} unknown; use one of {MESH_KINDS}")
        self._writable_or_raise()
        self._require(pid)
        validate_mesh(mesh, f"{kind} mesh of {pid}")
        sha = mesh_sha(mesh)
        old = self._q("SELECT file, sha, n_verts, n_faces FROM meshes WHERE patient_id = ? AND kind = ?",
                      (pid, kind))
        # The same mesh again: nothing to write. The counts are compared too: the hash covers the
        # arrays' bytes, not their shapes (4 vertices + 28 faces of zeros hash as 28 + 4 do).
        if old and (old[0]["sha"], old[0]["n_verts"], old[0]["n_faces"]) == (sha, mesh.n_verts, mesh.n_faces):
            return
        rel = self._write_mesh_file(pid, kind, mesh)
        stale = []
        with self._tx() as c:
            c.execute("INSERT OR REPLACE INTO meshes (patient_id, kind, file, n_verts, n_faces, updated, sha) "
                      "VALUES (?, ?, ?, ?, ?, ?, ?)",
                      (pid, kind, rel, mesh.n_verts, mesh.n_faces, _now(), sha))
            if kind == "laa":
                stale = [r[0] for r in c.execute(
                    "SELECT path_file FROM pairs WHERE source = ? OR target = ?", (pid, pid))]
                c.execute("DELETE FROM pairs WHERE source = ? OR target = ?", (pid, pid))
        self._remove_files(stale + ([old[0]["file"]] if old else []))

    def clear_laa(self, pid: str) -> int:
        """Delete the patient's LAA mesh, ostium plane, measurements and pair results (its atrium,
        scan and masks stay), in one transaction: what was cut from an atrium that has been
        replaced. Returns the number of pair results deleted."""
        self._writable_or_raise()
        self._require(pid)
        files = [r[0] for r in self._q("SELECT file FROM meshes WHERE patient_id = ? AND kind = 'laa' UNION ALL "
                                       "SELECT path_file FROM pairs WHERE source = ? OR target = ?", (pid, pid, pid))]
        with self._tx() as c:
            c.execute("DELETE FROM meshes WHERE patient_id = ? AND kind = 'laa'", (pid,))
            c.execute("DELETE FROM planes WHERE patient_id = ?", (pid,))
            c.execute("DELETE FROM measurements WHERE patient_id = ?", (pid,))
            n = c.execute("DELETE FROM pairs WHERE source = ? OR target = ?", (pid, pid)).rowcount
        self._remove_files(files)
        return n

    def get_mesh(self, pid: str, kind: str = "laa") -> TriMesh | None:
        """The stored mesh, or None when there is none."""
        if kind not in MESH_KINDS:
            raise ProjectError(f"mesh kind {kind!r} unknown; use one of {MESH_KINDS}")
        self._require(pid)
        rows = self._q("SELECT file FROM meshes WHERE patient_id = ? AND kind = ?", (pid, kind))
        if not rows:
            return None
        path = self.root / rows[0]["file"]
        try:
            with np.load(path) as z:
                mesh = TriMesh(z["verts"], z["faces"])
        except (OSError, KeyError, ValueError) as exc:
            raise ProjectError(f"the {kind} mesh file of {pid} ({path.name}) is missing or damaged "
                               f"({exc}); set the mesh again") from None
        mesh.meta.update(patient_id=pid, kind=kind)
        return mesh

    def mesh_sizes(self, kind: str = "laa") -> dict[str, tuple[int, int]]:
        """``{patient_id: (n_verts, n_faces)}`` of the stored meshes of one kind."""
        return {r[0]: (r[1], r[2]) for r in
                self._q("SELECT patient_id, n_verts, n_faces FROM meshes WHERE kind = ?", (kind,))}

    def mesh_shas(self, kind: str = "laa") -> dict[str, str]:
        """``{patient_id: content hash}`` of the stored meshes of one kind."""
        return {r[0]: r[1] for r in self._q("SELECT patient_id, sha FROM meshes WHERE kind = ?", (kind,))}

    # ---------------------------------------------------------------- scans and masks
    def _set_image(self, pid: str, kind: str, image) -> None:
        _require_image(image, f"{kind} of {pid}")
        self._writable_or_raise()
        self._require(pid)
        old = self._q("SELECT file FROM images WHERE patient_id = ? AND kind = ?", (pid, kind))
        rel = self._write_image_file(pid, kind, image)
        with self._tx() as c:
            c.execute("INSERT OR REPLACE INTO images (patient_id, kind, file, updated) VALUES (?, ?, ?, ?)",
                      (pid, kind, rel, _now()))
        if old:
            self._remove_files([old[0]["file"]])

    def _get_image(self, pid: str, kind: str):
        import SimpleITK as sitk

        self._require(pid)
        rows = self._q("SELECT file FROM images WHERE patient_id = ? AND kind = ?", (pid, kind))
        if not rows:
            return None
        path = self.root / rows[0]["file"]
        try:
            return sitk.ReadImage(str(path))
        except RuntimeError as exc:
            raise ProjectError(f"the {kind} file of {pid} ({path.name}) is missing or damaged; "
                               f"import it again ({str(exc).splitlines()[0] if str(exc) else ''})") from None

    def set_scan(self, pid: str, image) -> None:
        """Store the CT scan (``SimpleITK.Image`` in HU, physical geometry kept)."""
        self._set_image(pid, "scan", image)

    def get_scan(self, pid: str):
        return self._get_image(pid, "scan")

    def set_mask(self, pid: str, kind: str, image) -> None:
        """Store a label mask (``kind``: ``model`` = network output, ``user`` = corrected); uint8."""
        import SimpleITK as sitk

        if kind not in MASK_KINDS:
            raise ProjectError(f"mask kind {kind!r} unknown; use one of {MASK_KINDS}")
        if isinstance(image, sitk.Image) and image.GetPixelID() != sitk.sitkUInt8:
            image = sitk.Cast(image, sitk.sitkUInt8)
        self._set_image(pid, f"mask_{kind}", image)

    def get_mask(self, pid: str, kind: str = "user"):
        if kind not in MASK_KINDS:
            raise ProjectError(f"mask kind {kind!r} unknown; use one of {MASK_KINDS}")
        return self._get_image(pid, f"mask_{kind}")

    # ---------------------------------------------------------------- plane, measurements, settings
    def set_plane(self, pid: str, origin, normal, source: str = "auto") -> None:
        """Store the ostium plane: ``origin`` (3,) mm, ``normal`` (3,) (normalised here), ``source``."""
        if source not in PLANE_SOURCES:
            raise ProjectError(f"plane source {source!r} unknown; use 'auto' or 'user'")
        o = np.asarray(origin, dtype=float).reshape(-1)
        n = np.asarray(normal, dtype=float).reshape(-1)
        if o.shape != (3,) or n.shape != (3,) or not (np.all(np.isfinite(o)) and np.all(np.isfinite(n))):
            raise ProjectError("the ostium plane needs a finite origin (3,) and normal (3,)")
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            raise ProjectError("the ostium plane normal is zero; give a direction")
        self._require(pid)
        with self._tx() as c:
            c.execute("INSERT OR REPLACE INTO planes (patient_id, origin, normal, source, updated) "
                      "VALUES (?, ?, ?, ?, ?)", (pid, _dumps(o), _dumps(n / norm), source, _now()))

    def get_plane(self, pid: str) -> dict | None:
        """``{"origin": (3,) array, "normal": (3,) array, "source": "auto"|"user", "updated": str}``."""
        self._require(pid)
        rows = self._q("SELECT * FROM planes WHERE patient_id = ?", (pid,))
        if not rows:
            return None
        r = rows[0]
        return {"origin": np.array(json.loads(r["origin"])), "normal": np.array(json.loads(r["normal"])),
                "source": r["source"], "updated": r["updated"]}

    def set_measurements(self, pid: str, data: dict) -> None:
        if not isinstance(data, dict):
            raise ProjectError("measurements must be a dict of name -> value")
        self._require(pid)
        with self._tx() as c:
            c.execute("INSERT OR REPLACE INTO measurements (patient_id, data, updated) VALUES (?, ?, ?)",
                      (pid, _dumps(data), _now()))

    def get_measurements(self, pid: str) -> dict | None:
        self._require(pid)
        rows = self._q("SELECT data FROM measurements WHERE patient_id = ?", (pid,))
        return json.loads(rows[0][0]) if rows else None

    def set_setting(self, key: str, value) -> None:
        """Store a JSON value under ``key`` (GUI session, preset name, ...)."""
        with self._tx() as c:
            c.execute("INSERT OR REPLACE INTO settings (key, value) VALUES (?, ?)", (str(key), _dumps(value)))

    def get_setting(self, key: str, default=None):
        rows = self._q("SELECT value FROM settings WHERE key = ?", (str(key),))
        return json.loads(rows[0][0]) if rows else default

    def settings(self) -> dict:
        return {r[0]: json.loads(r[1]) for r in self._q("SELECT key, value FROM settings")}

    # ---------------------------------------------------------------- pair results
    def current_key(self) -> str | None:
        """The parameter key whose distances are current: the one rule the GUI, CLI and reports use.

        The key the last distance run recorded for the project's ``preset`` setting (setting
        ``distance_key``; a later change of the engine's key function or preset schema then does
        not orphan the stored results), else the preset's own key (:func:`preset_key`; preset
        default ``laa``). When that key has no stored results but another key has, the key with
        the most results. None for an unknown preset without any results.
        """
        preset = self.get_setting("preset", "laa")
        used = self.get_setting("distance_key")
        if isinstance(used, dict) and used.get("preset") == preset and used.get("key"):
            key = used["key"]
        else:
            try:
                key = preset_key(preset)
            except (ValueError, TypeError):  # a preset this version does not know
                key = None
        counts = self.pair_keys()
        if counts and not counts.get(key):
            return max(counts, key=counts.get)
        return key

    def preset_of_key(self, key: str, candidates=()):
        """The engine preset whose results are stored under ``key``, or None: the preset the last
        distance run recorded with that key (setting ``distance_key``), else the first of
        ``candidates`` (preset names or parameter dicts) whose :func:`preset_key` is ``key``, else
        the project's ``preset`` setting when its key is ``key`` (the inverse of :meth:`current_key`)."""
        used = self.get_setting("distance_key")
        if isinstance(used, dict) and used.get("key") == key and used.get("preset"):
            return used["preset"]
        for preset in (*candidates, self.get_setting("preset", "laa") or "laa"):
            try:
                if preset is not None and preset_key(preset) == key:
                    return preset
            except (ValueError, TypeError):  # a preset this version does not know
                pass
        return None

    def laa_ids(self) -> list[str]:
        """IDs of the patients that have an LAA mesh (order of addition)."""
        return [r[0] for r in self._q("SELECT p.id FROM patients p JOIN meshes m ON m.patient_id = p.id "
                                      "AND m.kind = 'laa' ORDER BY p.rowid")]

    def missing_pairs(self, key: str, retry_failed: bool = False) -> list[tuple[str, str]]:
        """Ordered pairs (source, target), source != target, among LAA patients, without a result
        for ``key`` (failed ones count as done unless ``retry_failed``)."""
        ids = self.laa_ids()
        done = set(self._tuples("SELECT source, target FROM pairs WHERE key = ?"
                                + (" AND status = 'ok'" if retry_failed else ""), (key,)))
        return [(a, b) for a in ids for b in ids if a != b and (a, b) not in done]

    def save_pair(self, src: str, tgt: str, key: str, result, mesh_shas: tuple[str, str] | None = None) -> bool:
        """Store one directed result (a ``MatchResult`` or a dict with its fields, plus optional
        ``path`` (T+1, n, 3) mm and ``faces`` (f, 3)); the path is stored as float32.

        A non-finite distance is stored as a failed pair. ``mesh_shas``: hashes of the LAA meshes
        the result was computed on; if either mesh changed since, the result is discarded and
        False returned. Replaces an earlier result for the same (src, tgt, key).
        """
        get = (lambda k, d=None: result.get(k, d)) if isinstance(result, dict) else \
            (lambda k, d=None: getattr(result, k, d))
        distance = get("distance")
        try:
            distance = float(distance)
        except (TypeError, ValueError):
            distance = float("nan")
        if not math.isfinite(distance):
            return self.save_failed_pair(src, tgt, key, f"the distance is not finite ({distance})",
                                         params=get("params"), seconds=get("seconds"),
                                         device=get("device"), mesh_shas=mesh_shas)
        self._writable_or_raise()
        path, faces = get("path"), get("faces")
        rel = None
        if path is not None:
            path = np.asarray(path, dtype=np.float32)
            faces = np.asarray(faces if faces is not None else np.zeros((0, 3)), dtype=np.int32)
            rel = self._new_rel("paths", src, f"{tgt}-{key}", ".npz")
            _atomic_write(self.root / rel, lambda p: np.savez_compressed(p, path=path, faces=faces))
        row = dict(distance=distance, energy=_float(get("energy")), varifold=_float(get("varifold")),
                   iterations=_int(get("iterations")), seconds=_float(get("seconds")),
                   device=get("device"), converged=_int(get("converged")),
                   params=_dumps(get("params") or {}), status="ok", error=None, path_file=rel)
        return self._write_pair(src, tgt, key, row, mesh_shas)

    def save_failed_pair(self, src: str, tgt: str, key: str, error: str, params=None, seconds=None,
                         device=None, mesh_shas=None) -> bool:
        """Record that (src -> tgt) failed with ``error`` (a sentence for the user)."""
        row = dict(distance=None, energy=None, varifold=None, iterations=None, seconds=_float(seconds),
                   device=device, converged=None, params=_dumps(params or {}), status="failed",
                   error=str(error)[:2000], path_file=None)
        return self._write_pair(src, tgt, key, row, mesh_shas)

    def _write_pair(self, src, tgt, key, row, mesh_shas) -> bool:
        if src == tgt:
            raise ProjectError(f"a pair needs two different patients (got {src!r} twice)")
        old_file = None
        with self._tx() as c:
            shas = {r[0]: r[1] for r in c.execute(
                "SELECT patient_id, sha FROM meshes WHERE kind = 'laa' AND patient_id IN (?, ?)", (src, tgt))}
            if src not in shas or tgt not in shas:
                missing = src if src not in shas else tgt
                ok = False
                err = ProjectError(f"patient {missing!r} has no LAA mesh (or no longer exists); "
                                   "the pair result cannot be stored")
            else:
                ok = mesh_shas is None or (shas[src], shas[tgt]) == tuple(mesh_shas)
                err = None
            if ok:
                prev = c.execute("SELECT path_file FROM pairs WHERE source = ? AND target = ? AND key = ?",
                                 (src, tgt, key)).fetchone()
                old_file = prev[0] if prev else None
                c.execute(
                    "INSERT OR REPLACE INTO pairs (source, target, key, params, distance, energy, varifold, "
                    "iterations, seconds, device, converged, status, error, path_file, created, source_sha, "
                    "target_sha) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (src, tgt, key, row["params"], row["distance"], row["energy"], row["varifold"],
                     row["iterations"], row["seconds"], row["device"], row["converged"], row["status"],
                     row["error"], row["path_file"], _now(), shas[src], shas[tgt]))
        if not ok:
            self._remove_files([row["path_file"]])
            if err is not None:
                raise err
            return False
        if old_file and old_file != row["path_file"]:
            self._remove_files([old_file])
        return True

    def pair_results(self, key: str | None = None, status: str | None = None) -> list[dict]:
        """All stored pair rows (dicts with the table's columns; ``params`` decoded)."""
        sql, args = "SELECT * FROM pairs WHERE 1", []
        if key is not None:
            sql, args = sql + " AND key = ?", args + [key]
        if status is not None:
            sql, args = sql + " AND status = ?", args + [status]
        out = []
        for r in self._q(sql + " ORDER BY id", args):
            d = dict(r)
            d["params"] = json.loads(d["params"] or "{}")
            out.append(d)
        return out

    def pair_keys(self) -> dict[str, int]:
        """``{key: number of stored results}`` over every parameter key present."""
        return {r[0]: r[1] for r in self._q("SELECT key, COUNT(*) FROM pairs GROUP BY key")}

    def distance_matrix(self, key: str | None = None):
        """``(ids, D_sym, D_directed)`` for the LAA patients, with results of ``key`` only.

        ``key`` None: the project's current key (:meth:`current_key`). ``D_directed[i, j]`` is
        d(ids[i] -> ids[j]) in the H2 distance unit; NaN where missing or failed; 0 on the diagonal.
        ``D_sym = (D_directed + D_directed.T) / 2`` (docs/METHOD.md §4): NaN where either direction is
        missing or failed.
        """
        if key is None:
            key = self.current_key()
            if key is None:
                raise ProjectError("no parameter key given and the elastic engine is not available to "
                                   "compute the project's one; pass key=")
        ids = self.laa_ids()
        index = {pid: i for i, pid in enumerate(ids)}
        D = np.full((len(ids), len(ids)), np.nan)
        np.fill_diagonal(D, 0.0)
        rows = self._tuples("SELECT source, target, distance FROM pairs WHERE key = ? AND status = 'ok'", (key,))
        if rows:
            src, tgt, dist = zip(*rows)
            i = np.fromiter((index.get(x, -1) for x in src), dtype=np.int64, count=len(rows))
            j = np.fromiter((index.get(x, -1) for x in tgt), dtype=np.int64, count=len(rows))
            keep = (i >= 0) & (j >= 0)
            D[i[keep], j[keep]] = np.asarray(dist, dtype=float)[keep]
        return ids, (D + D.T) / 2.0, D

    def complete_matrix(self, key: str | None = None):
        """``(key, ids, D_sym)`` of the largest set of LAA patients whose distances are complete.

        ``key`` None: :meth:`current_key`. The patient with the most missing or failed pairs is
        left out, one at a time, until no pair of the rest is missing (the patients left out are
        the LAA patients not in ``ids``). Raises ProjectError when there is no current key.
        """
        key = key or self.current_key()
        if key is None:
            raise ProjectError("no distances have been computed in this project yet: "
                               "compute the pairwise distances first (Jobs > Compute pairwise distances, "
                               "or 'laa-studio distances').")
        ids, D, _ = self.distance_matrix(key)
        keep = list(range(len(ids)))
        while keep:
            bad = (~np.isfinite(D[np.ix_(keep, keep)])).sum(axis=1)
            if bad.max() == 0:
                break
            keep.pop(int(np.argmax(bad)))
        return key, [ids[j] for j in keep], D[np.ix_(keep, keep)]

    def load_path(self, src: str, tgt: str, key: str | None = None):
        """``(path (T+1, n, 3) float32 mm, faces (f, 3) int)`` of the src -> tgt geodesic, or None.

        ``key`` None: the current key, else the most recent result with a path.
        """
        if key is None:
            key = self.current_key()
        sql = "SELECT path_file FROM pairs WHERE source = ? AND target = ? AND path_file IS NOT NULL"
        args = [src, tgt]
        if key is not None:
            sql, args = sql + " AND key = ?", args + [key]
        rows = self._q(sql + " ORDER BY id DESC LIMIT 1", args)
        if not rows:
            return None
        path = self.root / rows[0][0]
        try:
            with np.load(path) as z:
                return z["path"], z["faces"]
        except (OSError, KeyError, ValueError) as exc:
            raise ProjectError(f"the path file of {src} -> {tgt} ({path.name}) is missing or damaged "
                               f"({exc}); recompute the pair") from None

    def drop_paths(self, pairs, key: str) -> int:
        """Delete the stored path files of ``pairs`` [(src, tgt)] under ``key``, keeping the results."""
        files = []
        with self._tx() as c:
            for s, t in pairs:
                r = c.execute("SELECT path_file FROM pairs WHERE source = ? AND target = ? AND key = ?",
                              (s, t, key)).fetchone()
                if r and r[0]:
                    files.append(r[0])
                    c.execute("UPDATE pairs SET path_file = NULL WHERE source = ? AND target = ? AND key = ?",
                              (s, t, key))
        self._remove_files(files)
        return len(files)

    def invalidate_pairs(self, pid: str | None = None, key: str | None = None) -> int:
        """Delete pair results (of one patient and/or one key; all when both are None). Returns count."""
        sql, args = " FROM pairs WHERE 1", []
        if pid is not None:
            sql, args = sql + " AND (source = ? OR target = ?)", args + [pid, pid]
        if key is not None:
            sql, args = sql + " AND key = ?", args + [key]
        with self._tx() as c:
            files = [r[0] for r in c.execute("SELECT path_file" + sql, args)]
            c.execute("DELETE" + sql, args)
        self._remove_files(files)
        return len(files)

    # ---------------------------------------------------------------- clustering runs
    def save_clustering(self, result: dict) -> int:
        """Store a clustering run (the dict of :func:`laa_core.analysis.analyse`); returns its run ID."""
        if not isinstance(result, dict):
            raise ProjectError("a clustering run must be a dict")
        data = _dumps(result)
        with self._tx() as c:
            cur = c.execute("INSERT INTO clusterings (created, key, data) VALUES (?, ?, ?)",
                            (datetime.now(timezone.utc).isoformat(timespec="microseconds"),
                             result.get("key"), data))
            return int(cur.lastrowid)

    def clusterings(self) -> list[dict]:
        """Every stored run, oldest first: ``{"run_id", "created", "key"}`` (no data)."""
        return [{"run_id": r[0], "created": r[1], "key": r[2]}
                for r in self._q("SELECT id, created, key FROM clusterings ORDER BY id")]

    def get_clustering(self, run_id: int) -> dict:
        rows = self._q("SELECT id, created, data FROM clusterings WHERE id = ?", (int(run_id),))
        if not rows:
            raise ProjectError(f"no clustering run {run_id} in the project")
        return {**json.loads(rows[0]["data"]), "run_id": rows[0]["id"], "created": rows[0]["created"]}

    def latest_clustering(self) -> dict | None:
        """The most recent clustering run (its dict plus ``run_id`` and ``created``), or None."""
        rows = self._q("SELECT id FROM clusterings ORDER BY id DESC LIMIT 1")
        return self.get_clustering(rows[0][0]) if rows else None

    # ---------------------------------------------------------------- maintenance
    def _referenced_files(self) -> list[str]:
        return [r[0] for r in self._q("SELECT file FROM meshes UNION ALL SELECT file FROM images UNION ALL "
                                      "SELECT path_file FROM pairs WHERE path_file IS NOT NULL")]

    def check(self, deep: bool = False) -> list[str]:
        """Problems found ([] = fine): SQLite ``integrity_check``, foreign keys, referenced files that
        are missing, mesh and image files that cannot be read, and pair results computed on a mesh
        that has changed since (stale). ``deep`` also reads every geodesic path file."""
        problems = [f"database: {r[0]}" for r in self._q("PRAGMA integrity_check") if r[0] != "ok"]
        if problems:
            return problems  # the rows below cannot be trusted
        problems += [f"foreign key violation in {r[0]}" for r in self._q("PRAGMA foreign_key_check")]
        for r in self._q("SELECT patient_id, kind, file FROM meshes"):
            path = self.root / r[2]
            if not path.is_file():
                problems.append(f"missing file {r[2]} ({r[1]} mesh of {r[0]})")
                continue
            try:
                with np.load(path) as z:
                    TriMesh(z["verts"], z["faces"])
            except Exception as exc:  # noqa: BLE001 - any failure means the file is damaged
                problems.append(f"damaged file {r[2]} ({r[1]} mesh of {r[0]}: {type(exc).__name__})")
        for r in self._q("SELECT patient_id, kind, file FROM images"):
            path = self.root / r[2]
            if not path.is_file():
                problems.append(f"missing file {r[2]} ({r[1]} of {r[0]})")
                continue
            from laa_core.io.scan import ScanError, check_gzip_complete

            try:
                check_gzip_complete(path)
            except ScanError:
                problems.append(f"damaged file {r[2]} ({r[1]} of {r[0]}: truncated)")
        for r in self._q("SELECT source, target, key, path_file FROM pairs WHERE path_file IS NOT NULL"):
            path = self.root / r[3]
            if not path.is_file():
                problems.append(f"missing file {r[3]} (geodesic {r[0]} -> {r[1]})")
            elif deep:
                try:
                    with np.load(path) as z:
                        z["path"], z["faces"]
                except Exception as exc:  # noqa: BLE001
                    problems.append(f"damaged file {r[3]} (geodesic {r[0]} -> {r[1]}: {type(exc).__name__})")
        stale = self._q("SELECT COUNT(*) " + self._STALE_SQL)[0][0]
        if stale:
            problems.append(f"{stale} stale pair results (computed on an LAA mesh that has changed since); "
                            "remove them with 'laa-studio project check --remove-stale', then run "
                            "'laa-studio distances'")
        return problems

    _STALE_SQL = ("FROM pairs WHERE id IN (SELECT p.id FROM pairs p JOIN meshes a ON a.patient_id = p.source "
                  "AND a.kind = 'laa' JOIN meshes b ON b.patient_id = p.target AND b.kind = 'laa' WHERE "
                  "(p.source_sha IS NOT NULL AND p.source_sha != a.sha) OR "
                  "(p.target_sha IS NOT NULL AND p.target_sha != b.sha))")

    def remove_stale_pairs(self) -> int:
        """Delete pair results computed on an LAA mesh that has changed since (and their path
        files); the next distance run computes them again. Returns how many were removed."""
        with self._tx() as c:
            files = [r[0] for r in c.execute("SELECT path_file " + self._STALE_SQL) if r[0]]
            n = c.execute("DELETE " + self._STALE_SQL).rowcount
        self._remove_files(files)
        return int(n)

    def orphan_files(self) -> list[Path]:
        """Array files that no row points to (left by a crash between file write and commit)."""
        used = set(self._referenced_files())
        return [p for p in _array_files(self.root) if p.relative_to(self.root).as_posix() not in used]

    def remove_orphan_files(self, min_age_s: float = 600.0) -> int:
        """Delete array files no row points to (left by a crash between file write and commit).

        Files younger than ``min_age_s`` are kept: another process may be about to commit them.
        Refused on a damaged or read-only project, and when no row points to any file while
        files exist (a lost database, not orphans).
        """
        import time

        self._writable_or_raise()
        orphans = self.orphan_files()
        if orphans and not self._referenced_files():
            raise ProjectError(f"no row of {self.root / DB_NAME} points to any of the {len(orphans)} array files: "
                               "that is a lost database, not orphans; nothing was deleted")
        n = 0
        now = time.time()
        for p in orphans:
            if now - p.stat().st_mtime >= min_age_s:
                p.unlink(missing_ok=True)
                n += 1
        return n

    def backup(self, dest) -> dict:
        """Copy the project to a new folder ``dest``: a consistent snapshot of the database (SQLite
        backup API, safe while other processes write) plus every array file it refers to.

        Written under a temporary name and renamed when complete. Returns ``{"dest", "files",
        "bytes", "missing"}`` (``missing``: referenced files that could not be copied).
        """
        import shutil

        from laa_core.io.files import fsync_dir, is_within

        dest = Path(dest)
        if dest.exists():
            raise ProjectError(f"{dest} exists; choose a new folder for the backup")
        if is_within(dest, self.root):
            raise ProjectError(f"{dest} is inside the project {self.root}; put the backup outside it")
        try:
            dest.parent.mkdir(parents=True, exist_ok=True)
            tmp = dest.with_name(f".tmp-backup-{uuid.uuid4().hex[:8]}-{dest.name}")
            tmp.mkdir()
        except OSError as exc:
            raise ProjectError(f"cannot create the backup folder {dest} ({exc.strerror or exc})") from None
        try:
            copy = sqlite3.connect(tmp / DB_NAME)
            try:
                with self._lock:
                    if self._conn is None:
                        raise ProjectError(f"the project {self.root} is closed; open it again")
                    self._conn.backup(copy)
                used = [r[0] for r in copy.execute(
                    "SELECT file FROM meshes UNION ALL SELECT file FROM images UNION ALL "
                    "SELECT path_file FROM pairs WHERE path_file IS NOT NULL")]
            finally:
                copy.close()
            n_bytes, missing = (tmp / DB_NAME).stat().st_size, []
            for rel in used:
                src = self.root / rel
                if not src.is_file():
                    missing.append(rel)
                    continue
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, tmp / rel)
                n_bytes += src.stat().st_size
            (tmp / ARRAYS).mkdir(exist_ok=True)
            os.replace(tmp, dest)
            fsync_dir(dest.parent)
        except sqlite3.DatabaseError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise ProjectError(f"the database could not be copied ({exc}); copy the folder by hand") from None
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return {"dest": dest, "files": len(used) - len(missing), "bytes": n_bytes, "missing": missing}


def _float(x):
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


def _int(x):
    try:
        return None if x is None else int(x)
    except (TypeError, ValueError):
        return None
