"""A node's process: exit codes, the stop flag its signals set, its logging, its end."""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import NoReturn

from sas_base.errors import SasBaseError
from sas_base.node.exits import EXIT_BAD_INPUT, NodeError
from sas_base.node.realtime import SWITCH_INTERVAL

log = logging.getLogger("sas_base.node")


_PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int | None) -> None:
    """Receive SIGTERM when ``parent_pid`` dies (Linux prctl), so no node outlives a launcher.

    Raises:
        NodeError: ``parent_pid`` is not this process's parent any more (it already died).
    """
    if parent_pid is None:
        return
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent_pid:  # checked after prctl: no window where a death is missed
        raise NodeError(f"--parent-pid {parent_pid}: the launcher is gone, not starting")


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
    # the node has released everything it owns; exit now rather than let the interpreter's
    # finalizers wait on a Zenoh runtime whose peer is frozen (a stopped launcher)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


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
