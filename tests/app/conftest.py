"""Fixtures of the GUI tests: a small cohort project, windows that are always closed."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.app.gui_helpers import BALL_CENTRE, BALL_SPACING, Answers

pytest.importorskip("PySide6")
pytest.importorskip("pyvistaqt")


@pytest.fixture(autouse=True)
def _user_config(tmp_path, monkeypatch):
    """Settings (recent projects) go to a temp folder, never the user's."""
    monkeypatch.setenv("LAA_STUDIO_CONFIG_DIR", str(tmp_path / "config"))


@pytest.fixture(scope="session")
def cohort_template(tmp_path_factory) -> Path:
    """A small cohort project (8 synthetic LAAs, all pairs, one clustering), built once.

    The bundled demo is used when it is installed, else the stand-in demo
    (``laa_core.cohort.demo.standin_demo``: descriptor distances). Tests copy it before
    changing it.
    """
    from laa_core.cohort.demo import standin_demo

    root = tmp_path_factory.mktemp("cohort")
    shipped = Path(__file__).resolve().parents[2] / "resources" / "demo"
    if (shipped / "project.sqlite").is_file():
        shutil.copytree(shipped, root / "demo")
        return root / "demo"
    return standin_demo(root / "demo")


@pytest.fixture
def cohort_dir(cohort_template, tmp_path) -> Path:
    """A private copy of the cohort project."""
    dst = tmp_path / "cohort"
    shutil.copytree(cohort_template, dst)
    return dst


@pytest.fixture
def make_window(qtbot):
    """``make_window(project=None, ask=None)``: a shown MainWindow, closed (with its views) at teardown."""
    from app.gui import make_window as _make

    windows = []

    def make(project=None, demo=False, ask=None):
        win = _make(demo=demo, project=project, ask=ask or Answers(True))
        qtbot.addWidget(win)
        qtbot.waitExposed(win)
        windows.append(win)
        return win

    yield make
    for win in windows:
        if not win._closing:
            win.ask = Answers(True)
            win.close()
        for panel in win.panels.values():
            for v in panel._viewers:
                assert v.closed, f"a 3-D view of {panel.title} was left open"


@pytest.fixture
def ball_project(tmp_path):
    """A project with one patient: a CT of a bright ball and its CNN mask (label 1)."""
    import SimpleITK as sitk

    from laa_core.cohort.store import Project

    z, y, x = np.mgrid[0:40, 0:64, 0:64]
    d = np.sqrt(((x - BALL_CENTRE[2]) * BALL_SPACING[0]) ** 2 + ((y - BALL_CENTRE[1]) * BALL_SPACING[1]) ** 2
                + ((z - BALL_CENTRE[0]) * BALL_SPACING[2]) ** 2)
    ball = d <= 18.0
    ct = np.where(ball, 400.0, -50.0) + np.random.default_rng(0).normal(0, 10, ball.shape)
    image = sitk.GetImageFromArray(ct.astype(np.int16))
    image.SetSpacing(BALL_SPACING)
    image.SetOrigin((-40.0, -30.0, 80.0))
    mask = sitk.GetImageFromArray(ball.astype(np.uint8))
    mask.CopyInformation(image)
    pr = Project.create(tmp_path / "p")
    pr.add_patient(patient_id="B1")
    pr.set_scan("B1", image)
    pr.set_mask("B1", "model", mask)
    pr.close()
    return tmp_path / "p"


os.environ.setdefault("OMP_NUM_THREADS", "1")
