"""The ``laa-studio`` command line.

Each area of the core registers its own sub-commands in a module of this
package (``register(subparsers)``); this file only assembles them.
"""
from __future__ import annotations

import argparse
import logging
import sys

from laa_core import __version__
from laa_core.cli import analysis, covariates, distance, project, scan, segment, system

#: Modules that contribute sub-commands, each with ``register(subparsers)``.
COMMAND_MODULES = (distance, project, analysis, scan, segment, system, covariates)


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


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:  # the rotating log file in the user's log folder (never patient names)
        from laa_core.system import setup_logging

        setup_logging()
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
    except (CLIError, ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"laa-studio {args.command}: error: {exc}", file=sys.stderr)
        return 2
