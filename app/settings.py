"""Qt settings of the window (its geometry) and the in-memory log.

Settings live in the user's config folder (``laa_core.system.user_dir``), never in
the install folder; ``LAA_STUDIO_CONFIG_DIR`` moves them (tests use a temp dir).
Recent projects are the core's (``laa_core.system.recent_projects``), shared with
the CLI. The per-project session (patient, tab, camera) is stored in the project
itself through ``Project.set_setting`` (see ``MainWindow.save_session``).
"""
from __future__ import annotations

import collections
import logging
from pathlib import Path

from PySide6 import QtCore

LOG_LINES = 2000


def config_dir() -> Path:
    from laa_core.system import user_dir

    return user_dir("config")


def app_settings() -> QtCore.QSettings:
    """A QSettings in an INI file in the user config folder."""
    d = config_dir()
    d.mkdir(parents=True, exist_ok=True)
    return QtCore.QSettings(str(d / "laa-studio.ini"), QtCore.QSettings.IniFormat)


class MemoryLogHandler(logging.Handler):
    """Keeps the last log lines for Help > Show log."""

    def __init__(self):
        super().__init__(logging.INFO)
        from laa_core.system import RedactFilter

        self.addFilter(RedactFilter())  # file names and paths often carry a patient's name
        self.lines: collections.deque[str] = collections.deque(maxlen=LOG_LINES)
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s",
                                            "%H:%M:%S"))

    def emit(self, record):
        try:
            self.lines.append(self.format(record))
        except Exception:  # never let logging break the GUI
            pass

    def text(self) -> str:
        return "\n".join(self.lines)


_HANDLER: MemoryLogHandler | None = None


def memory_log() -> MemoryLogHandler:
    """The process-wide log buffer (installed on the root logger once)."""
    global _HANDLER
    if _HANDLER is None:
        _HANDLER = MemoryLogHandler()
        root = logging.getLogger()
        root.addHandler(_HANDLER)
        if root.level > logging.INFO or root.level == logging.NOTSET:
            root.setLevel(logging.INFO)
    return _HANDLER
