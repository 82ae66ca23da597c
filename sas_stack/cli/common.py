"""What every ``sas-stack`` command shares: exit codes, the parser that raises, common options."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import NoReturn

from sas_base.wire import DEFAULT_LEAD

EXIT_OK, EXIT_BAD_INPUT, EXIT_VIOLATION, EXIT_STACK_FAILURE = 0, 2, 3, 4


class UsageError(Exception):
    """Bad command-line input."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors raise :class:`UsageError` (one line, exit 2)."""

    def error(self, message: str) -> NoReturn:
        """Raise the usage error instead of printing it and exiting."""
        raise UsageError(f"{self.prog}: {message}")


def sas_arguments(parser: argparse.ArgumentParser, bounds: bool = True) -> None:
    """``--sas`` (on, paper, off) and, if ``bounds``, ``--bounds``: every command running one."""
    from sas_service.core.modes import SAS_MODES

    parser.add_argument(
        "--sas",
        choices=list(SAS_MODES),
        default="on",
        help="on: the project's SAS (default); paper: the paper's, as written; off: plain IK",
    )
    if bounds:
        parser.add_argument(
            "--bounds", help="bound set of config/bounds.toml (overrides the scenario)"
        )


def time_scaling_argument(parser: argparse.ArgumentParser) -> None:
    """``--time-scaling on|off``: the hybrid, for every command that runs the SAS."""
    parser.add_argument(
        "--time-scaling",
        choices=["on", "off"],
        help="the hybrid: the SAS may also slow the path down where no deviation within the"
        " budget holds it (default: [time_scaling] enabled of config/sas.toml, on)",
    )
    parser.add_argument(
        "--max-deviation",
        type=float,
        metavar="DEG",
        help="the hybrid's deviation budget [deg], 0-45: the orientation changes up to it,"
        " the time law does the rest; 0: the time law alone (default: [time_scaling]"
        " max_deviation_deg, 10)",
    )


def link_arguments(p: argparse.ArgumentParser) -> None:
    """The real-time link's options (docs/wire.md, "Link modes" and "Missed deadlines")."""
    from robot_sim.core.controller import DEADLINE_POLICIES, DEFAULT_DEADLINE_POLICY

    p.add_argument(
        "--link",
        choices=["lead", "sync"],
        default="lead",
        help="lead: the SAS sends commands up to --lead ticks ahead, robot_sim queues them"
        " (default); sync: one reply per robot state, as a real controller's link",
    )
    p.add_argument(
        "--lead",
        type=int,
        default=DEFAULT_LEAD,
        help=f"lead link: ticks ahead (default {DEFAULT_LEAD})",
    )
    p.add_argument(
        "--deadline-policy",
        choices=sorted(DEADLINE_POLICIES),
        default=DEFAULT_DEADLINE_POLICY,
        help=f"realtime: what a missed deadline does (default {DEFAULT_DEADLINE_POLICY})",
    )
    p.add_argument(
        "--planner-window",
        type=int,
        metavar="TICKS",
        help="the planner's window: references sent ahead of the robot's tick (1 ... any;"
        " a window longer than the path sends it all at once)",
    )


def link_options(args: argparse.Namespace) -> dict:
    """The link's options of :func:`link_arguments`, checked, as ``StackOptions`` keywords."""
    if not 1 <= args.lead <= 1000:
        raise UsageError(f"--lead: must be in [1, 1000] ticks, got {args.lead}")
    if args.planner_window is not None and args.planner_window < 1:
        raise UsageError(f"--planner-window: must be >= 1 tick, got {args.planner_window}")
    return {
        "link": args.link,
        "lead": args.lead,
        "deadline_policy": args.deadline_policy,
        "planner_window": args.planner_window,
    }


def writable(path: Path | None, option: str) -> None:
    """An output path must be writable before anything runs (not after a whole motion)."""
    if path is None:
        return
    folder = path.parent.resolve()
    if not folder.is_dir():
        raise UsageError(f"{option} {path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder, expected a file")
    if not os.access(path if path.exists() else folder, os.W_OK):
        raise UsageError(f"{option} {path}: not writable")


def checked_port(port: int | None, option: str) -> int | None:
    """A TCP port given on the command line, in [1, 65535] (None: none given)."""
    from sas_stack.tools.view import ViewError
    from sas_stack.tools.view import checked_port as view_port

    try:
        return view_port(port, option)
    except ViewError as exc:
        raise UsageError(str(exc)) from None


def floats(text: str, option: str, count: int | None = None) -> list[float]:
    """Comma-separated numbers of ``option`` (exactly ``count`` of them if given)."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not values or (count is not None and len(values) != count):
        raise UsageError(f"{option}: expected {count or 'some'} numbers, got {text!r}")
    return values


def check_max_deviation(value: float | None, hybrid: bool) -> None:
    """``--max-deviation``: a number in [0, 45] degrees, and only with the hybrid on.

    Raises:
        UsageError: It is not, in one line.
    """
    if value is None:
        return
    if not 0.0 <= value <= 45.0:  # also NaN
        raise UsageError(f"--max-deviation: need degrees in [0, 45], got {value}")
    if not hybrid:
        raise UsageError(
            "--max-deviation: the deviation budget is the hybrid's; add --time-scaling on"
        )


def checked_max_deviation(args: argparse.Namespace) -> float | None:
    """``--max-deviation`` of a command that runs a scenario by name, checked (None: not given).

    Whether the hybrid is on: ``--time-scaling``, else the configuration of ``--scenario``
    (or the positional scenario) with ``--sas on``.
    """
    if args.max_deviation is None:
        return None
    if args.time_scaling is not None:
        hybrid = args.time_scaling == "on"
    else:
        from sas_service.core.modes import BASELINES
        from sas_stack.config import load_scenario

        hybrid = load_scenario(args.scenario).params.time_scaling.enabled
        hybrid = hybrid and getattr(args, "sas", "on") not in BASELINES  # as mode_params
    check_max_deviation(args.max_deviation, hybrid)
    return args.max_deviation


def apply_time_scaling(scenario, args: argparse.Namespace):
    """``scenario`` with ``--time-scaling`` and ``--max-deviation`` applied, if given."""
    from sas_stack.config import with_max_deviation, with_time_scaling

    if args.time_scaling is not None:
        scenario = with_time_scaling(scenario, args.time_scaling == "on")
    check_max_deviation(args.max_deviation, scenario.params.time_scaling.enabled)
    if args.max_deviation is not None:
        scenario = with_max_deviation(scenario, args.max_deviation)
    return scenario
