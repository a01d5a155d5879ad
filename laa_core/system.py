"""User folders, settings file, recent projects, logging, bundled resources.

LAA Studio never writes into its own install folder (it may be read-only, or
a PyInstaller bundle): everything it writes goes to the user's folders,
found with ``platformdirs`` (Linux: ``~/.config/laa-studio``,
``~/.local/share/laa-studio``, ``~/.local/state/laa-studio/log``,
``~/.cache/laa-studio``; the Windows/macOS equivalents elsewhere).

Environment overrides (tests, portable installs): ``LAA_STUDIO_HOME`` puts all
four under one folder (``config/``, ``data/``, ``log/``, ``cache/``);
``LAA_STUDIO_CONFIG_DIR``, ``LAA_STUDIO_DATA_DIR``, ``LAA_STUDIO_LOG_DIR``,
``LAA_STUDIO_CACHE_DIR`` move one each (``LAA_STUDIO_CONFIG_DIR`` is also what
``app/settings.py`` uses).

Logging policy: log messages name patients by their project ID only (never a
name, birth date or DICOM identifier). :class:`RedactFilter`, installed by
:func:`setup_logging`, additionally masks the values of identifying DICOM
keywords should one slip into a message.
"""
from __future__ import annotations

import json
import logging
import logging.handlers
import math
import os
import re
import sys
import tempfile
from pathlib import Path

from laa_core import env

APP_NAME = "laa-studio"
LOG_FILE = "laa-studio.log"
MAX_RECENT = 10

_KINDS = {"config": env.CONFIG_DIR, "data": env.DATA_DIR, "log": env.LOG_DIR, "cache": env.CACHE_DIR}


class UserFolderError(ValueError):
    """A problem with the user's folders or settings files, with what to do about it."""


def user_dir(kind: str, create: bool = True) -> Path:
    """The user folder of ``kind`` (``config``, ``data``, ``log`` or ``cache``), created if missing."""
    if kind not in _KINDS:
        raise ValueError(f"unknown user folder kind {kind!r}; use one of {', '.join(_KINDS)}")
    own = env.get(_KINDS[kind])
    home = env.get(env.HOME)
    if own:
        path = Path(own)
    elif home:
        path = Path(home) / kind
    else:
        import platformdirs

        path = Path({
            "config": platformdirs.user_config_dir,
            "data": platformdirs.user_data_dir,
            "log": platformdirs.user_log_dir,
            "cache": platformdirs.user_cache_dir,
        }[kind](APP_NAME, appauthor=False))
    path = path.expanduser()
    if create:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserFolderError(f"cannot create the {kind} folder {path} ({exc.strerror}); set "
                               f"{_KINDS[kind]} or LAA_STUDIO_HOME to a writable folder") from None
    return path


def user_dirs(create: bool = True) -> dict[str, Path]:
    """All four user folders: ``{"config", "data", "log", "cache"} -> Path``."""
    return {k: user_dir(k, create) for k in _KINDS}


def settings_path() -> Path:
    """The JSON settings file of the core (``config/settings.json``)."""
    return user_dir("config") / "settings.json"


def log_path() -> Path:
    """The current log file (rotated into ``.1`` ... ``.5`` next to it)."""
    return user_dir("log") / LOG_FILE


# ----------------------------------------------------------------------------- settings
def _write_json_atomic(path: Path, obj) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(obj, fh, indent=1, sort_keys=True)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_settings() -> dict:
    """The settings dict (empty when there is no file yet; a corrupt file is set aside)."""
    p = settings_path()
    if not p.is_file():
        return {}
    try:
        value = json.loads(p.read_text(encoding="utf-8"))
        if not isinstance(value, dict):
            raise ValueError("not a JSON object")
        return value
    except (ValueError, OSError) as exc:
        bad = p.with_suffix(".corrupt.json")
        os.replace(p, bad)
        logging.getLogger(__name__).warning("settings file %s was unreadable (%s); moved to %s and "
                                            "started with defaults", p, exc, bad.name)
        return {}


def save_settings(settings: dict) -> Path:
    """Write the settings dict (JSON values only) atomically; returns the file."""
    try:
        json.dumps(settings)
    except TypeError as exc:
        raise UserFolderError(f"settings must be JSON values: {exc}") from None
    p = settings_path()
    _write_json_atomic(p, settings)
    return p


def get_setting(key: str, default=None):
    return load_settings().get(key, default)


def set_setting(key: str, value) -> None:
    s = load_settings()
    s[key] = value
    save_settings(s)


def recent_projects(existing_only: bool = True) -> list[str]:
    """Recently opened project folders, newest first (only those still present by default)."""
    items = [str(p) for p in get_setting("recent_projects", []) if isinstance(p, str)]
    if existing_only:
        items = [p for p in items if (Path(p) / "project.sqlite").is_file()]
    return items


def add_recent_project(path) -> list[str]:
    """Put a project folder first in the recent list (at most :data:`MAX_RECENT`); returns the list."""
    path = str(Path(path).expanduser().resolve())
    items = [path] + [p for p in recent_projects(existing_only=False) if p != path]
    set_setting("recent_projects", items[:MAX_RECENT])
    return items[:MAX_RECENT]


def format_eta(seconds) -> str:
    """Time left in words, for the GUI and the CLI: ``"ETA 1 min 05 s"``; ``""`` when unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return ""
    s = int(round(seconds))
    if s >= 3600:
        return f"ETA {s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"ETA {s // 60} min {s % 60:02d} s"
    return f"ETA {s} s"


# ----------------------------------------------------------------------------- logging
_IDENTIFYING = ("PatientName", "PatientBirthDate", "PatientAddress", "OtherPatientNames",
                "PatientTelephoneNumbers", "PatientMotherBirthName", "ReferringPhysicianName",
                "PerformingPhysicianName", "InstitutionName", "InstitutionAddress")
_REDACT_RE = re.compile(r"(\b(?:%s)\b['\"]?\s*[=:]\s*)('[^']*'|\"[^\"]*\"|[^,;\s)}\]]+)" % "|".join(_IDENTIFYING))
# Paths in library messages (VTK, ITK) can hold a patient's name (a folder named after them):
# absolute POSIX / Windows / home paths, and bare names of scan and mesh files.
_PATH_RE = re.compile(r"(?<![\w:/.~\-])(?:[A-Za-z]:[\\/]|~/|/)(?:[^\s'\"<>|,;()\[\]{}]+)")
_FILE_RE = re.compile(r"(?<![\w\-])[\w.\-^]+\.(?:ply|stl|obj|vtk|vtp|off|nii\.gz|nii|nrrd|nhdr|mha|mhd|dcm|ima)\b",
                      re.IGNORECASE)


def redact_paths(text: str, *paths) -> str:
    """``text`` with file-system paths and scan/mesh file names replaced by ``<path>`` / ``<file>``.

    ``paths``: specific paths whose every appearance (whole, or its name alone) is also replaced.
    """
    text = str(text)
    for p in paths:
        p = str(p)
        if p:
            text = text.replace(p, "<path>")
            name = os.path.basename(p.rstrip("/\\"))
            if len(name) >= 3:
                text = text.replace(name, "<file>")
    # source files of a traceback (``.../laa_core/x.py``) are kept: they name code, not patients
    text = _PATH_RE.sub(lambda m: m.group(0) if m.group(0).endswith(".py") else "<path>", text)
    return _FILE_RE.sub("<file>", text)


class RedactFilter(logging.Filter):
    """Masks the values of identifying DICOM keywords (``PatientName=...`` -> ``PatientName=<redacted>``)
    and file paths (a folder may be named after a patient: :func:`redact_paths`),
    in messages and in tracebacks."""

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        red = redact_paths(_REDACT_RE.sub(r"\1<redacted>", msg))
        if red != msg:
            record.msg, record.args = red, ()
        if record.exc_info and not record.exc_text:
            record.exc_text = logging.Formatter().formatException(record.exc_info)
        if record.exc_text:
            record.exc_text = redact_paths(_REDACT_RE.sub(r"\1<redacted>", record.exc_text))
        return True


_HANDLER_TAG = "_laa_studio_file_handler"


def setup_logging(level=logging.INFO, console: bool = False, max_bytes: int = 1_000_000,
                  backups: int = 5) -> Path:
    """Log to a rotating file in the user log folder; returns the log file.

    Safe to call more than once (the file handler is installed once and its
    limits updated). ``max_bytes``: size at which the file rotates; ``backups``:
    rotated files kept (``laa-studio.log.1`` ... ``.N``). ``console``: also log
    to stderr.
    """
    path = log_path()
    root = logging.getLogger()
    handler = next((h for h in root.handlers if getattr(h, _HANDLER_TAG, False)), None)
    if handler is not None and Path(handler.baseFilename) != path:
        root.removeHandler(handler)
        handler.close()
        handler = None
    if handler is None:
        handler = logging.handlers.RotatingFileHandler(path, maxBytes=int(max_bytes), backupCount=int(backups),
                                                       encoding="utf-8", delay=True)
        setattr(handler, _HANDLER_TAG, True)
        handler.setFormatter(logging.Formatter("%(asctime)s %(process)d %(levelname)s %(name)s: %(message)s"))
        handler.addFilter(RedactFilter())
        root.addHandler(handler)
    handler.maxBytes, handler.backupCount = int(max_bytes), int(backups)
    handler.setLevel(level)
    if console and not any(getattr(h, "_laa_studio_console", False) for h in root.handlers):
        ch = logging.StreamHandler(sys.stderr)
        ch._laa_studio_console = True  # noqa: SLF001
        ch.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        ch.addFilter(RedactFilter())
        root.addHandler(ch)
    if root.level > level:
        # let the file see ``level`` without making the existing console handlers chattier
        for h in root.handlers:
            if h is not handler and h.level == logging.NOTSET:
                h.setLevel(root.level)
        root.setLevel(level)
    return path


def shutdown_logging() -> None:
    """Remove and close the handlers that :func:`setup_logging` installed."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, _HANDLER_TAG, False) or getattr(h, "_laa_studio_console", False):
            root.removeHandler(h)
            h.close()


# ----------------------------------------------------------------------------- resources
def install_root() -> Path:
    """The folder that holds ``resources/`` (the repository or the PyInstaller bundle); read only."""
    if getattr(sys, "frozen", False) and hasattr(sys, "_MEIPASS"):
        return Path(sys._MEIPASS)  # noqa: SLF001
    return Path(__file__).resolve().parents[1]


def resource_path(*parts) -> Path:
    """A bundled resource, e.g. ``resource_path("selfcheck", "laa_a.ply")``; raises if missing."""
    p = install_root().joinpath("resources", *parts)
    if not p.exists():
        raise FileNotFoundError(f"bundled resource {'/'.join(map(str, parts))} is missing "
                                f"(looked in {p.parent}); the installation is incomplete — reinstall")
    return p


def versions() -> dict[str, str]:
    """Versions of the app, Python and the main libraries (those importable)."""
    from importlib import metadata

    from laa_core import __version__

    out = {"laa-studio": __version__, "python": sys.version.split()[0]}
    for dist in ("numpy", "scipy", "torch", "vtk", "pyvista", "pymeshlab", "SimpleITK", "scikit-learn",
                 "reportlab", "matplotlib", "PySide6", "PySide6-Essentials", "pyvistaqt", "pydicom",
                 "dask", "platformdirs"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out
