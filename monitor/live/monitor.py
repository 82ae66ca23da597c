"""The monitor node: its subscriptions and worker loop (it only listens).

The four 500 Hz streams (states, commands, telemetry, references) go into Zenoh ring channels
(bounded, the oldest dropped, no Python in Zenoh's threads) that a worker drains every 0.1 s;
it decodes them in batches (:mod:`monitor.recording.columns`), updates the alarms and logs to
Rerun. If it falls behind, a channel drops its oldest samples and the monitor says so:
visualization is dropped, never control.
"""

from __future__ import annotations

import collections
import logging
import time

import numpy as np
import zenoh

from monitor.live.terminal import Terminal
from monitor.recording.alarms import Alarm, AlarmTracker
from monitor.recording.columns import decode_batch
from monitor.recording.executed import ExecutedCommands
from monitor.recording.recorder import MonitorRecorder
from sas_base import node, wire
from sas_base.alarm_sources import publisher
from sas_base.wire import MessageType, RobotStatus

log = logging.getLogger("monitor")
NAME = "monitor"
BUFFER = 50_000  # samples, about 12 s of all streams at 500 Hz
CHANNEL = 12_500  # samples per 500 Hz stream between two drains (25 s at 500 Hz)
BUNDLE_CHANNEL = 1_000  # bundles per bundle stream between two drains (25-50 s at 500 Hz)
END_QUIET = 0.3  # [s] of no sample on any stream that ends the drain after a stop
END_GRACE = 2.0  # [s] at most of that drain
# commands first: they only carry the SAS alarm flag of the ticks the states then report as
# executed (the commands are sent ahead of execution, and never plotted themselves)
STREAM_ORDER = ("command", "state", "telemetry", "reference")
STREAM_TYPES = {
    "state": MessageType.STATE,
    "command": MessageType.COMMAND,
    "telemetry": MessageType.TELEMETRY,
    "reference": MessageType.REFERENCE,
}
STREAM_NAMES = {  # what a bundle may carry
    MessageType.STATE: "state",
    MessageType.COMMAND: "command",
    MessageType.TELEMETRY: "telemetry",
}
FLUSH_EVERY = 5  # worker rounds of 0.1 s between sends to Rerun (alarms are never delayed)


class MonitorNode:
    """Subscribers, the worker loop, terminal output."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: wire.Keys,
        recorder: MonitorRecorder,
        tracker: AlarmTracker,
        dt: float,
        status_line: bool,
    ) -> None:
        self.session, self.keys, self.recorder, self.tracker = session, keys, recorder, tracker
        self.dt, self.status_line = dt, status_line
        self.executed = ExecutedCommands(recorder, tracker, dt)  # checked as they ran
        self._last_q = np.zeros(6)  # [rad] the robot's latest measured joints (an IK seed)
        self.terminal = Terminal(status_line)
        self.buffer: collections.deque = collections.deque(maxlen=BUFFER)
        self.dropped = 0
        self.dropped_total = 0
        self.received = 0  # samples taken from the streams, all told
        self.rejected = 0
        self.tick = 0
        self.status = "-"
        self.alarm_pub = session.declare_publisher(f"{keys.prefix}/monitor/alarm")

        self.bundle_rejections: list[str] = []
        ring = zenoh.handlers.RingChannel
        self.streams = [
            ("bundle", session.declare_subscriber(keys.state_bundle, ring(BUNDLE_CHANNEL))),
            ("bundle", session.declare_subscriber(keys.sas_bundle, ring(BUNDLE_CHANNEL))),
            ("reference", session.declare_subscriber(keys.reference, ring(CHANNEL))),
        ]
        self.subs = [
            *(sub for _, sub in self.streams),
            session.declare_subscriber(keys.alarm_all, self._on_alarm),
            session.liveliness().declare_subscriber(keys.alive_all, self._on_alive, history=True),
        ]
        self.token = session.liveliness().declare_token(keys.alive(NAME))

    def _on_alarm(self, sample: zenoh.Sample) -> None:
        """A node's alarm, with its publisher: the key it came on (``alarm_sources``)."""
        if len(self.buffer) == self.buffer.maxlen:
            self.dropped += 1
            self.dropped_total += 1
        source = publisher(sample.key_expr)
        self.buffer.append(("alarm", (sample.payload.to_bytes(), source), time.perf_counter()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        self.buffer.append(
            ("alive", (name, sample.kind == zenoh.SampleKind.PUT), time.perf_counter())
        )

    def raise_alarm(self, alarm: Alarm) -> None:
        """Terminal (red line), Rerun text log and the alarm key."""
        self.terminal.alarm(alarm)
        self.recorder.show_alarm(alarm)
        self.alarm_pub.put(wire.encode_json(alarm.as_dict()))

    def _drain(self) -> None:
        """Move the streams' channels into the buffer (arrival time: now, at 0.1 s)."""
        now = time.perf_counter()
        for kind, sub in self.streams:
            count = 0
            while (sample := sub.try_recv()) is not None:
                count += 1
                self.received += 1
                if kind == "bundle":
                    self._unbundle(sample.payload.to_bytes(), now)
                else:
                    self.buffer.append((kind, sample.payload.to_bytes(), now))
            if count >= (BUNDLE_CHANNEL if kind == "bundle" else CHANNEL):  # the ring was full
                self.dropped += 1
                self.dropped_total += 1

    def _unbundle(self, payload: bytes, received: float) -> None:
        """A bundle's payloads into the buffer, as if each had come alone."""
        parts, rejected = wire.split_bundle(payload, STREAM_NAMES)
        self.bundle_rejections += rejected
        for mtype, payloads in parts.items():
            self.buffer.extend((STREAM_NAMES[mtype], p, received) for p in payloads)

    def process(self, flush: bool = True) -> None:
        """Decode everything buffered (alarms at once); send to Rerun if ``flush``."""
        self._drain()
        dropped, self.dropped = self.dropped, 0
        if dropped:
            self.raise_alarm(self.tracker.on_behind(dropped, self.tick))
        rejected, self.bundle_rejections = self.bundle_rejections, []
        for reason in rejected:
            self.rejected += 1
            for alarm in self.tracker.on_rejected(reason, self.tick):
                self.raise_alarm(alarm)
        streams: dict[str, list[bytes]] = {kind: [] for kind in STREAM_ORDER}
        others = []
        while self.buffer:
            item = self.buffer.popleft()
            if item[0] in streams:
                streams[item[0]].append(item[1])
            else:
                others.append(item)
        # the four streams a batch each (states first: the tick the other alarms are dated
        # with), then the node alarms and liveliness changes in their order of arrival
        for kind in STREAM_ORDER:
            if streams[kind]:
                self._handle_batch(kind, streams[kind])
        for item in others:
            self._handle_one(*item)
        if flush:
            self.recorder.flush()

    def _handle_one(self, kind, payload, received) -> None:
        try:
            alarms = self._handle(kind, payload, received)
        except Exception as exc:  # noqa: BLE001 - passive: no payload may take it down
            self.rejected += 1
            reason = f"{kind}: could not be handled ({type(exc).__name__})"
            alarms = self.tracker.on_rejected(reason, self.tick)
        for alarm in alarms:
            self.raise_alarm(alarm)

    def _handle_batch(self, kind: str, payloads: list[bytes]) -> None:
        """One stream's payloads at once, each as :meth:`_handle` would.

        Decoded by columns (:mod:`monitor.recording.columns`).

        Should anything fail here, the batch is handled again one payload at a time.
        """
        recorder, tracker = self.recorder, self.tracker
        try:
            batch = decode_batch(STREAM_TYPES[kind], payloads)
            rows = batch.rows
            alarms = []
            for reason in batch.rejected:
                self.rejected += 1
                alarms += tracker.on_rejected(reason, self.tick)
            if len(rows):
                ticks, values = rows["tick"], rows["v"]
                if kind == "state":
                    self.tick = int(ticks[-1])
                    self.status = RobotStatus(int(rows["status"][-1])).name
                    recorder.add_joint_rows(ticks, values[:, 0:6])
                    self._last_q = values[-1, 0:6].copy()
                    alarms += self.executed.on_states(ticks, rows["status"], values[:, 12:18])
                elif kind == "command":
                    flagged = (rows["flags"] & wire.FLAG_SAS_ALARM) != 0
                    self.executed.keep_flags(ticks, flagged)
                elif kind == "telemetry":  # on the wire Φ̂ comes first (docs/wire.md)
                    recorder.add_telemetry_columns(
                        ticks,
                        *(values[:, 3 * i : 3 * i + 3] for i in (1, 0, 2, 3)),  # Φ, Φ̂, Φ̇, Φ̈
                        values[:, 12:24],
                        *(rows[f] for f in ("sd", "sas", "case", "iterations", "compute_ns")),
                        values[:, 27],  # ṡ
                        rows["t"] - values[:, 26],  # time lost: t - s [s]
                    )
                    recorder.note_q5(ticks, values[:, 24], self._last_q)  # the singular point
                else:
                    recorder.add_references(ticks, values[:, 0:3])
                    recorder.note_nominal(ticks, values[:, 0:3], values[:, 9:18])
        except Exception:  # noqa: BLE001 - passive: fall back to the one-by-one path
            log.exception("monitor: the %s batch failed; handled one by one", kind)
            for payload in payloads:
                self._handle_one(kind, payload, 0.0)
            return
        for alarm in alarms:
            self.raise_alarm(alarm)

    def _handle(self, kind, payload, received) -> list[Alarm]:
        if kind == "alive":
            name, alive = payload
            return self.tracker.on_liveliness(name, alive, self.tick)
        source = None
        if kind == "alarm":
            payload, source = payload
        decoder = {
            "state": wire.decode_state,
            "command": wire.decode_command,
            "telemetry": wire.decode_telemetry,
            "reference": wire.decode_reference,
            "alarm": wire.decode_json,
        }[kind]
        message = decoder(payload)
        if isinstance(message, wire.Rejection):
            self.rejected += 1
            return self.tracker.on_rejected(message.reason, self.tick)
        if kind == "state":
            self.tick, self.status = message.tick, message.status.name
            self.recorder.add_joints(message.tick, message.q)
            self._last_q = np.array(message.q, dtype=float)
            return self.executed.on_states(
                np.array([message.tick]),
                np.array([int(message.status)]),
                message.q_command[None, :],
            )
        if kind == "command":
            self.executed.keep_flags(np.array([message.command.tick]), np.array([message.alarm]))
            return []
        if kind == "telemetry":
            self.recorder.add_telemetry(message)
            q5 = np.array([message.q5_nominal])
            self.recorder.note_q5(np.array([message.tick]), q5, self._last_q)
            return []
        if kind == "reference":
            self.recorder.add_reference(message.reference)
            return []
        return self.tracker.on_node_alarm(message, source)

    def print_held_warnings(self, force: bool = False) -> None:
        """One line for the warnings not printed since the last such line (at most every 30 s)."""
        self.terminal.print_held_warnings(force)

    def print_status(self) -> None:
        """The live status line."""
        tracker = self.tracker
        worst = (tracker.worst_joint, tracker.worst_fraction)
        self.terminal.print_status(self.tick, self.status, *worst)

    def run(self, stop: node.StopFlag) -> None:
        """Work until stopped, then flush everything."""
        rounds = 0
        while not stop.wait(0.1):
            rounds += 1
            self.process(flush=rounds % FLUSH_EVERY == 0)
            self.print_status()
            self.print_held_warnings()
        # the last samples in flight: drain until the streams have been quiet for
        # END_QUIET s (at most END_GRACE s), not a fixed pause, which a loaded machine outlasts
        deadline = time.monotonic() + END_GRACE
        quiet_since = time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.05)
            before = self.received
            self._drain()
            if self.received != before:
                quiet_since = time.monotonic()
            elif time.monotonic() - quiet_since >= END_QUIET:
                break
        self.process()
        self.print_held_warnings(force=True)

    def close(self) -> None:
        """Undeclare everything."""
        node.undeclare_all([self.token, *self.subs, self.alarm_pub])
