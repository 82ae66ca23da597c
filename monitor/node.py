"""``sas-monitor``: live Rerun view of the stack and violation alarms.

It only listens: the four 500 Hz streams (states, commands, telemetry, references) go into
Zenoh ring channels (bounded, the oldest dropped, no Python in Zenoh's threads) that a worker
drains every 0.1 s; it decodes them, updates the alarms and logs to Rerun in batches (every
tick is recorded). States, commands and telemetry come in the nodes' bundles
(``robot/state_bundle``, ``sas/bundle``: the same payloads, about 25 ticks a sample), so the
monitor costs the control path's nodes and the router no per-tick sample. If it falls
behind, a channel drops its oldest samples and the monitor says so: visualization is
dropped, never control. It never publishes to the robot; its alarms are re-published on
``<prefix>/monitor/alarm`` (JSON) for other consumers.
"""

from __future__ import annotations

import collections
import logging
import os
import socket
import sys
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np
import rerun as rr
import zenoh

from monitor.recording.alarms import Alarm, AlarmTracker
from monitor.recording.columns import decode_batch
from monitor.recording.recorder import MonitorRecorder, RobotVisual
from sas_base import node, wire
from sas_base.alarm_sources import publisher
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.wire import MessageType, RobotStatus

log = logging.getLogger("monitor")
NAME = "monitor"
ANSI = {"red": "\033[31m", "yellow": "\033[33m", "reset": "\033[0m"}


def terminal_colours(stream=None) -> dict[str, str]:
    """ANSI colours for a terminal, empty strings for a pipe or a file.

    Colours if ``stream`` (stdout by default) is a terminal and ``NO_COLOR`` is not set, or if
    ``FORCE_COLOR`` is set; a log file then gets plain text.
    """
    stream = sys.stdout if stream is None else stream
    if os.environ.get("FORCE_COLOR"):
        return dict(ANSI)
    tty = hasattr(stream, "isatty") and stream.isatty()
    return dict(ANSI) if tty and not os.environ.get("NO_COLOR") else dict.fromkeys(ANSI, "")


BUFFER = 50_000  # samples, about 12 s of all streams at 500 Hz
CHANNEL = 12_500  # samples per 500 Hz stream between two drains (25 s at 500 Hz)
BUNDLE_CHANNEL = 1_000  # bundles per bundle stream between two drains (25-50 s at 500 Hz)
END_QUIET = 0.3  # [s] of no sample on any stream that ends the drain after a stop
END_GRACE = 2.0  # [s] at most of that drain
# commands first: they only carry the SAS alarm flag of the ticks the states then report as
# executed (the commands are sent ahead of execution, and never plotted themselves)
STREAM_ORDER = ("command", "state", "telemetry", "reference")
MAX_FLAGS = 100_000  # SAS alarm flags of commands not yet executed, kept at most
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
# the terminal shows every error, but only the first warnings of a kind; the later ones are
# summed up in one line at most every WARNINGS_SUMMARY_EVERY s (each is still in the recording
# and on <prefix>/monitor/alarm). A 10-minute bench printed 500 identical-looking lines
WARNINGS_PRINTED = 5
WARNINGS_SUMMARY_EVERY = 30.0  # [s]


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
        self._sas_flags: dict[int, bool] = {}  # tick → SAS alarm flag of the command sent
        self._executed_tail: list[tuple[int, np.ndarray]] = []  # the last executed commands
        self._ended = False  # the robot reported STOPPED or FINISHED in this motion
        self._last_q = np.zeros(6)  # [rad] the robot's latest measured joints (an IK seed)
        self.colours = terminal_colours()
        self._cr = "\r" if self.colours["reset"] else ""  # over the status line, on a terminal
        self.buffer: collections.deque = collections.deque(maxlen=BUFFER)
        self.dropped = 0
        self.dropped_total = 0
        self.received = 0  # samples taken from the streams, all told
        self.rejected = 0
        self.tick = 0
        self.status = "-"
        self._last_status = 0.0
        self._warnings_printed: collections.Counter[str] = collections.Counter()
        self._warnings_held: collections.Counter[str] = collections.Counter()
        self._last_summary = time.monotonic()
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

    # ------------------------------------------------------------------ worker
    def raise_alarm(self, alarm: Alarm) -> None:
        """Terminal (red line), Rerun text log and the alarm key."""
        colours = self.colours
        color = colours["yellow"] if alarm.severity == "warning" else colours["red"]
        warning = alarm.severity == "warning"
        if warning and self._warnings_printed[alarm.kind] >= WARNINGS_PRINTED:
            self._warnings_held[alarm.kind] += 1
        else:
            self._warnings_printed[alarm.kind] += warning
            line = f"{alarm.severity.upper()} {alarm.kind}: {alarm.message}"
            if warning and self._warnings_printed[alarm.kind] == WARNINGS_PRINTED:
                line += f" (later ones: a count every {WARNINGS_SUMMARY_EVERY:.0f} s)"
            print(f"{self._cr}{color}{line}{colours['reset']}", flush=True)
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
                    alarms += self._on_executed(ticks, rows["status"], values[:, 12:18])
                elif kind == "command":
                    flagged = (rows["flags"] & wire.FLAG_SAS_ALARM) != 0
                    self._keep_flags(ticks, flagged)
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

    def _keep_flags(self, ticks: np.ndarray, flagged: np.ndarray) -> None:
        """The SAS alarm flags of commands sent, until the robot reports them executed."""
        if len(self._sas_flags) < MAX_FLAGS:
            self._sas_flags.update(zip(ticks.tolist(), flagged.tolist(), strict=True))

    def _on_executed(
        self, ticks: np.ndarray, statuses: np.ndarray, q_command: np.ndarray
    ) -> list[Alarm]:
        """Plot and check what the robot executed: the backward differences of its commands.

        A STATE of tick k carries the last command robot_sim accepted, the one it executed at
        tick k − 1 (docs/wire.md, "Bodies"): q̇ and q̈ are its first and second backward
        differences, as the controller checks them. A command the controller refused never
        shows here (its ``controller_stop`` alarm says where it was); nor do the commands
        the SAS sent ahead of the robot, nor the ticks a stopped or finished robot holds (the
        first FINISHED state carries the last command executed).
        """
        tail, dt = self._executed_tail, self.dt
        out_ticks, out_qd, out_qdd = [], [], []
        for tick, status, q in zip(ticks.tolist(), statuses.tolist(), q_command, strict=True):
            if status == RobotStatus.READY:  # a new motion, from rest at the reset pose
                self._ended = False
                self.recorder.drop_held()
                rest = np.array(q, dtype=float)
                tail[:] = [(-2, rest), (-1, rest)]
                continue
            # RUNNING: the command of the tick before; the first FINISHED: the last command.
            # STOPPED: the command the controller refused was not executed, and the last one
            # it accepted came with the RUNNING state of the stop's tick
            if status == RobotStatus.FINISHED and not self._ended:
                self._ended = True
            elif status != RobotStatus.RUNNING:
                continue
            k = tick - 1
            if k < 0 or (tail and k <= tail[-1][0]):
                continue  # before the first command, or a state seen already (READY repeats)
            if tail and k != tail[-1][0] + 1:
                tail.clear()  # a state the monitor never got: the differences start again
            tail.append((k, np.array(q, dtype=float)))
            del tail[:-3]
            if len(tail) == 3:
                (_, q0), (_, q1), (_, q2) = tail
                out_ticks.append(k)
                out_qd.append((q2 - q1) / dt)
                out_qdd.append((q2 - 2.0 * q1 + q0) / (dt * dt))
        if not out_ticks:
            return []
        exec_ticks = np.array(out_ticks)
        qd, qdd = np.array(out_qd), np.array(out_qdd)
        flags = np.array([self._sas_flags.pop(t, False) for t in out_ticks])
        if self._sas_flags and min(self._sas_flags) < out_ticks[0]:
            for old in [t for t in self._sas_flags if t < out_ticks[0]]:
                del self._sas_flags[old]
        self.recorder.add_commands(exec_ticks, qd, qdd)
        self.recorder.release_executed(out_ticks[-1])
        return self.tracker.on_commands(exec_ticks, qd, qdd, flags)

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
            return self._on_executed(
                np.array([message.tick]),
                np.array([int(message.status)]),
                message.q_command[None, :],
            )
        if kind == "command":
            self._keep_flags(np.array([message.command.tick]), np.array([message.alarm]))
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
        now = time.monotonic()
        recent = now - self._last_summary < WARNINGS_SUMMARY_EVERY
        if not self._warnings_held or (recent and not force):
            return
        self._last_summary = now
        counts = ", ".join(f"{n} {kind}" for kind, n in sorted(self._warnings_held.items()))
        self._warnings_held.clear()
        c = self.colours
        print(
            f"{self._cr}{c['yellow']}WARNING more since: {counts} (in the recording){c['reset']}",
            flush=True,
        )

    def print_status(self) -> None:
        """The live status line."""
        now = time.monotonic()
        if now - self._last_status < 0.5:
            return
        self._last_status = now
        line = (
            f"tick {self.tick:6d}  {self.status:8s}  worst joint {self.tracker.worst_joint} "
            f"at {100 * self.tracker.worst_fraction:5.1f} % of its bound"
        )
        if self.status_line:
            print(f"\r{line}", end="", flush=True)
        else:
            log.info(line)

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


def has_display() -> bool:
    """Whether a native viewer can open a window here (always on macOS and Windows)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _free_port(host: str) -> int:
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def open_recording(
    out: Path | None,
    view: bool,
    serve_web: bool,
    web_host: str = "127.0.0.1",
    web_port: int | None = None,
    grpc_port: int | None = None,
) -> rr.RecordingStream:
    """A recording stream to a file, the native viewer and/or the web viewer, all at once.

    The web viewer and its gRPC relay listen on ``web_host`` (loopback by default) at the
    ports given, or at free ones; the file sink stays (the recording is complete either way).
    """
    rec = rr.RecordingStream("sas_stack")
    sinks: list = []
    if out is not None:
        sinks.append(rr.FileSink(str(out)))
    if view and not has_display():
        print(
            "--view: no display here (DISPLAY and WAYLAND_DISPLAY are unset): recording only;"
            " afterwards: sas-stack view RUN_DIR --web",
            flush=True,
        )
        view = False
    if view:
        rec.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    relay = None
    if serve_web:
        relay = rr.RelayServerSink(web_host, grpc_port or _free_port(web_host))
        sinks.append(relay)
    if sinks:
        rec.set_sinks(*sinks)
    if relay is not None:
        port = web_port or _free_port(web_host)
        rr.serve_web_viewer(
            bind_ip=web_host, web_port=port, open_browser=False, connect_to=relay.uri
        )
        url = quote(relay.uri, safe="")  # a bare '+' in a query is a space
        print(f"web viewer: http://{web_host}:{port}/?url={url}", flush=True)
    return rec


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-monitor``."""
    p = node.parser("sas-monitor", "Rerun monitor of the SAS stack (listens only)")
    node.add_zenoh_arguments(p)
    p.add_argument("--out", type=Path, default=None, help="save the recording there (.rrd)")
    p.add_argument("--view", action="store_true", help="spawn the native Rerun viewer")
    p.add_argument("--serve-web", action="store_true", help="serve the web viewer (loopback)")
    p.add_argument("--web-host", default="127.0.0.1", help="--serve-web: the address to bind")
    p.add_argument("--web-port", type=int, help="--serve-web: HTTP port (default: a free one)")
    p.add_argument("--grpc-port", type=int, help="--serve-web: the relay's port (default: free)")
    p.add_argument("--bounds", default="paper", help="bound set of config/bounds.toml")
    p.add_argument("--rate", type=float, default=500.0, help="tick rate [Hz] (default 500)")
    p.add_argument("--warn", type=float, default=0.9, help="warn at this fraction of a bound")
    args = p.parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    if args.out is None and not args.view and not args.serve_web:
        args.out = Path(f"recording-{time.strftime('%Y%m%dT%H%M%S')}.rrd")
    if args.out is not None and not args.out.parent.resolve().is_dir():
        raise node.NodeError(f"--out {args.out}: folder {args.out.parent} does not exist")
    if not 0.0 < args.warn < 1.0:
        raise node.NodeError(f"--warn: must be in (0, 1), got {args.warn}")
    node.check_rate(args.rate)
    bounds, keys = node.bounds_and_keys(args.bounds, args.prefix)
    config = node.zenoh_config(args)
    model = RobotModel(urdf_path())
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    node.pin_cpus(node.parse_cpus(args.cpus))
    # first: a bad endpoint fails before any viewer starts
    session = node.open_session(config, io_priority=args.io_priority)
    watch = node.supervise(args, session, keys.alive(node.LAUNCHER), lambda _reason: stop.set())
    for option, port in (("--web-port", args.web_port), ("--grpc-port", args.grpc_port)):
        if port is not None and not 1 <= port <= 65535:
            raise node.NodeError(f"{option}: must be in [1, 65535], got {port}")
    rec = open_recording(
        args.out, args.view, args.serve_web, args.web_host, args.web_port, args.grpc_port
    )
    recorder = MonitorRecorder(
        rec, RobotVisual(model), bounds, 1.0 / args.rate, hold_telemetry=True
    )
    tracker = AlarmTracker(bounds, model.lower, model.upper, args.warn)
    monitor = MonitorNode(session, keys, recorder, tracker, 1.0 / args.rate, sys.stdout.isatty())
    log.info("monitor up: recording to %s", args.out or "viewer")
    try:
        monitor.run(stop)
    finally:
        if watch is not None:
            watch.close()
        monitor.close()
        node.close_session(session)
        print(f"\n{tracker.table()}", flush=True)  # first: a viewer gone must not hide it
        try:
            recorder.finish()
        except RuntimeError as exc:  # a viewer that went away: the file sink is written
            log.warning("the viewer did not take the end of the recording: %s", str(exc)[:200])
        log.info(
            "payloads: %d rejected, %d dropped while behind (visualization only)",
            monitor.rejected,
            monitor.dropped_total,
        )
        if args.out is not None:
            print(f"recording: {args.out}  (open it with: rerun {args.out})", flush=True)
        log.info("monitor stopped")
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
