"""``sas-stack``: command-line entry point.

Exit codes: 0 success (every joint bound held), 3 a bound was broken or the run could not
complete, 2 bad input (one line on stderr saying what and where).
"""

from __future__ import annotations

import argparse
import errno
import logging
import signal
import sys
import threading

from sas_service.core.errors import SasError
from sas_stack.cli import lab_commands, run_commands, tool_commands
from sas_stack.cli.common import EXIT_BAD_INPUT, EXIT_STACK_FAILURE, Parser, UsageError

# the commands, in the order ``sas-stack --help`` lists them
COMMANDS = (
    run_commands.add_simulate,
    run_commands.add_check,
    run_commands.add_run,
    run_commands.add_keys,
    lab_commands.add_paper,
    lab_commands.add_scan,
    tool_commands.add_replay,
    tool_commands.add_plot,
    lab_commands.add_bench,
    tool_commands.add_bus,
    tool_commands.add_export,
    tool_commands.add_view,
    tool_commands.add_check_planner,
)


def build_parser() -> argparse.ArgumentParser:
    """The ``sas-stack`` parser: each command group adds its own sub-parsers."""
    parser = Parser(prog="sas-stack", description="Singularity Avoidance System stack")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    from sas_base.errors import SasBaseError

    # Ctrl-C ends every command, even one started in the background by a shell, which starts
    # it with SIGINT ignored (inherited by the Rerun viewer too: `view --web` then never ended)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO,
            format="%(levelname)s %(name)s: %(message)s",
        )
        return args.handler(args)
    except (UsageError, SasBaseError, SasError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):  # not bad input: the machine's state
            print(f"error: {where}{exc.strerror} (the disk is full)", file=sys.stderr)
            return EXIT_STACK_FAILURE
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def entry() -> None:
    """Console script."""
    sys.exit(main())
