"""User folders, settings, logging (rotation, redaction) and the self-check command."""
import logging
from pathlib import Path

import numpy as np
import pytest

from laa_core import system
from laa_core.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[2]
ENV = ("LAA_STUDIO_HOME", "LAA_STUDIO_CONFIG_DIR", "LAA_STUDIO_DATA_DIR", "LAA_STUDIO_LOG_DIR",
       "LAA_STUDIO_CACHE_DIR")


@pytest.fixture
def home(tmp_path, monkeypatch):
    for k in ENV:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("LAA_STUDIO_HOME", str(tmp_path / "home"))
    yield tmp_path / "home"
    system.shutdown_logging()


def test_user_dirs_are_outside_the_install_folder(monkeypatch, tmp_path):
    for k in ENV:
        monkeypatch.delenv(k, raising=False)
    dirs = system.user_dirs(create=False)
    assert set(dirs) == {"config", "data", "log", "cache"}
    for kind, d in dirs.items():
        assert d.is_absolute() and ROOT not in d.resolve().parents and d.resolve() != ROOT, (kind, d)
    assert len(set(dirs.values())) == 4
    monkeypatch.setenv("LAA_STUDIO_HOME", str(tmp_path / "h"))
    monkeypatch.setenv("LAA_STUDIO_LOG_DIR", str(tmp_path / "logs"))
    assert system.user_dir("config") == tmp_path / "h" / "config" and (tmp_path / "h" / "config").is_dir()
    assert system.log_path() == tmp_path / "logs" / system.LOG_FILE
    with pytest.raises(ValueError, match="unknown user folder"):
        system.user_dir("tmp")


def test_settings_and_recent_projects(home, tmp_path):
    assert system.load_settings() == {}
    system.set_setting("preset", "laa")
    assert system.get_setting("preset") == "laa" and system.settings_path().parent == home / "config"
    projects = []
    for k in range(12):
        p = tmp_path / f"p{k}"
        p.mkdir()
        (p / "project.sqlite").write_bytes(b"")
        projects.append(p)
        system.add_recent_project(p)
    system.add_recent_project(projects[3])  # re-opening moves it to the front, no duplicate
    recent = system.recent_projects()
    assert recent[0] == str(projects[3].resolve()) and len(recent) == system.MAX_RECENT
    assert len(set(recent)) == len(recent)
    (projects[11] / "project.sqlite").unlink()  # a project that went away is not offered
    assert str(projects[11].resolve()) not in system.recent_projects()
    system.settings_path().write_text("{ not json")
    assert system.load_settings() == {}            # a corrupt file is set aside, not a crash
    assert system.settings_path().with_suffix(".corrupt.json").is_file()
    with pytest.raises(ValueError, match="JSON"):
        system.save_settings({"x": object()})


def test_log_file_redacts_and_rotates(home):
    path = system.setup_logging()
    assert path == home / "log" / system.LOG_FILE
    log = logging.getLogger("laa_core.test")
    log.info("imported scan for patient %s, PatientName=DOE^JANE, PatientBirthDate: 19500101", "LAA-0007")
    text = path.read_text()
    assert "patient LAA-0007" in text and "PatientName=<redacted>" in text
    assert "DOE" not in text and "19500101" not in text     # identities never reach the file
    # hospitals name files and folders after the patient: paths and data-file names are masked
    log.warning("could not read /data/Doe_Jane_CTA/IM0001.dcm, nor Doe_Jane.nii.gz (3/4 pairs done)")
    text = path.read_text()
    assert "Doe_Jane" not in text and "IM0001" not in text
    assert "could not read <path>, nor <file> (3/4 pairs done)" in text

    assert system.setup_logging(max_bytes=2000, backups=2) == path     # again: same handler, new limits
    root = logging.getLogger()
    assert sum(isinstance(h, logging.handlers.RotatingFileHandler) for h in root.handlers) == 1
    for k in range(200):
        log.info("line %03d %s", k, "x" * 40)
    backups = sorted(p.name for p in path.parent.glob(system.LOG_FILE + ".*"))
    assert backups == [system.LOG_FILE + ".1", system.LOG_FILE + ".2"]   # rotated, only 2 kept
    assert path.stat().st_size <= 2000
    text = "".join(p.read_text() for p in path.parent.glob(system.LOG_FILE + "*"))
    assert "line 199" in text and "line 000" not in text


def test_resource_path():
    assert system.resource_path("selfcheck", "laa_windsock.ply").is_file()
    with pytest.raises(FileNotFoundError, match="reinstall"):
        system.resource_path("selfcheck", "nothing.ply")


def test_self_check_passes_in_process(home, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli_main(["self-check", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    lines = [ln for ln in text.splitlines() if ln.startswith(("OK", "FAIL"))]
    assert len(lines) == 7 and all(ln.startswith("OK") for ln in lines), text
    assert "self-check passed" in text
    pdf = out / "selfcheck_report.pdf"
    assert pdf.read_bytes().startswith(b"%PDF")
    import imageio.v3 as iio

    img = iio.imread(out / "selfcheck_render.png")
    assert img.shape[:2] == (320, 320) and np.asarray(img, float).var() > 50
    assert "self-check started" in (home / "log" / system.LOG_FILE).read_text()


def test_self_check_fails_clearly_without_the_engine(home, tmp_path, capsys, monkeypatch):
    import sys

    from laa_core.cli import system as cli_system

    steps = dict(cli_system.STEPS)
    monkeypatch.setattr(cli_system, "STEPS", tuple((k, steps[k]) for k in ("environment", "load meshes",
                                                                          "elastic distance")))
    monkeypatch.setitem(sys.modules, "laa_core.elastic", None)       # import fails
    rc = cli_main(["self-check", "--out", str(tmp_path / "o")])
    text = capsys.readouterr().out
    assert rc == 1
    assert any(ln.startswith("FAIL") and "elastic distance" in ln and "not available" in ln
               for ln in text.splitlines()), text
    assert "self-check FAILED: 1 of 3 steps" in text


def test_packaging_files_are_well_formed():
    """The spec is Python, the scripts are valid bash, the desktop entry names an existing icon."""
    import ast
    import configparser
    import subprocess

    import imageio.v3 as iio

    ast.parse((ROOT / "packaging" / "laa-studio.spec").read_text())
    for script in ("build.sh", "install-desktop.sh"):
        subprocess.run(["bash", "-n", str(ROOT / "packaging" / script)], check=True)
    entry = configparser.ConfigParser(interpolation=None)
    entry.optionxform = str
    entry.read(ROOT / "packaging" / "laa-studio.desktop")
    d = entry["Desktop Entry"]
    assert d["Type"] == "Application" and d["Exec"].startswith("laa-studio") and d["Terminal"] == "false"
    assert d["Categories"].endswith(";") and "MedicalSoftware" in d["Categories"]
    icon = iio.imread(ROOT / "resources" / "icons" / f"{d['Icon']}.png")
    assert icon.shape[:2] == (256, 256) and np.asarray(icon, float).var() > 100
    assert (ROOT / "resources" / "icons" / f"{d['Icon']}.svg").read_text().lstrip().startswith("<?xml")
