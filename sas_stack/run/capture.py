"""What the launcher hears on the bus: the streams, the latest state, alarms, liveliness.

The launcher's own subscribers (:class:`Capture`) keep raw payloads for the trace and the
summary; ``measured.csv`` is written from the states it captured (:func:`write_measured`).
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from sas_base import wire
from sas_base.alarm_sources import ALARM_SOURCES, FORGED, forged_reason, publisher

_STATUS = struct.Struct("<I")  # the status field of a STATE body


CAPTURE_CHANNEL = 1 << 20  # samples per stream buffered between two drains


DRAIN_PERIOD = 0.02  # [s]


MAX_MEASURED = 10_000_000  # measured states kept for the tracking error (far beyond any run)


ALARMS_KEPT_PER_KIND = 100  # the summary keeps the first ones of each kind, and counts all


ALARMS_KEPT = 5_000  # alarms the summary keeps in all (each at most ALARM_BYTES_KEPT)


MAX_ALARM_KINDS = 256  # distinct kinds counted; any further unknown one counts as OTHER_KINDS


OTHER_KINDS = "(other kinds)"


ALWAYS_NAMED = (FORGED, "rejected_payload", "monitor_lost")  # with ALARM_SOURCES' kinds


ALARM_BYTES_KEPT = 4096  # [bytes of JSON] an alarm larger than this is kept in short


def _bounded_alarm(alarm: dict[str, Any]) -> dict[str, Any]:
    """``alarm`` as the summary keeps it: whole if small, else its node, kind, tick, message."""
    if len(json.dumps(alarm, default=str)) <= ALARM_BYTES_KEPT:
        return alarm
    short = {k: alarm.get(k) for k in ("node", "kind", "tick") if k in alarm}
    return {**short, "message": str(alarm.get("message", ""))[:500], "truncated": True}


@dataclass(frozen=True)
class _Seen:
    """A decoded state and the payload it came from."""

    state: wire.RobotState
    raw: bytes


class Capture:
    """The launcher's own subscribers: everything it needs for the trace and the summary.

    The four 500 Hz streams (references, commands, telemetry, states) go into FIFO channels
    that a thread of the launcher drains every :data:`DRAIN_PERIOD`, storing raw payloads;
    nothing is decoded per sample (the summary decodes at the end), and no Python runs in
    Zenoh's callbacks for them. Alarms and liveliness (rare) keep their callbacks.
    """

    def __init__(self, session: zenoh.Session, keys: wire.Keys, bus: bool = False) -> None:
        self.bus = bus
        self.references: dict[int, bytes] = {}
        self.commands: dict[int, bytes] = {}
        self.telemetry: dict[int, bytes] = {}
        self._state_payload: bytes | None = None
        self._state: wire.RobotState | None = None
        self.measured_payloads: dict[int, bytes] = {}  # tick → STATE payload, as published
        self.alarms: list[dict[str, Any]] = []
        self.alarm_counts: Counter[str] = Counter()
        self.alive: set[str] = set()
        self.lost: set[str] = set()
        self.progress = threading.Event()
        self.changed = threading.Event()
        self._closed = threading.Event()
        self.reference_duplicates = 0
        self.reference_out_of_order = 0
        self._reference_max = -1
        self.reference_first_ns: int | None = None
        self.reference_last_ns: int | None = None
        self.alive_events: list[tuple[int, str, bool]] = []  # (monotonic ns, node, alive)
        self.robot_end_ns: int | None = None  # when the robot was first seen finished/stopped

        def channel(key: str):
            return session.declare_subscriber(key, zenoh.handlers.FifoChannel(CAPTURE_CHANNEL))

        # without ``bus`` only the first reference (the start pose) and the latest state are
        # taken from the bus; the records come from the nodes at the end (fetch_records)
        self._reference_sub = channel(keys.reference)
        self._streams = [(self._reference_sub, self.references)]
        if bus:
            self._streams += [
                (channel(keys.command), self.commands),
                (channel(keys.telemetry), self.telemetry),
            ]
        # without ``bus`` the latest state comes from robot_sim's bundles (about 20 a second;
        # a change of status at once): the router then carries no per-tick state at all
        self._state_sub = (
            channel(keys.state)
            if bus
            else session.declare_subscriber(keys.state_bundle, zenoh.handlers.RingChannel(4))
        )
        self.subs = [
            *(sub for sub, _ in self._streams),
            self._state_sub,
            session.declare_subscriber(keys.alarm_all, self._on_alarm),
            session.liveliness().declare_subscriber(keys.alive_all, self._on_alive, history=True),
        ]
        self._thread = threading.Thread(target=self._drain_loop, name="capture", daemon=True)
        self._thread.start()

    @property
    def state(self) -> wire.RobotState | None:
        """The latest robot state seen (decoded on demand)."""
        payload = self._state_payload
        if payload is not None and (self._state is None or self._state.raw is not payload):
            decoded = wire.decode_state(payload)
            if not isinstance(decoded, wire.Rejection):
                self._state = _Seen(decoded, payload)
        return None if self._state is None else self._state.state

    @property
    def measured(self) -> dict[int, np.ndarray]:
        """Tick → measured q [rad], from the states published while the robot moved."""
        out = {}
        for tick, payload in list(self.measured_payloads.items()):
            decoded = wire.decode_state(payload)
            if not isinstance(decoded, wire.Rejection):
                out[tick] = decoded.q
        return out

    def _reference_order(self, tick: int) -> None:
        """Count duplicate and out-of-order references (for ``check-planner``)."""
        if tick in self.references:
            self.reference_duplicates += 1
        elif tick < self._reference_max:
            self.reference_out_of_order += 1
        self._reference_max = max(self._reference_max, tick)
        if self.reference_first_ns is None:
            self.reference_first_ns = time.monotonic_ns()
        self.reference_last_ns = time.monotonic_ns()

    def _drain_loop(self) -> None:
        while not self._closed.wait(DRAIN_PERIOD):
            self.drain()

    def drain(self) -> None:
        """Move everything waiting in the channels into the tables (raw payloads)."""
        moved = False
        for sub, table in self._streams:
            while (sample := sub.try_recv()) is not None:
                payload = sample.payload.to_bytes()
                if len(payload) >= wire.HEADER.size:
                    tick = wire.HEADER.unpack_from(payload)[3]
                    if table is self.references:
                        self._reference_order(tick)
                    table.setdefault(tick, payload)
                    moved = True  # first one wins; the decoders check the rest
        if not self.bus and 0 in self.references and self._reference_sub is not None:
            self._streams = [x for x in self._streams if x[0] is not self._reference_sub]
            self._reference_sub.undeclare()  # the start pose is known: the rest is recorded
            self.subs.remove(self._reference_sub)
            self._reference_sub = None
        latest = None
        while (sample := self._state_sub.try_recv()) is not None:
            payload = sample.payload.to_bytes()
            if not self.bus:  # a bundle: its newest state
                states = wire.split_bundle(payload, wire.STATE_BUNDLE_KINDS)[0].get(
                    wire.MessageType.STATE
                )
                latest = states[-1] if states else latest
                continue
            if len(payload) >= wire.HEADER.size:
                latest = payload
                status = (
                    _STATUS.unpack_from(payload, wire.HEADER.size)[0] if len(payload) > 24 else 0
                )
                idle = status == wire.RobotStatus.IDLE
                if self.bus and not idle and len(self.measured_payloads) < MAX_MEASURED:
                    self.measured_payloads.setdefault(wire.HEADER.unpack_from(payload)[3], payload)
        if latest is not None:
            self._state_payload = latest
            status = _STATUS.unpack_from(latest, wire.HEADER.size)[0] if len(latest) > 24 else 0
            done = (wire.RobotStatus.FINISHED, wire.RobotStatus.STOPPED)
            if status in done and self.robot_end_ns is None:
                self.robot_end_ns = time.monotonic_ns()
            moved = True
            self.changed.set()
        if moved:
            self.progress.set()

    def _on_alarm(self, sample: zenoh.Sample) -> None:
        alarm = wire.decode_json(sample.payload.to_bytes())
        if isinstance(alarm, wire.Rejection):
            return
        source = publisher(sample.key_expr)
        forged = forged_reason(alarm, source)
        kind = str(alarm.get("kind", ""))[:64]
        if forged is not None:  # counted as what it is: never as the kind it claims
            alarm = {
                "node": source,
                "kind": FORGED,
                "message": forged,
                "claimed": {k: str(alarm.get(k, ""))[:64] for k in ("kind", "node")},
            }
            kind = FORGED
        else:
            alarm = {**alarm, "node": source}
        suppressed = alarm.get("suppressed", 0)  # counted by the node, not sent (rate limit)
        valid = isinstance(suppressed, int) and not isinstance(suppressed, bool)
        known = kind in ALARM_SOURCES or kind in ALWAYS_NAMED
        if (
            not known
            and kind not in self.alarm_counts
            and len(self.alarm_counts) >= MAX_ALARM_KINDS
        ):
            kind = OTHER_KINDS  # a flood of made-up kinds cannot grow the counts either
        self.alarm_counts[kind] += 1 + (suppressed if valid and 0 <= suppressed < 2**40 else 0)
        kept = self.alarm_counts[kind] <= ALARMS_KEPT_PER_KIND and len(self.alarms) < ALARMS_KEPT
        if kept:  # a flood cannot grow the summary
            self.alarms.append(_bounded_alarm(alarm))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        self.alive_events.append((time.monotonic_ns(), name, sample.kind == zenoh.SampleKind.PUT))
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(name)
        else:
            self.alive.discard(name)
            self.lost.add(name)
        self.changed.set()

    def close(self) -> None:
        """Stop draining; undeclare the subscribers."""
        self._closed.set()
        self._thread.join(timeout=1.0)
        for sub in self.subs:
            sub.undeclare()


def query(session: zenoh.Session, key: str, payload: bytes, timeout: float = 5.0) -> dict | None:
    """One JSON reply to a query on ``key``, or None."""
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            answer = wire.decode_json(reply.ok.payload.to_bytes())
            return None if isinstance(answer, wire.Rejection) else answer
    return None


MEASURED_COLUMNS = [
    "tick",
    "t",
    "status",
    *(f"{c}{j}" for c in ("q", "qd") for j in range(1, 7)),
]


def write_measured(cap: Capture, path: Path) -> None:
    """The joints the emulator measured, one row per STATE it published while the robot moved.

    Columns: tick, t [s], status (docs/wire.md), q1-q6 [rad], qd1-qd6 [rad/s] (the emulator's
    own, not the commands': those are trace.csv's). No file when no state was captured.
    """
    rows = []
    for tick in sorted(cap.measured_payloads):
        state = wire.decode_state(cap.measured_payloads[tick])
        if isinstance(state, wire.Rejection) or state.status not in (
            wire.RobotStatus.RUNNING,
            wire.RobotStatus.STOPPED,
            wire.RobotStatus.FINISHED,
        ):
            continue
        rows.append([tick, state.t, int(state.status), *state.q.tolist(), *state.qd.tolist()])
    if not rows:
        return
    with open(path, "w", encoding="utf-8") as out:
        out.write(",".join(MEASURED_COLUMNS) + "\n")
        for row in rows:
            out.write(",".join(repr(v) for v in row) + "\n")
