"""The ``laa-studio`` command line.

Each area of the core registers its own sub-commands in a module of this
package (``register(subparsers)``); this file only assembles them.
"""
from __future__ import annotations

import argparse
import logging
import sqlite3
import sys

from laa_core import __version__
from laa_core.cli import analysis, covariates, distance, project, robustness, scan, segment, system

#: Modules that contribute sub-commands, each with ``register(subparsers)``.
COMMAND_MODULES = (distance, project, analysis, scan, segment, system, covariates, robustness)


class CLIError(Exception):
    """An error to print as one clear line and exit non-zero (exit code 2)."""


def _parser_and_commands():
    parser = argparse.ArgumentParser(
        prog="laa-studio",
        description="LAA Studio: left atrial appendage morphology from cardiac CT.",
    )
    parser.add_argument("--version", action="version", version=f"laa-studio {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMAND_MODULES:
        mod.register(sub)
    return parser, sub


def build_parser() -> argparse.ArgumentParser:
    """The ``laa-studio`` argument parser with every sub-command."""
    return _parser_and_commands()[0]


def command_names() -> set[str]:
    """The names of the sub-commands (``laa-studio COMMAND ...``)."""
    return set(_parser_and_commands()[1].choices)


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` as one line (an OS error as 'reason: file')."""
    if isinstance(exc, OSError) and exc.strerror:
        text = f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    else:
        text = str(exc) or type(exc).__name__
    parts = [p.strip() for p in text.splitlines() if p.strip()]
    return "; ".join(parts)


#: Errors that are the input's or the environment's fault: their message is the whole story.
EXPECTED_ERRORS = (CLIError, ValueError, OSError, RuntimeError, MemoryError, sqlite3.DatabaseError,
                   InterruptedError)


def main(argv=None) -> int:
    """Run one command. Exit codes: 0 done; 1 done but incomplete (pairs still missing);
    2 refused or failed (bad input, damaged project, any error: one line on stderr); 130 interrupted."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:  # the rotating log file in the user's log folder (never patient names)
        from laa_core.system import RedactFilter, setup_logging

        setup_logging()
        for h in logging.getLogger().handlers:  # the console too: library messages carry paths
            if not any(isinstance(f, RedactFilter) for f in h.filters):
                h.addFilter(RedactFilter())
    except Exception as exc:  # a read-only home must not stop the command
        logging.getLogger(__name__).warning("no log file: %s", exc)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except EXPECTED_ERRORS as exc:
        print(f"laa-studio {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - a bug: still one line for the user, the trace to the log
        logging.getLogger(__name__).error("internal error in %s", args.command, exc_info=True)
        print(f"laa-studio {args.command}: internal error ({type(exc).__name__}: {one_line(exc)[:200]}); "
              "the details are in the log file ('laa-studio info' shows where)", file=sys.stderr)
        return 2
