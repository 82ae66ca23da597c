"""A node's command line: the Zenoh flags every node takes, checked at start (exit 2)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import NoReturn

from sas_base import wire
from sas_base.node.exits import NodeError
from sas_base.node.session import MODES
from sas_base.node.supervision import LAUNCHER, SUPERVISION_GRACE


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise NodeError(f"{self.prog}: {message}")


def parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An argument parser whose errors are one-line :class:`NodeError`."""
    return _Parser(prog=prog, description=description)


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    """Zenoh's usual flags plus the project's key prefix."""
    p.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "-l",
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable)",
    )
    p.add_argument("-c", "--config", type=Path, metavar="FILE", help="zenoh JSON5 config file")
    p.add_argument("--mode", help=f"zenoh mode, one of {list(MODES)}")
    p.add_argument("--prefix", default="sas", help="key-expression prefix (default: sas)")
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run under SCHED_FIFO with this priority (1-99; needs CAP_SYS_NICE)",
    )
    p.add_argument(
        "--io-priority",
        type=int,
        default=0,
        metavar="N",
        help="only Zenoh's threads under SCHED_FIFO with this priority, the node's own threads"
        " in the normal class (1-99; needs CAP_SYS_NICE)",
    )
    p.add_argument(
        "--cpus",
        metavar="LIST",
        help="run on these CPUs only, e.g. 1 or 0,2 (sas-stack run gives the SAS service a CPU"
        " of its own in realtime timing)",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument(
        "--supervised",
        action="store_true",
        help=f"stop (robot_sim: brake, then stop) when the launcher's liveliness token"
        f" <prefix>/alive/{LAUNCHER} goes away, or is not there within"
        f" {SUPERVISION_GRACE:.0f} s",
    )
    p.add_argument(
        "--parent-pid",
        type=int,
        metavar="PID",
        help="the launcher's process: receive SIGTERM when it dies (Linux), refuse to start"
        " if it is already gone",
    )


def check_rate(rate: float) -> float:
    """The tick [s] of a ``--rate`` [Hz], validated."""
    if not 50.0 <= rate <= 2000.0:
        raise NodeError(f"--rate: must be in [50, 2000] Hz, got {rate}")
    return 1.0 / rate


def bounds_and_keys(bounds_name: str, prefix: str):
    """The bound set ``bounds_name`` and the keys under ``prefix``, as start-up errors."""
    from sas_base.config import ConfigError, load_bounds

    try:
        return load_bounds(bounds_name), wire.Keys(prefix)
    except (ConfigError, ValueError) as exc:
        raise NodeError(str(exc)) from None


def parse_cpus(text: str | None) -> set[int] | None:
    """``--cpus`` ("0", "1,3", "0-2"): the CPU numbers, or None when not given.

    Raises:
        NodeError: Not a list of CPUs this machine has (the message says which it has).
    """
    if text is None:
        return None
    available = list(range(os.cpu_count() or 1))
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            low, _, high = part.strip().partition("-")
            cpus.update(range(int(low), int(high or low) + 1))
    except ValueError:
        raise NodeError(f"--cpus: expected e.g. 1 or 0,2 or 0-3, got {text!r}") from None
    if not cpus or not cpus <= set(available):
        raise NodeError(f"--cpus: got {text!r}, this machine has CPUs {available}")
    return cpus
