"""A node's Zenoh session: its config, opening and closing it, queries and records."""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from sas_base import wire
from sas_base.node.exits import NodeError
from sas_base.node.realtime import realtime_priority

log = logging.getLogger("sas_base.node")
MODES = ("peer", "client", "router")


_ENDPOINT = re.compile(
    r"^(?:(?:tcp|udp|tls|quic|ws)/(?:\[[0-9a-fA-F:.]+\]|[^\s:/\[\]]+):(?P<port>\d{1,5})"
    r"|unixsock-stream/\S+)$"
)


def valid_endpoint(endpoint: str) -> bool:
    """Whether ``endpoint`` is a Zenoh endpoint such as ``tcp/127.0.0.1:7447``."""
    match = _ENDPOINT.match(endpoint)
    return bool(match) and (match["port"] is None or int(match["port"]) <= 65535)


def undeclare_all(entities: list[Any]) -> None:
    """Undeclare Zenoh entities at shutdown, tolerating one still in use by a callback thread.

    zenoh-python refuses (``RuntimeError: Already borrowed``) to undeclare an entity while
    another thread is inside it (a publisher's ``put`` from a callback); the entity is retried
    for up to 0.5 s, then left to ``session.close()``, which undeclares everything anyway.
    """
    for entity in entities:
        for _ in range(50):
            try:
                entity.undeclare()
                break
            except RuntimeError as exc:  # pyo3's borrow check, or zenoh's own error
                last = exc
                time.sleep(0.01)
        else:
            log.warning("left %s to the session's close: %s", type(entity).__name__, last)


# Zenoh's shared-memory transport, off in every session of the stack (its nodes, router and
# floor): its lazily made pool (16 MiB, mlocked on the first message above 3 kB) stalled both
# ends of the control loop for 16 ms at the start of motion (docs/performance.md), and the link
# it stands for is a network between two hosts, not a memory segment
SHARED_MEMORY = False


_RUST_PATH = re.compile(r"\s*\bat /\S+\.rs:\d+\.?")


def zenoh_error(exc: BaseException) -> str:
    """A Zenoh error for people: its first line, without Rust source paths, with a hint."""
    text = _RUST_PATH.sub("", str(exc)).strip()
    line = text.splitlines()[0].strip() if text else type(exc).__name__
    if "Address already in use" in line:
        line += " (another run or router uses that port: choose one with --listen)"
    return line


def zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    """Build and validate the Zenoh configuration of ``args``; raises :class:`NodeError`."""
    if args.config is not None:
        if not args.config.is_file():
            raise NodeError(f"--config {args.config}: no such file")
        try:
            config = zenoh.Config.from_file(str(args.config))
        except (zenoh.ZError, ValueError) as exc:
            raise NodeError(f"--config {args.config}: {zenoh_error(exc)}") from None
    else:
        config = zenoh.Config()
        # stay on the endpoints given: no multicast scouting on the network
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("transport/shared_memory/enabled", json.dumps(SHARED_MEMORY))
    for name in ("rt_priority", "io_priority"):
        if not 0 <= getattr(args, name) <= 99:
            flag = "--" + name.replace("_", "-")
            raise NodeError(f"{flag}: must be in [0, 99], got {getattr(args, name)}")
    if args.mode is not None:
        if args.mode not in MODES:
            raise NodeError(f"--mode: got {args.mode!r}, allowed: {list(MODES)}")
        config.insert_json5("mode", json.dumps(args.mode))
    for flag, endpoints in (("--connect", args.connect), ("--listen", args.listen)):
        for endpoint in endpoints:
            if not valid_endpoint(endpoint):
                raise NodeError(
                    f"{flag} {endpoint!r}: not a zenoh endpoint (e.g. tcp/127.0.0.1:7447)"
                )
    if args.connect:
        config.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.listen:
        config.insert_json5("listen/endpoints", json.dumps(args.listen))
    return config


def answer_query(query: zenoh.Query, handler: Callable[[bytes], dict[str, Any]]) -> None:
    """Answer ``query`` with ``handler(payload)`` as JSON; a malformed query gets an error.

    Every query gets exactly one answer: an exception in the handler (a wrong JSON type, a
    deep nesting...) is an ``{"ok": false, "error": ...}`` reply, never a silent callback.
    """
    try:
        answer = handler(query.payload.to_bytes() if query.payload else b"")
    except Exception as exc:  # noqa: BLE001 - a bad request must not kill the callback
        answer = {"ok": False, "error": f"bad request ({type(exc).__name__})"}
    try:
        query.reply(query.key_expr, wire.encode_json(answer))
    except zenoh.ZError as exc:
        log.warning("could not answer a query on %s: %s", query.key_expr, exc)


RECORD_CHUNK = 1000  # payloads per answer to a record query


def record_answer(
    records: dict[str, list[bytes]], request: dict, chunk: int = RECORD_CHUNK
) -> dict[str, Any]:
    """A chunk of a node's own record: ``{"what": name, "from": index}`` → base64 payloads.

    ``records`` maps each name a node keeps (``commands``, ``states``, ``references``,
    ``telemetry``) to its payloads, in the order they were kept.
    """
    import base64

    what = request.get("what", next(iter(records)))
    if what not in records:
        return {"ok": False, "error": f"record: 'what' must be one of {sorted(records)}"}
    start = request.get("from", 0)
    if not isinstance(start, int) or isinstance(start, bool) or start < 0:
        return {"ok": False, "error": "record: 'from' must be an index >= 0"}
    items = records[what]
    part = items[start : start + chunk]
    return {
        "ok": True,
        "what": what,
        "from": start,
        "total": len(items),
        "size": len(part[0]) if part else 0,
        "payloads": base64.b64encode(b"".join(part)).decode(),
    }


def open_session(config: zenoh.Config, io_priority: int = 0) -> zenoh.Session:
    """Open a Zenoh session; a failure is a :class:`NodeError`.

    Zenoh's own log goes to stderr (the node's log file) at the level of ``RUST_LOG``, if set.
    Returns once connected to every endpoint of the config (:func:`wait_connected`).

    With ``io_priority`` (``--io-priority``) Zenoh's threads, created by the open, run under
    SCHED_FIFO with that priority, and the calling thread goes back to its own class (the
    normal one, or ``--rt-priority``'s): on a CPU shared with a busy compute thread, Zenoh
    then writes a reply out (and reads a state in) at once instead of when the compute thread
    next sleeps. On the sync link's
    SAS, without it a reply waited up to the rest of the next cycle in the SAS's own process
    (1.6 ms; 14 % of the ticks missed their deadline, 1.5 % with it: measured, issue 25).
    """
    if os.environ.get("RUST_LOG"):
        os.environ["RUST_LOG"] = quiet_secrets(os.environ["RUST_LOG"])
    zenoh.try_init_log_from_env()
    own = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    raised = io_priority > 0 and realtime_priority(io_priority)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise NodeError(f"cannot open zenoh session: {zenoh_error(exc)}") from None
    finally:
        if raised:  # Linux: the calling thread only; Zenoh's keep what they inherited
            os.sched_setscheduler(0, own[0], os.sched_param(own[1]))
            log.info(
                "Zenoh's threads under SCHED_FIFO %d, this thread back to its own (priority %d)",
                io_priority,
                own[1],
            )
    wait_connected(session, config)
    return session


SECRET_LOG_TARGET = "zenoh::api::session"  # logs the whole config, passwords included, at debug


def quiet_secrets(rust_log: str) -> str:
    """``RUST_LOG`` with Zenoh's config dump kept out: its target capped at ``info``.

    At ``debug`` and below Zenoh logs the session's whole configuration, the user/password
    credentials with it (measured: the only log line of a ``trace`` run that carries one).
    Any directive of the user's for that target (or below it) is replaced.
    """
    kept = [
        d
        for d in rust_log.split(",")
        if d.strip() and not d.strip().split("=")[0].startswith(SECRET_LOG_TARGET)
    ]
    return ",".join([*kept, f"{SECRET_LOG_TARGET}=info"])


def wait_connected(session: zenoh.Session, config: zenoh.Config, timeout: float = 10.0) -> bool:
    """Wait until the session has a transport per endpoint of ``connect/endpoints``.

    A peer's links to endpoints that were not up at start are retried in the background, and
    traffic to a peer reached only through such a link does not flow until it is up: a node
    declares itself alive only once connected. Returns False (and logs) after ``timeout`` [s].
    """
    try:
        endpoints = json.loads(config.get_json("connect/endpoints"))
    except (zenoh.ZError, ValueError, TypeError):
        return True
    wanted = len(endpoints) if isinstance(endpoints, list) else 0
    deadline = time.monotonic() + timeout
    while True:
        connected = {str(t.zid) for t in session.info.transports()}
        if len(connected) >= wanted:
            return True
        if time.monotonic() >= deadline:
            log.warning(
                "connected to %d of the %d endpoints %s after %.0f s; going on",
                len(connected),
                wanted,
                endpoints,
                timeout,
            )
            return False
        time.sleep(0.05)


def close_session(session: zenoh.Session, timeout: float = 1.0) -> None:
    """Close ``session``, waiting at most ``timeout`` [s].

    A frozen peer can hold Zenoh's close for 10 s; whatever is left is torn down when the
    process exits.
    """

    def close() -> None:
        try:
            session.close()
        except zenoh.ZError as exc:
            log.warning("zenoh session close: %s", str(exc).splitlines()[0])

    closer = threading.Thread(target=close, name="zenoh-close", daemon=True)
    closer.start()
    closer.join(timeout)
    if closer.is_alive():
        log.warning("zenoh session close still waiting after %.1f s; exiting anyway", timeout)
