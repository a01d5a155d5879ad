"""The one lazy-import helper of the packages: names are imported from their submodule on first use."""
from __future__ import annotations

import importlib
import sys


def lazy_exports(package: str, where: dict[str, str]):
    """``(__getattr__, __dir__, __all__)`` for a package whose public names live in submodules.

    ``where``: ``{name: submodule}`` (relative to ``package``). ``package.name`` imports
    ``package.submodule`` on first use and keeps the value on the package, so that
    ``import package`` stays cheap (no torch, VTK or pymeshlab) until a name is used.
    Use in a package's ``__init__``::

        __getattr__, __dir__, __all__ = lazy_exports(__name__, {"segment": "inference"})
    """
    def __getattr__(name):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__, sorted(where)
