"""The application loads pymeshlab in the main thread at import (see app/__init__.py)."""
from __future__ import annotations

import subprocess
import sys


def test_importing_the_app_loads_pymeshlab_in_the_main_thread():
    code = "import sys, app; sys.exit(0 if 'pymeshlab' in sys.modules else 3)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
