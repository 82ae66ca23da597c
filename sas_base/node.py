"""What every process of the stack shares: Zenoh flags and session, signals, exit codes.

Each process's ``node.py`` builds its own parser with :func:`add_zenoh_arguments`, validates
its arguments at start (one-line errors, exit code 2), opens the session with
:func:`open_session`, declares its liveliness token and runs until :class:`StopFlag` is set by
SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import re
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

import zenoh

from sas_base.errors import SasBaseError

EXIT_OK, EXIT_BAD_INPUT, EXIT_VIOLATION, EXIT_STACK_FAILURE = 0, 2, 3, 4
MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
log = logging.getLogger("sas_base.node")


class NodeError(SasBaseError):
    """A start-up error of a node (one-line message; exit code 2)."""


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
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def check_rate(rate: float) -> float:
    """The tick [s] of a ``--rate`` [Hz], validated."""
    if not 50.0 <= rate <= 2000.0:
        raise NodeError(f"--rate: must be in [50, 2000] Hz, got {rate}")
    return 1.0 / rate


def bounds_and_keys(bounds_name: str, prefix: str):
    """The bound set ``bounds_name`` and the keys under ``prefix``, as start-up errors."""
    from sas_base.config import ConfigError, load_bounds
    from sas_base.wire import Keys

    try:
        return load_bounds(bounds_name), Keys(prefix)
    except (ConfigError, ValueError) as exc:
        raise NodeError(str(exc)) from None


def zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    """Build and validate the Zenoh configuration of ``args``; raises :class:`NodeError`."""
    if args.config is not None:
        if not args.config.is_file():
            raise NodeError(f"--config {args.config}: no such file")
        try:
            config = zenoh.Config.from_file(str(args.config))
        except (zenoh.ZError, ValueError) as exc:
            raise NodeError(f"--config {args.config}: {str(exc).splitlines()[0]}") from None
    else:
        config = zenoh.Config()
        # stay on the endpoints given: no multicast scouting on the network
        config.insert_json5("scouting/multicast/enabled", "false")
    if not 0 <= args.rt_priority <= 99:
        raise NodeError(f"--rt-priority: must be in [0, 99], got {args.rt_priority}")
    if args.mode is not None:
        if args.mode not in MODES:
            raise NodeError(f"--mode: got {args.mode!r}, allowed: {list(MODES)}")
        config.insert_json5("mode", json.dumps(args.mode))
    for flag, endpoints in (("--connect", args.connect), ("--listen", args.listen)):
        for endpoint in endpoints:
            if not _ENDPOINT.match(endpoint):
                raise NodeError(
                    f"{flag} {endpoint!r}: not a zenoh endpoint (e.g. tcp/127.0.0.1:7447)"
                )
    if args.connect:
        config.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.listen:
        config.insert_json5("listen/endpoints", json.dumps(args.listen))
    return config


def open_session(config: zenoh.Config) -> zenoh.Session:
    """Open a Zenoh session; a failure is a :class:`NodeError`."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise NodeError(f"cannot open zenoh session: {str(exc).splitlines()[0]}") from None


class StopFlag:
    """Set by SIGINT/SIGTERM (handlers installed on construction, main thread only).

    Args:
        install_signals: Install the handlers (False for an embedding program or a test).
    """

    def __init__(self, install_signals: bool = True) -> None:
        self._event = threading.Event()
        if install_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: object) -> None:
        log.info("received %s, shutting down", signal.Signals(signum).name)
        self._event.set()

    def set(self) -> None:
        """Request a stop."""
        self._event.set()

    def is_set(self) -> bool:
        """Whether a stop was requested."""
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until a stop is requested or ``timeout`` [s] passes."""
        return self._event.wait(timeout)


def run(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> NoReturn:
    """Run a node's ``main`` and exit with its code; start-up errors print one line, exit 2."""
    try:
        code = main(argv)
    except SasBaseError as exc:  # NodeError, ConfigError, ModelError: bad input at start-up
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    sys.exit(code)


SWITCH_INTERVAL = float(os.environ.get("SAS_SWITCH_INTERVAL", "2e-4"))  # [s]


def realtime_priority(priority: int) -> bool:
    """Run this process (and the threads it creates later, Zenoh's included) under SCHED_FIFO.

    The paper's PC ran an RTAI real-time kernel; on Linux the nearest is a real-time scheduling
    class. Needs root or CAP_SYS_NICE; without them it logs a warning and returns False. Call
    it before opening the Zenoh session, so its threads inherit the policy.
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        log.warning(
            "real-time priority %d not granted (%s): running as a normal process", priority, exc
        )
        return False
    log.info("running with SCHED_FIFO priority %d", priority)
    return True


def freeze_heap() -> None:
    """Move every object allocated so far out of the garbage collector's reach.

    Called once a node has loaded its models and warmed up: the start-up heap (pinocchio,
    PyBullet, numpy, zenoh) is then never traversed again, so collections during the motion
    stay short instead of pausing the 2 ms loop for milliseconds.
    """
    gc.collect()
    gc.freeze()


def setup_logging(verbose: bool, name: str) -> None:
    """Log lines with time, node name and level to stderr; short GIL switch interval.

    Python hands the GIL between threads every 5 ms by default: a Zenoh callback thread could
    wait that long behind a computing thread, more than a 2 ms tick. Nodes use 0.2 ms.
    """
    sys.setswitchinterval(SWITCH_INTERVAL)
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format=f"%(asctime)s {name} %(levelname)s %(message)s",
        stream=sys.stderr,
    )
