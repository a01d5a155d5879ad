"""``laa-studio`` (app.main): a sub-command runs the command line without loading Qt; anything else
opens the GUI; ``--self-check`` is the packaged app's health check."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def calls(monkeypatch):
    import app.gui
    import laa_core.cli

    seen = []
    monkeypatch.setattr(laa_core.cli, "main", lambda argv: seen.append(("cli", list(argv))) or 7)
    monkeypatch.setattr(app.gui, "run_gui", lambda argv: seen.append(("gui", list(argv))) or 3)
    return seen


@pytest.mark.parametrize("argv, want", [
    (["--self-check"], ("cli", ["self-check"])),
    (["--self-check", "--quick"], ("cli", ["self-check", "--quick"])),
    (["project", "list", "/p"], ("cli", ["project", "list", "/p"])),
    (["distances", "/p", "--workers", "1"], ("cli", ["distances", "/p", "--workers", "1"])),
    (["--version"], ("cli", ["--version"])),
    (["-h"], ("cli", ["-h"])),
    ([], ("gui", [])),
    (["--demo"], ("gui", ["--demo"])),
    (["/home/me/cohort"], ("gui", ["/home/me/cohort"])),
    (["projects"], ("gui", ["projects"])),          # a folder named like a command is not a command
])
def test_dispatch(calls, argv, want):
    from app.main import main

    rc = main(argv)
    assert calls == [want] and rc == (7 if want[0] == "cli" else 3)


def test_every_cli_command_is_dispatched_to_the_cli(calls):
    from app.main import main
    from laa_core.cli import command_names

    names = command_names()
    assert {"project", "distances", "import-ct", "segment", "self-check", "report"} <= set(names)
    for name in names:
        main([name])
    assert [c[0] for c in calls] == ["cli"] * len(names)


def test_a_command_never_loads_qt():
    code = ("import sys; from app.main import main; rc = main(['info']); "
            "print('QT' if any(m.startswith('PySide6') for m in sys.modules) else 'NOQT', rc)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "NOQT 0"
