"""Entry point of ``laa-studio``: a sub-command runs the command line, otherwise the GUI opens."""
from __future__ import annotations

import sys


def main(argv=None) -> int:
    import multiprocessing

    multiprocessing.freeze_support()  # frozen bundle: distance workers are spawned processes
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--self-check"]:  # packaged-app health check, a CLI command underneath
        argv = ["self-check"] + argv[1:]
    from laa_core.cli import command_names

    if argv and (argv[0] in command_names() or argv[0] in ("-h", "--help", "--version")):
        from laa_core.cli import main as cli_main

        return cli_main(argv)
    from app.gui import run_gui  # imported late: the CLI never loads Qt

    return run_gui(argv)


if __name__ == "__main__":
    sys.exit(main())
