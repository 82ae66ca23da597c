"""Supervision: a node started by the launcher stops when the launcher's token goes."""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections.abc import Callable

import zenoh

from sas_base.node.session import undeclare_all

log = logging.getLogger("sas_base.node")


LAUNCHER = "launcher"  # the liveliness token of ``sas-stack run``: <prefix>/alive/launcher


SUPERVISION_GRACE = 10.0  # [s]: how long a supervised node waits for the launcher's token


CONFIRM_DELAY = 0.1  # [s]: after a DELETE of the launcher's token, before asking for it


CONFIRM_TIMEOUT = 1.0  # [s]: how long the launcher has to answer for its token


class LauncherWatch:
    """Calls ``on_lost`` once when the launcher's liveliness token goes away (or never comes).

    Args:
        session: Zenoh session.
        key: The launcher's liveliness key, ``<prefix>/alive/launcher``.
        on_lost: Called (from a Zenoh or timer thread) with a one-line reason.
        grace: How long to wait for the token at start [s].
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        on_lost: Callable[[str], None],
        grace: float = SUPERVISION_GRACE,
    ) -> None:
        self._on_lost, self._fired, self._seen = on_lost, threading.Event(), threading.Event()
        self._session, self._key = session, key
        self._confirming = threading.Lock()
        self._sub = session.liveliness().declare_subscriber(key, self._on_sample, history=True)
        self._timer = threading.Timer(grace, self._check_seen)
        self._timer.daemon = True
        self._timer.start()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._seen.set()
        elif self._confirming.acquire(blocking=False):  # one confirmation at a time
            threading.Thread(target=self._confirm, daemon=True, name="supervision").start()

    def _confirm(self) -> None:
        """A token DELETE: stop unless the launcher still answers for its token.

        A DELETE whose token is still alive has been seen under load (a live launcher, every
        command still delivered); a dead, frozen or unreachable launcher answers nothing
        within :data:`CONFIRM_TIMEOUT`, so the node stops at most that much later.
        """
        try:
            time.sleep(CONFIRM_DELAY)
            try:
                replies = self._session.liveliness().get(self._key, timeout=CONFIRM_TIMEOUT)
                alive = any(reply.ok is not None for reply in replies)
            except zenoh.ZError:
                alive = False
            if alive:
                log.warning("supervision: the launcher's token went away, yet it answers: kept")
            else:
                self._lost("the launcher's liveliness token went away")
        finally:
            self._confirming.release()

    def _check_seen(self) -> None:
        if not self._seen.is_set():
            self._lost("no launcher came alive")

    def _lost(self, reason: str) -> None:
        if not self._fired.is_set():
            self._fired.set()
            log.warning("supervision: %s", reason)
            self._on_lost(reason)

    def close(self) -> None:
        """Stop watching."""
        self._timer.cancel()
        undeclare_all([self._sub])


def supervise(
    args: argparse.Namespace, session: zenoh.Session, key: str, on_lost: Callable[[str], None]
) -> LauncherWatch | None:
    """A :class:`LauncherWatch` if the node runs ``--supervised``, else None."""
    return LauncherWatch(session, key, on_lost) if args.supervised else None
