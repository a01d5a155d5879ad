"""The one base class of cancellation, shared by every long-running core function."""
from __future__ import annotations


class Cancelled(Exception):
    """A run stopped because its ``cancel()`` callback returned True (not a failure).

    Subclasses say which run (``MatchCancelled``, ``SegmentationCancelled``, ...);
    job runners recognise them all with ``isinstance(exc, Cancelled)``.
    """
