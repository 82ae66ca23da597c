"""The operator's run-time SAS switch: ``<prefix>/launcher/sas``, forwarded to the SAS service.

``sas-stack sas on|off`` (the observer's identity) asks the launcher; only the launcher's
session may query ``sas/enabled``, so it forwards the request and returns the answer.
"""

from __future__ import annotations

import logging
import threading

import zenoh

from sas_base import wire
from sas_stack.run.access import SWITCH_KEY
from sas_stack.run.capture import query

log = logging.getLogger("sas_stack.run.launcher")


class SasSwitch:
    """The switch's queryable and the thread that answers it.

    Args:
        session: The router's session.
        keys: The run's keys.
    """

    def __init__(self, session: zenoh.Session, keys: wire.Keys) -> None:
        self.session, self.keys = session, keys
        self._queryable = session.declare_queryable(f"{keys.prefix}/{SWITCH_KEY}")
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._serve_switch, name="sas-switch", daemon=True)
        self._thread.start()

    def _serve_switch(self) -> None:
        """Answer ``<prefix>/launcher/sas``: ``on``, ``off`` or nothing (read), via sas/enabled."""
        while not self._closed.wait(0.05):
            while (request := self._queryable.try_recv()) is not None:
                payload = request.payload.to_bytes() if request.payload else b""
                if payload not in (b"", b"on", b"off"):
                    answer: dict | None = {"ok": False, "error": "expected 'on', 'off' or nothing"}
                else:
                    answer = query(self.session, self.keys.sas_enabled, payload, timeout=2.0)
                    if answer is None:
                        answer = {"ok": False, "error": "the SAS service did not answer"}
                    elif payload:
                        log.info("the SAS was switched %s at run time", payload.decode())
                try:
                    request.reply(request.key_expr, wire.encode_json(answer))
                except zenoh.ZError as exc:
                    log.warning("could not answer %s: %s", request.key_expr, exc)
                request.drop()

    def close(self) -> None:
        """Stop answering."""
        self._closed.set()
        self._thread.join(timeout=1.0)
        self._queryable.undeclare()
