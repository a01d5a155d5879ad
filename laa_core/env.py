"""Every environment variable LAA Studio reads: the one list (the README repeats it).

Code reads a variable through :func:`get` with one of the names below, so that a
new variable cannot be added without being listed (``tests/core/test_env.py``).
"""
from __future__ import annotations

import os

HOME = "LAA_STUDIO_HOME"
CONFIG_DIR = "LAA_STUDIO_CONFIG_DIR"
DATA_DIR = "LAA_STUDIO_DATA_DIR"
LOG_DIR = "LAA_STUDIO_LOG_DIR"
CACHE_DIR = "LAA_STUDIO_CACHE_DIR"
DEMO_DIR = "LAA_STUDIO_DEMO_DIR"
SEGMENTER_WEIGHTS = "LAA_SEGMENTER_WEIGHTS"
ELASTIC_THREADS = "LAA_ELASTIC_THREADS"
DEID_SALT = "LAA_DEID_SALT"
SHARED_DATA = "LAA_SHARED_DATA"
MATCH_FN = "LAA_STUDIO_MATCH_FN"
STANDIN_DELAY = "LAA_STUDIO_STANDIN_DELAY"
TEST_TWIN = "LAA_TEST_TWIN"

#: ``{name: what it does}``, in the order the README lists them.
VARIABLES = {
    HOME: "one folder for all user files (config/, data/, log/, cache/ under it): portable installs, tests",
    CONFIG_DIR: "the settings folder (settings.json, window geometry, de-identification salt)",
    DATA_DIR: "the data folder (the user's copy of the demo cohort, trained network weights)",
    LOG_DIR: "the folder of the rotating log file",
    CACHE_DIR: "the cache folder (self-check output)",
    DEMO_DIR: "another shipped demo project folder than resources/demo (packaging, tests)",
    SEGMENTER_WEIGHTS: "the segmentation network's weights file (default resources/models/la_unet.pt)",
    ELASTIC_THREADS: "torch threads of one elastic matching in this process (default 1)",
    DEID_SALT: "the salt of DICOM pseudonyms (default: a random per-user salt in the config folder)",
    SHARED_DATA: "the shared data folder of real atria and scans for tests and benchmarks (default ../shared/data)",
    MATCH_FN: "tests and benchmarks only: 'module:function' replacing the elastic matcher of distance runs",
    STANDIN_DELAY: "tests only: seconds each pair of the stand-in matcher takes",
    TEST_TWIN: "tests only: the JSON file of distances the placement test's matcher reads in its worker process",
}


def get(name: str, default: str | None = None) -> str | None:
    """The value of the listed variable ``name`` (``default`` when unset or empty)."""
    if name not in VARIABLES:
        raise KeyError(f"{name} is not an LAA Studio environment variable (laa_core.env.VARIABLES)")
    return os.environ.get(name) or default
