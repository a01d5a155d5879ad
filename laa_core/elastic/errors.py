"""Errors of the elastic engine: each a ``ValueError`` subclass with a sentence a user can act on."""
from __future__ import annotations

from laa_core.errors import Cancelled


class ElasticInputError(ValueError):
    """A mesh that the elastic engine cannot use (NaN, too few faces, degenerate, ...)."""


class UnitsMismatchError(ElasticInputError):
    """Two meshes whose sizes differ so much that they are almost surely in different units."""


class MatchCancelled(Cancelled):
    """Raised by :func:`laa_core.elastic.match` when its ``cancel()`` callback returns True."""
