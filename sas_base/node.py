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
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

import zenoh

from sas_base import wire
from sas_base.errors import SasBaseError

EXIT_OK, EXIT_BAD_INPUT, EXIT_VIOLATION, EXIT_STACK_FAILURE = 0, 2, 3, 4
MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(
    r"^(?:(?:tcp|udp|tls|quic|ws)/(?:\[[0-9a-fA-F:.]+\]|[^\s:/\[\]]+):(?P<port>\d{1,5})"
    r"|unixsock-stream/\S+)$"
)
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


LAUNCHER = "launcher"  # the liveliness token of ``sas-stack run``: <prefix>/alive/launcher
SUPERVISION_GRACE = 10.0  # [s]: how long a supervised node waits for the launcher's token
CONFIRM_DELAY = 0.1  # [s]: after a DELETE of the launcher's token, before asking for it
CONFIRM_TIMEOUT = 1.0  # [s]: how long the launcher has to answer for its token
_PR_SET_PDEATHSIG = 1


CONTROL_SWITCH_INTERVAL = 5e-4  # [s]: GIL hand-over of a control-path process (Python: 5 ms)


def control_path_threads() -> None:
    """Let a Zenoh callback thread take the GIL within 0.5 ms instead of Python's 5 ms.

    The control path's callbacks (a state, a command) must not wait a whole switch interval
    behind the node's own compute thread.
    """
    sys.setswitchinterval(CONTROL_SWITCH_INTERVAL)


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


class AlarmPublisher:
    """A node's alarms on ``<prefix>/alarm/<node>``: logged, counted, rate-limited per kind.

    The first ``burst`` alarms of a kind go out at once; after that at most one per
    ``interval`` seconds per kind, carrying ``"suppressed"``: how many of that kind were
    counted but not sent since the last one. A flood of bad payloads therefore costs the bus a
    few messages a second, and :attr:`counts` still says how many there were.

    Args:
        session: Zenoh session.
        key: The alarm key of the node.
        node_name: Put in every alarm's ``node`` field.
        logger: Where each sent alarm is logged (warning).
        burst: Alarms of a kind sent before rate limiting starts.
        interval: Minimum time between two alarms of a kind after the burst [s].
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        node_name: str,
        logger: logging.Logger,
        burst: int = 20,
        interval: float = 1.0,
    ) -> None:
        self._pub = session.declare_publisher(key)
        self._node, self._log, self._burst, self._interval = node_name, logger, burst, interval
        self.counts: dict[str, int] = {}  # every alarm raised, per kind (sent or not)
        self._suppressed: dict[str, int] = {}
        self._last_sent: dict[str, float] = {}
        self._lock = threading.Lock()

    def __call__(self, kind: str, message: str, tick: int = -1, **extra: Any) -> None:
        """Raise an alarm of ``kind`` at ``tick`` (sent now, or counted and summarised later)."""
        now = time.monotonic()
        with self._lock:
            count = self.counts[kind] = self.counts.get(kind, 0) + 1
            if count > self._burst and now - self._last_sent.get(kind, 0.0) < self._interval:
                self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
                return
            suppressed = self._suppressed.pop(kind, 0)
            self._last_sent[kind] = now
        if suppressed:
            extra["suppressed"] = suppressed
        self._log.warning(
            "ALARM %s: %s%s", kind, message, f" (+{suppressed} not sent)" * bool(suppressed)
        )
        body = {"node": self._node, "kind": kind, "tick": tick, "message": message, **extra}
        self._pub.put(wire.encode_json(body))

    def restart_counts(self) -> None:
        """Count from zero again (a new motion); alarms held back are dropped with them."""
        with self._lock:
            self.counts.clear()
            self._suppressed.clear()
            self._last_sent.clear()

    def undeclare(self) -> None:
        """Undeclare the publisher."""
        self._pub.undeclare()


class BundlePublisher:
    """Per-tick payloads sent a bundle at a time (:func:`wire.split_bundle`) on one key.

    For the observers (monitor, launcher): one sample every :data:`wire.BUNDLE_MAX_AGE` s
    instead of one a tick costs the sender, the router and every observer a few tens of
    samples fewer a second per stream. Bulk traffic: data priority, dropped under congestion,
    so it never holds up the control path. The caller adds payloads and calls :meth:`poll`
    now and then (both are cheap); :meth:`flush` sends at once (a status change, the end).

    Args:
        session: Zenoh session.
        key: The bundle's key.
    """

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._pub = session.declare_publisher(
            key, priority=zenoh.Priority.DATA, congestion_control=zenoh.CongestionControl.DROP
        )
        self._parts: list[bytes] = []
        self._first_ns = 0
        self._lock = threading.Lock()  # the SAS adds from its compute thread and a callback

    def add(self, payload: bytes) -> None:
        """Add one payload; the bundle goes out when it is full or its first one is old."""
        with self._lock:
            if not self._parts:
                self._first_ns = time.perf_counter_ns()
            self._parts.append(payload)
            full = len(self._parts) >= wire.BUNDLE_MAX_PARTS
        if full:
            self.flush()
        else:
            self.poll()

    def poll(self) -> None:
        """Send the bundle if its first payload waited :data:`wire.BUNDLE_MAX_AGE` s."""
        if self._parts and time.perf_counter_ns() - self._first_ns >= _BUNDLE_AGE_NS:
            self.flush()

    def flush(self) -> None:
        """Send what is held, if anything."""
        with self._lock:
            parts, self._parts = self._parts, []
        if parts:
            self._pub.put(b"".join(parts))

    def undeclare(self) -> None:
        """Send what is held, then undeclare the publisher."""
        self.flush()
        self._pub.undeclare()


_BUNDLE_AGE_NS = int(wire.BUNDLE_MAX_AGE * 1e9)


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


def supervise(
    args: argparse.Namespace, session: zenoh.Session, key: str, on_lost: Callable[[str], None]
) -> LauncherWatch | None:
    """A :class:`LauncherWatch` if the node runs ``--supervised``, else None."""
    return LauncherWatch(session, key, on_lost) if args.supervised else None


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


def valid_endpoint(endpoint: str) -> bool:
    """Whether ``endpoint`` is a Zenoh endpoint such as ``tcp/127.0.0.1:7447``."""
    match = _ENDPOINT.match(endpoint)
    return bool(match) and (match["port"] is None or int(match["port"]) <= 65535)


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


def pin_cpus(cpus: set[int] | None) -> None:
    """Run this process (and the threads it creates later) on ``cpus`` only (Linux).

    Call it before opening the Zenoh session, so its threads inherit the affinity.
    """
    if cpus is None or not hasattr(os, "sched_setaffinity"):
        return
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        raise NodeError(f"--cpus {sorted(cpus)}: not allowed here ({exc.strerror})") from None
    log.info("running on CPUs %s", sorted(cpus))


def freeze_heap() -> None:
    """Move every object allocated so far out of the garbage collector's reach.

    Called once a node has loaded its models and warmed up: the start-up heap (pinocchio,
    PyBullet, numpy, zenoh) is then never traversed again, so collections during the motion
    stay short instead of pausing the 2 ms loop for milliseconds.
    """
    gc.collect()
    gc.freeze()


def pause_collector() -> None:
    """Collect now, then keep Python's cyclic garbage collector off (a motion starts).

    A collection holds the GIL for as long as it takes; in the sync link's SAS a state that came
    meanwhile waited for it (15 ms spikes, once every two seconds or so, measured). Objects
    without cycles are still freed at once by reference counting; :func:`resume_collector`
    says how many the collector would have had to find.
    """
    gc.collect()
    gc.disable()


def resume_collector() -> int:
    """Turn the collector back on (the motion is over); the unreachable objects it found."""
    found = gc.collect()
    gc.enable()
    return found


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
