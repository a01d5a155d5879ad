"""Every LAA_* environment variable is listed once (laa_core.env) and in the README."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from laa_core import env

ROOT = Path(__file__).resolve().parents[2]
ENV_CALLS = ("environ.get", "getenv", "setenv", "delenv", "environ.setdefault", "environ.pop")


def env_uses(folders=("laa_core", "app", "tests", "benchmarks", "packaging")):
    """``[(file, line, name, direct)]`` for every LAA_* variable read or set through os.environ /
    monkeypatch; ``direct``: read with os.environ / os.getenv rather than ``laa_core.env.get``."""
    out = []
    for folder in folders:
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                name = None
                if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
                    if ast.unparse(node.func).endswith(ENV_CALLS):
                        name = node.args[0].value
                elif isinstance(node, ast.Subscript) and ast.unparse(node.value).endswith("environ"):
                    if isinstance(node.slice, ast.Constant):
                        name = node.slice.value
                elif isinstance(node, ast.Compare) and ast.unparse(node.comparators[0]).endswith("environ"):
                    if isinstance(node.left, ast.Constant):
                        name = node.left.value
                if isinstance(name, str) and name.startswith("LAA_"):
                    out.append((path.relative_to(ROOT), node.lineno, name))
    return out


def test_every_variable_used_is_listed():
    unlisted = [u for u in env_uses() if u[2] not in env.VARIABLES]
    assert unlisted == []


def test_the_core_and_the_app_read_them_through_the_list():
    direct = [u for u in env_uses(("laa_core", "app")) if u[0].name != "env.py"]
    assert direct == []


def test_the_readme_lists_every_variable():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert [name for name in env.VARIABLES if f"`{name}`" not in readme] == []


def test_get_refuses_a_name_that_is_not_listed(monkeypatch):
    monkeypatch.setenv(env.ELASTIC_THREADS, "3")
    assert env.get(env.ELASTIC_THREADS) == "3"
    monkeypatch.delenv(env.ELASTIC_THREADS)
    assert env.get(env.ELASTIC_THREADS, "1") == "1"
    with pytest.raises(KeyError, match="not an LAA Studio environment variable"):
        env.get("LAA_NO_SUCH_THING")
