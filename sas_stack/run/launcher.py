"""``sas-stack run``: the whole stack as separate processes over Zenoh, with one command.

It opens an embedded Zenoh router (on 127.0.0.1 by default), starts ``sas-robot-sim``,
``sas-service`` and a planner with their logs in ``runs/<timestamp>/``, waits for their
liveliness tokens, switches the SAS on or off with a query, resets the robot to the IK of the
first reference and starts it, records every reference, command and telemetry sample, and
ends when the controller reports FINISHED or STOPPED. A process that dies or a stack that makes
no progress ends the run with a clear message and exit code 4; SIGINT/SIGTERM stop everything.
"""

from __future__ import annotations

import base64
import contextlib
import datetime
import json
import logging
import math
import os
import shutil
import struct
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import zenoh

from planner.config import default_window_ticks
from planner.csv_replay import ReplayError, load_references
from sas_base import node, wire
from sas_base.alarm_sources import ALARM_SOURCES, FORGED, forged_reason, publisher
from sas_base.checks import StopReason
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference
from sas_base.stats import percentiles_us
from sas_service.core.modes import enabled
from sas_service.core.time_scaling import PathClock, reference_at
from sas_stack.config import Scenario, load_scenario, with_sas_mode, with_time_scaling
from sas_stack.run import sessions
from sas_stack.run.access import SWITCH_KEY, Access, is_watcher, local_access, router_config
from sas_stack.run.access import ZID_BOUND_ROLES as ZID_BOUND
from sas_stack.run.keys import keyed_access
from sas_stack.run.preflight import Preflight
from sas_stack.run.simulate import (
    RunRecorder,
    count_lines,
    references_of,
    run_preflight,
    start_configurations,
)

log = logging.getLogger("sas_stack.run.launcher")
PLANNER_EXAMPLE = (
    Path(__file__).resolve().parents[2] / "planner" / "examples" / "external_planner.py"
)


def _free_port() -> int:
    """A TCP port free on 127.0.0.1 now (for robot_sim's private listener)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


_STATUS = struct.Struct("<I")  # the status field of a STATE body
# BLAS thread pools spin on their cores: under SCHED_FIFO on 2 cores they slow a node's 6x6
# linear algebra tenfold. Every node runs its math on its own thread.
SINGLE_THREADED_MATH = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
# glibc gives arrays over 128 KiB their own mmap and unmaps them when freed: the monitor's
# per-flush columns cost it 3,800-4,500 page faults a second (zeroed pages, kernel time on the
# emulator's CPU). Keeping them in the heap: 330-340 a second, the monitor 22 -> 19-20 % of a
# core (60-s benches at 500 Hz, back to back). A user's own MALLOC_* settings win
HEAP_REUSE = {
    "MALLOC_MMAP_THRESHOLD_": str(256 << 20),
    "MALLOC_TRIM_THRESHOLD_": str(512 << 20),
    "MALLOC_TOP_PAD_": str(64 << 20),
}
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


class StackFailure(Exception):
    """A process crashed, hung or never came up (exit code 4)."""


@dataclass
class StackOptions:
    """What ``sas-stack run`` was asked for."""

    scenario: str
    sas: str = "on"
    time_scaling: str | None = None  # "on", "off" or None: the configuration's
    timing: str = "lockstep"
    planner: str = "line"
    bounds: str | None = None
    trace: Path | None = None
    summary: Path | None = None
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    prefix: str = "sas"
    start_sim: bool = True
    runs_dir: Path = Path("runs")
    startup_timeout: float = 30.0
    compile_timeout: float = 120.0  # the SAS service's first start compiles its kernels
    hang_timeout: float = 15.0
    quiet: bool = False
    rt_priority: int = 20
    lockstep_timeout: float = 10.0
    monitor: bool = True
    view: bool = False
    serve_web: bool = False
    web_host: str = "127.0.0.1"  # --serve-web: the address the web viewer and relay bind
    web_port: int | None = None  # None: a free port
    grpc_port: int | None = None
    extra_env: dict[str, str] = field(default_factory=dict)
    # per role, more Zenoh ids admitted as it: sessions started on purpose with a copy of its
    # config and one of these ids (a fault injector); any other copy of a config gets nothing
    extra_zids: dict[str, list[str]] = field(default_factory=dict)
    link: str = "lead"  # the SAS service's link mode (docs/wire.md): lead or sync
    lead: int = wire.DEFAULT_LEAD  # lead link: ticks computed ahead [ticks]
    deadline_policy: str = "franka"  # robot_sim's missed-deadline policy (realtime)
    inject_stall: str | None = None  # tests: "TICK:COUNT" commands robot_sim treats as late
    planner_window: int | None = None  # the planner's window [ticks] (None: its default)
    planner_command: list[str] | None = None  # with planner "none": started with {config}
    capture_bus: bool = False  # the launcher also captures the 500 Hz streams (check-planner)
    isolate_sas: bool = True  # realtime: the SAS service alone on a CPU (cpu_plan)
    cpu_plan: dict[str, set[int]] | None = None  # computed before the CLI pins itself
    keys_dir: Path | None = None  # certificates of ``sas-stack keys``: mutual TLS
    zenoh_config: Path | None = None  # the router's base Zenoh config (``run --config``)
    robot_endpoint: str | None = None  # with --no-sim: robot_sim's private listener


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


class Stack:
    """The processes of one run and the router they connect to."""

    def __init__(self, opts: StackOptions, scenario: Scenario, run_dir: Path) -> None:
        self.opts, self.scenario, self.run_dir = opts, scenario, run_dir
        self.keys = wire.Keys(opts.prefix)
        self.processes: dict[str, subprocess.Popen] = {}
        self.monitor_lost = False
        self._logs: list = []
        self.access = self._access()
        self.cpus = opts.cpu_plan if opts.cpu_plan is not None else cpu_plan(opts)
        config = self._router_config()
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise node.NodeError(
                f"cannot start the zenoh router on {', '.join(opts.listen)}:"
                f" {node.zenoh_error(exc)}"
            ) from None
        self.capture = Capture(self.session, self.keys, bus=opts.capture_bus)
        self.alarm = node.AlarmPublisher(self.session, self.keys.alarm("launcher"), "launcher", log)
        self.foreign: dict[str, int] = {}  # Zenoh ids of sessions that are not the run's
        self.watchers: set[str] = set()  # ids of read-only watchers (access.watcher_zid)
        self._links_opened: dict[str, int] = {}  # per node: its links to the router so far
        self._stopping = False  # the nodes are being stopped: their links close as they exit
        self._transports = self.session.info.declare_transport_events_listener(
            self._on_transport, history=True
        )
        # whose process is behind each link of a node's own id (a verbatim stolen config)
        self.impostor: str | None = None  # a control-path identity in another process
        self._local = sessions.local_addresses()
        self._links = self.session.info.declare_link_events_listener(self._on_link, history=True)
        # the nodes it starts are supervised: they stop when this token goes away
        self.token = self.session.liveliness().declare_token(self.keys.alive(node.LAUNCHER))
        # the run-time SAS switch for operators (sas-stack sas on|off, the observer identity):
        # only this session may query sas/enabled, so it forwards the request
        self._switch = self.session.declare_queryable(f"{opts.prefix}/{SWITCH_KEY}")
        self._switch_closed = threading.Event()
        self._switch_thread = threading.Thread(
            target=self._serve_switch, name="sas-switch", daemon=True
        )
        self._switch_thread.start()

    def _serve_switch(self) -> None:
        """Answer ``<prefix>/launcher/sas``: ``on``, ``off`` or nothing (read), via sas/enabled."""
        while not self._switch_closed.wait(0.05):
            while (request := self._switch.try_recv()) is not None:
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

    def _access(self) -> Access:
        """The run's credentials and node configs, in ``<run>/zenoh/`` (see :mod:`access`)."""
        opts = self.opts
        endpoints = []
        for endpoint in opts.listen:  # where the local nodes reach the router
            proto, address = endpoint.split("/", 1)
            host, port = address.rsplit(":", 1)
            host = "127.0.0.1" if host in ("0.0.0.0", "[::]") else host
            endpoints.append(f"{proto}/{host}:{port}")
        robot = opts.robot_endpoint
        if opts.start_sim:  # the control loop's private link, on loopback
            proto = "tls" if opts.keys_dir is not None else "tcp"
            robot = f"{proto}/127.0.0.1:{_free_port()}"
        directory = self.run_dir / "zenoh"
        extra = opts.extra_zids
        if opts.keys_dir is not None:
            return keyed_access(
                opts.keys_dir, directory, opts.prefix, endpoints, robot, extra, opts.start_sim
            )
        return local_access(directory, opts.prefix, endpoints, robot, extra)

    def _router_config(self) -> zenoh.Config:
        try:
            return router_config(self.access, self.opts.listen, self.opts.zenoh_config)
        except ValueError as exc:
            raise node.NodeError(str(exc)) from None

    def _connect_args(self, role: str) -> list[str]:
        """A node's Zenoh config (its credentials, endpoints, access control) and supervision."""
        config = ["-c", str(self.access.node_configs[role])]
        supervision = ["--supervised", "--parent-pid", str(os.getpid())]
        cpus = self.cpus.get(role)
        pinned = ["--cpus", ",".join(map(str, sorted(cpus)))] if cpus else []
        return [*config, "--prefix", self.opts.prefix, *supervision, *pinned]

    def spawn(self, name: str, command: list[str], to_terminal: bool = False) -> None:
        """Start one process with its log in the run folder.

        With ``to_terminal`` its stdout is the launcher's and only its log lines go to the file.
        """
        log_file = open(self.run_dir / f"{name}.log", "w")  # noqa: SIM115 - closed in stop()
        self._logs.append(log_file)
        if command[:2] == [sys.executable, "-m"]:
            # -P: not the working directory first on the module path, so the node runs the
            # code the launcher runs (a folder here holding another copy of the project, such
            # as a worktree of another version, was imported instead)
            command = [sys.executable, "-P", *command[1:]]
        env = node_environment(os.environ, self.opts.extra_env)
        stdout = None if to_terminal else log_file
        stderr = log_file if to_terminal else subprocess.STDOUT
        niceness = PASSIVE_NICENESS if name == "monitor" and self.opts.timing == "realtime" else 0
        self.processes[name] = subprocess.Popen(
            command,
            stdout=stdout,
            stderr=stderr,
            stdin=subprocess.DEVNULL,
            env=env,
            preexec_fn=lambda: _child_scheduling(niceness),
            # a Ctrl-C in the terminal reaches the launcher only: it brakes the robot and
            # takes the records before it stops the nodes (they still die with it: --parent-pid)
            process_group=0,
        )

    def _node_args(self) -> tuple[list[str], list[str]]:
        """Arguments every node gets besides its Zenoh config: bound set, tick rate."""
        scenario = self.scenario
        bounds = ["--bounds", scenario.bounds_name] if scenario.bounds_name != "inline" else []
        rate = ["--rate", repr(1.0 / scenario.params.dt)]  # the tick of the scenario, for all
        return bounds, rate

    def start_monitor(self) -> None:
        """Start the monitor (first, so it records from the first reference on)."""
        bounds, rate = self._node_args()
        common = self._connect_args("monitor")
        opts = self.opts
        view = ["--view"] if opts.view else []
        if opts.serve_web:
            view += ["--serve-web", "--web-host", opts.web_host]
            view += ["--web-port", str(opts.web_port)] if opts.web_port else []
            view += ["--grpc-port", str(opts.grpc_port)] if opts.grpc_port else []
        out = ["--out", str(self.run_dir / "recording.rrd")]
        self.spawn(
            "monitor",
            [sys.executable, "-m", "monitor.node", *common, *bounds, *rate, *out, *view],
            to_terminal=True,
        )

    def start(self) -> None:
        """Start the simulator, the SAS service and the planner."""
        opts, scenario = self.opts, self.scenario
        bounds, rate = self._node_args()
        # the control loop (robot and SAS) under SCHED_FIFO in realtime timing, if permitted
        # the emulator (the controller's clock) above the SAS: a SAS catching up on its lead
        # never delays the clock
        realtime = opts.timing == "realtime" and opts.rt_priority > 0
        # a SAS service with a CPU of its own needs no real-time class, and must not have one:
        # catching up on its lead it can compute for a second on end, and Linux throttles a
        # real-time CPU hog for 50 ms of every second (sched_rt_runtime_us)
        isolated = "sas_service" in self.cpus
        # (its Zenoh threads do get it, so that a reply is written out at once, not when the
        # SAS's cycle next sleeps; in the sync link, which computes one cycle per robot state
        # and never a second on end, the compute thread gets the priority below: another
        # process on its CPU must not delay a reply, 20 misses in a row stop the robot)
        rt = ["--rt-priority", str(opts.rt_priority)] if realtime and not isolated else []
        if realtime and isolated:
            rt = ["--io-priority", str(opts.rt_priority)]
            if opts.link == "sync":
                rt += ["--rt-priority", str(max(1, opts.rt_priority - 1))]
        rt_robot = ["--rt-priority", str(min(99, opts.rt_priority + 10))] if realtime else []
        if opts.start_sim:
            self.spawn(
                "robot_sim",
                [
                    sys.executable,
                    "-m",
                    "robot_sim.node",
                    *self._connect_args("robot_sim"),
                    "--timing",
                    opts.timing,
                    "--lockstep-timeout",
                    repr(opts.lockstep_timeout),
                    "--deadline-policy",
                    opts.deadline_policy,
                    "--queue",  # room for every command the SAS may send ahead
                    str(max(2048, opts.lead + 64)),
                    *(["--inject-stall", opts.inject_stall] if opts.inject_stall else []),
                    *bounds,
                    *rate,
                    *rt_robot,
                ],
            )
        scen = ["--scenario", str(scenario.source)]
        self.spawn(
            "sas_service",
            [
                sys.executable,
                "-m",
                "sas_service.node",
                *self._connect_args("sas_service"),
                *scen,
                *bounds,
                "--sas",
                opts.sas,
                *(["--time-scaling", opts.time_scaling] if opts.time_scaling else []),
                "--link",
                opts.link,
                "--lead",
                str(opts.lead),
                *rt,
            ],
        )
        common = self._connect_args("planner")
        ticks = opts.planner_window
        if ticks is None:  # the planner's default for this run's lead: twice it, at least
            ticks = default_window_ticks(self.scenario.params.dt, opts.lead)
        window = ["--window-ticks", str(ticks)]
        if opts.planner == "line":
            self.spawn("planner", [sys.executable, "-m", "planner.node", *common, *scen, *window])
        elif opts.planner.startswith("csv:"):
            self.spawn(
                "planner",
                [
                    *(sys.executable, "-m", "planner.node", *common, *scen, *window),
                    *("--csv", opts.planner[4:]),
                ],
            )
        elif opts.planner == "external":
            # the example knows only Zenoh's flags, not the project's supervision flags
            plain = common[: common.index("--supervised")]
            window = [] if opts.planner_window is None else ["--window", str(opts.planner_window)]
            self.spawn("planner", [sys.executable, str(PLANNER_EXAMPLE), *plain, *window])
        # "none": the user runs their own planner, which must declare <prefix>/alive/planner,
        # with the planner's Zenoh config (printed by run_stack), or gives its command line
        elif opts.planner == "none" and opts.planner_command:
            config = str(self.access.node_configs["planner"])
            command = [arg.replace("{config}", config) for arg in opts.planner_command]
            self.spawn("planner", command)

    def check_processes(self, motion: bool = False) -> None:
        """Raise :class:`StackFailure` if a process of the control path has exited.

        The monitor is passive: once the motion runs, its death is an alarm
        (``monitor_lost``) and the run goes on. A planner may exit (code 0) once the motion
        runs.
        """
        if self.impostor is not None:  # a stolen identity of the control path: stop the run
            raise StackFailure(f"foreign session: {self.impostor}")
        for name, process in self.processes.items():
            code = process.poll()
            if code is None:
                continue
            log_path = self.run_dir / (name + ".log")
            if name == "monitor" and motion:
                self.check_monitor()
                continue
            if name == "planner" and code == 0 and (motion or self.capture.reference_first_ns):
                continue  # done streaming: the SAS service holds its references (docs/wire.md)
            why = f"; {self.planner_diagnosis()}" if name == "planner" else ""
            raise StackFailure(f"{name} exited with code {code} (log: {log_path}){why}")

    def planner_diagnosis(self) -> str:
        """What the router saw of the planner's identity: for a planner that never came alive.

        Zenoh refuses a bad handshake before any session exists, so a refusal shows here as
        no session at all; the planner's own error says "Unable to connect".
        """
        if self._links_opened.get("planner"):
            return (
                f"a session with the planner's config (zid {self.access.zids['planner']})"
                f" connected but declared no {self.keys.alive('planner')} token: another"
                " --prefix, or its token was dropped by the access control"
            )
        if self._links_opened.get("observer"):
            return (
                "a session with the observer's config connected: it may only watch (its"
                " token and references are dropped); a planner needs planner.json5"
            )
        if self.foreign:
            return (
                f"{len(self.foreign)} session(s) with an id none of this run's configs gives"
                " connected (a copy of planner.json5 without its id?): the access control"
                " gives them nothing"
            )
        return (
            "no session with the planner's config reached the router: none was started, or"
            " Zenoh refused its handshake (stale or wrong credentials, no -c, another CA, its"
            ' id already connected), which the planner sees as "Unable to connect"'
        )

    def check_monitor(self) -> None:
        """A monitor that has exited is one ``monitor_lost`` alarm (it is passive)."""
        process = self.processes.get("monitor")
        code = process.poll() if process is not None else None
        if code is None or self.monitor_lost:
            return
        self.monitor_lost = True
        log_path = self.run_dir / "monitor.log"
        message = f"the monitor exited with code {code}; the run goes on ({log_path})"
        log.warning("ALARM monitor_lost: %s", message)
        self.capture.alarms.append({"node": "launcher", "kind": "monitor_lost", "message": message})

    def wait_alive(self, names: list[str], stop: node.StopFlag) -> None:
        """Wait for the liveliness tokens of ``names``.

        Each node gets ``startup_timeout``; the SAS service gets ``compile_timeout`` if longer,
        for the first start after an install, when it compiles its kernels (numba).
        """
        start = time.monotonic()
        allowed = {
            name: max(self.opts.startup_timeout, self.opts.compile_timeout)
            if name == "sas_service"
            else self.opts.startup_timeout
            for name in names
        }
        while not set(names) <= self.capture.alive | self._came_and_went():
            self.check_processes()
            if stop.is_set():
                raise KeyboardInterrupt
            waited = time.monotonic() - start
            up = self.capture.alive | self._came_and_went()
            late = sorted(n for n in set(names) - up if waited > allowed[n])
            if late:
                why = f": {self.planner_diagnosis()}" if "planner" in late else ""
                raise StackFailure(
                    f"{', '.join(late)} not alive after {max(allowed[n] for n in late):.0f} s" + why
                )
            self.capture.changed.wait(0.1)
            self.capture.changed.clear()

    def _came_and_went(self) -> set[str]:
        """The nodes that came alive and went away, and count as having come alive.

        Only a planner that sent references: a short path, or a planner done before the rest
        of the stack was up.
        """
        seen = {name for _, name, alive in list(self.capture.alive_events) if alive}
        return {"planner"} & seen if self.capture.reference_first_ns is not None else set()

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time used so far by each process (and the launcher with its router)."""
        out = {}
        for name, process in self.processes.items():
            try:
                times = psutil.Process(process.pid).cpu_times()
                out[name] = times.user + times.system
            except psutil.Error:
                pass
        times = psutil.Process().cpu_times()
        out["launcher_router"] = times.user + times.system
        return out

    def stop(self, grace: float = 2.0) -> dict[str, int | None]:
        """SIGTERM every process, SIGKILL what is left after ``grace`` [s]; exit codes.

        The monitor goes first (given more time to write its recording), so the others
        leaving is not reported as nodes lost.
        """
        codes: dict[str, int | None] = {}
        self._stopping = True
        monitor = self.processes.get("monitor")
        if monitor is not None:
            if monitor.poll() is None:
                monitor.terminate()
            try:
                codes["monitor"] = monitor.wait(10.0)
            except subprocess.TimeoutExpired:
                monitor.kill()
                codes["monitor"] = monitor.wait()
        for name, process in self.processes.items():
            if name != "monitor" and process.poll() is None:
                process.terminate()
        deadline = time.monotonic() + grace
        for name, process in self.processes.items():
            if name == "monitor":
                continue
            try:
                codes[name] = process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                codes[name] = process.wait()
                log.warning("%s did not stop within %.0f s: killed", name, grace)
        for log_file in self._logs:
            log_file.close()
        return codes

    def _on_transport(self, event: zenoh.TransportEvent) -> None:
        """A session that authenticated to the router but is none of the run's: an alarm.

        A node's own link closing before the launcher stops the nodes, or opening a second
        time, is logged: what was in flight on it is lost. Zenoh itself refuses a session
        without valid credentials (never seen here) and its access control binds each writing
        identity to the run's Zenoh ids (:func:`sas_stack.run.access.router_acl`): a second session
        with a node's credentials gets nothing, not even a subscription.
        """
        zid = str(event.transport.zid)
        names = [name for name, known in self.access.zids.items() if known == zid]
        if event.kind != zenoh.SampleKind.PUT:
            if names and not self._stopping:  # what was in flight on the link is lost
                log.warning("router: the link of %s closed (zid %s)", names[0], zid)
            return
        if names:
            self._links_opened[names[0]] = self._links_opened.get(names[0], 0) + 1
            if self._links_opened[names[0]] > 1:
                log.warning("router: the link of %s opened again (zid %s)", names[0], zid)
            return
        if is_watcher(zid, self.access.zids.get("observer")):
            self.watchers.add(zid)  # sas-stack echo, topics, sas: the observer's, read-only
            log.info("router: a watcher joined (zid %s)", zid)
            return
        self.foreign[zid] = self.foreign.get(zid, 0) + 1
        self.alarm(
            "foreign_session",
            f"a session that is not one of this run's nodes joined the router (zid {zid}):"
            " the access control lets it do nothing but, with the observer's credentials, watch",
            zid=zid,
        )

    def _local_roles(self) -> set[str]:
        """The roles whose node this launcher starts."""
        opts = self.opts
        roles = {"sas_service"} | ({"robot_sim"} if opts.start_sim else set())
        roles |= {"planner"} if opts.planner != "none" else set()
        return roles | ({"monitor"} if opts.monitor else set())

    def _on_link(self, event: zenoh.LinkEvent) -> None:
        """A link of one of the run's node ids: checked (off Zenoh's thread) for its process."""
        if event.kind != zenoh.SampleKind.PUT or self._stopping:
            return
        zid = str(event.link.zid)
        roles = [n for n, known in self.access.zids.items() if known == zid and n in ZID_BOUND]
        if roles:
            peer = str(event.link.dst)
            threading.Thread(
                target=self._judge_link, args=(roles[0], zid, peer), daemon=True
            ).start()

    def _judge_link(self, role: str, zid: str, peer: str) -> None:
        # off the control path: this thread must not inherit the router's real-time class
        # (a scan of the host's sockets takes tens of milliseconds)
        _child_scheduling(0)  # the normal class, as a node gets
        local = self._local_roles()
        expected = local | {"robot_sim", "planner"}  # started here or by you, elsewhere
        started = {name: p.pid for name, p in self.processes.items() if name in local}
        judged = sessions.judge_link(role, peer, started, expected, self._local, to_start=local)
        if judged.verdict is not sessions.Verdict.IMPOSTOR:
            log.debug("router: link of %s from %s: %s", role, peer, judged.message)
            return
        self.foreign[zid] = self.foreign.get(zid, 0) + 1
        self.alarm("foreign_session", f"{judged.message} (zid {zid})", zid=zid, role=role)
        if role in ("robot_sim", "sas_service", "planner"):  # it has that identity's rights
            self.impostor = judged.message

    def close(self) -> None:
        """Close the router."""
        self._switch_closed.set()
        self._switch_thread.join(timeout=1.0)
        self._switch.undeclare()
        node.undeclare_all([self.token, self._transports, self._links, self.alarm])
        self.capture.close()
        self.session.close()


def node_environment(base: Mapping[str, str], extra: Mapping[str, str]) -> dict[str, str]:
    """The environment of a node: ``base`` (the launcher's), then the stack's settings.

    Single-threaded math and unbuffered output always; heap reuse (:data:`HEAP_REUSE`) unless
    ``base`` sets those variables itself; ``extra`` (``StackOptions.extra_env``) last.
    """
    return {**HEAP_REUSE, **base, "PYTHONUNBUFFERED": "1", **SINGLE_THREADED_MATH, **extra}


def cpu_plan(opts: StackOptions) -> dict[str, set[int]]:
    """In realtime with ``isolate_sas`` and 2+ CPUs: the SAS service alone on the last CPU.

    The SAS cycle is the stack's heaviest work, and what ends a run is the SAS running out of
    its lead, so it keeps a CPU to itself. Every other node gets the other CPUs (robot_sim,
    under a higher SCHED_FIFO priority, first). With the planner beside it (measured at 500
    Hz), the SAS's compute p50 rose from 702 to 832-986 µs, and a 10-minute bench ended at
    37 s when it ran out of its 1 s lead.
    """
    available = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if opts.timing != "realtime" or not opts.isolate_sas or len(available) < 2:
        return {}
    sas, others = {available[-1]}, set(available[:-1])
    return {"sas_service": sas, "robot_sim": others, "planner": others, "monitor": others}


def host_cpu_times() -> list[tuple[float, float]]:
    """Per CPU: (time stolen by the hypervisor, total time) so far [s]; empty off Linux."""
    times = psutil.cpu_times(percpu=True)
    if not times or not hasattr(times[0], "steal"):
        return []
    # guest time is counted in user time already
    fields = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    return [(t.steal, sum(getattr(t, f, 0.0) for f in fields)) for t in times]


def steal_percent(
    before: list[tuple[float, float]], after: list[tuple[float, float]]
) -> dict[str, float]:
    """Share of each CPU's time the hypervisor gave to others between two samples [%].

    A virtual CPU that is stolen from stops every thread on it, real-time ones included: the
    emulator's overruns then come from the host, not from the stack.
    """
    out = {}
    for index, ((steal0, total0), (steal1, total1)) in enumerate(zip(before, after, strict=False)):
        if total1 > total0:
            out[f"cpu{index}"] = 100.0 * (steal1 - steal0) / (total1 - total0)
    return out


PASSIVE_NICENESS = 10  # realtime: the monitor yields its CPU to every other node


def _child_scheduling(niceness: int) -> None:
    """The normal class, then ``niceness`` added: a node's process, or a launcher thread.

    A node asks for its own real-time class (``--rt-priority``); it must not inherit the
    launcher's. The passive monitor runs niced, so that it never delays the control path.
    """
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if niceness:
        os.nice(niceness)


def pin_launcher(opts: StackOptions) -> None:
    """The launcher (and its router) off the SAS service's CPU: for the CLI's own process.

    The plan is computed first and kept in ``opts`` (the nodes it starts inherit the
    launcher's affinity, and are then pinned to their own CPUs by ``--cpus``). In realtime
    the router carries every state and command, so it runs under SCHED_FIFO too (below
    robot_sim, above the SAS service): a busy monitor or planner on its CPU must not delay
    the control path. The nodes it starts do not inherit that (``spawn`` resets it).
    """
    opts.cpu_plan = cpu_plan(opts)
    if opts.cpu_plan:
        os.sched_setaffinity(0, opts.cpu_plan["robot_sim"])
    if opts.timing == "realtime" and opts.rt_priority > 0:
        node.realtime_priority(min(99, opts.rt_priority + 5))


RUN_DIR_MODE = 0o700  # a run folder: its owner's only (logs, records, the nodes' Zenoh configs)
RECORD_UMASK = 0o077  # while a run is under way: every file the stack writes is 0600, each
# folder 0700, whatever the user's umask (the launcher's and, inherited, every node's)


def new_run_dir(root: Path) -> Path:
    """``root/<UTC timestamp>``, unique, mode :data:`RUN_DIR_MODE` whatever the umask."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    run_dir = root / stamp
    root.mkdir(parents=True, exist_ok=True)
    run_dir.mkdir(mode=RUN_DIR_MODE, exist_ok=False)
    os.chmod(run_dir, RUN_DIR_MODE)  # mkdir's mode passes through the umask
    return run_dir


@contextlib.contextmanager
def record_umask() -> Iterator[None]:
    """Within: the process's umask is :data:`RECORD_UMASK` (the nodes started inherit it)."""
    previous = os.umask(RECORD_UMASK)
    try:
        yield
    finally:
        os.umask(previous)


@dataclass
class StackResult:
    """Outcome of :func:`run_stack`."""

    exit_code: int
    summary: dict[str, Any]
    run_dir: Path
    capture: Capture | None = None  # what the launcher saw on the bus (None: refused)
    unwritten: list[str] = field(default_factory=list)  # records not written (disk full), why


def _check_endpoints(opts: StackOptions) -> None:
    """Every endpoint of ``opts`` is a Zenoh endpoint (before any folder or process exists)."""
    named = [("--listen", e) for e in opts.listen]
    named += [("--robot-endpoint", opts.robot_endpoint)] if opts.robot_endpoint else []
    for option, endpoint in named:
        if not node.valid_endpoint(endpoint):
            raise node.NodeError(
                f"{option} {endpoint!r}: not a zenoh endpoint (e.g. tcp/127.0.0.1:7447)"
            )


def run_stack(
    opts: StackOptions,
    stop: node.StopFlag | None = None,
    on_running: Callable[[Stack], None] | None = None,
) -> StackResult:
    """Run a scenario through the distributed stack (see module docstring).

    ``on_running`` is called (in a thread) once the robot has started, with the stack: tests
    use it to inject faults. Every file and folder the run writes is its owner's only
    (:func:`record_umask`).
    """
    with record_umask():
        return _run_stack(opts, stop, on_running)


def _run_stack(
    opts: StackOptions,
    stop: node.StopFlag | None,
    on_running: Callable[[Stack], None] | None,
) -> StackResult:
    scenario = with_sas_mode(load_scenario(opts.scenario, bounds_name=opts.bounds), opts.sas)
    if opts.time_scaling is not None:
        scenario = with_time_scaling(scenario, opts.time_scaling == "on")
    model = RobotModel(urdf_path())
    _check_endpoints(opts)
    known = _known_references(opts, scenario)
    # the pre-flight, before any process starts or anything moves
    check = run_preflight(model, scenario, known) if known is not None else None
    run_dir = new_run_dir(opts.runs_dir)
    say = (lambda *a: None) if opts.quiet else (lambda *a: print(*a, flush=True))
    if check is not None and not check.ok:
        say(f"run folder: {run_dir}")
        return _refused(opts, scenario, model, check, run_dir, say)
    stop = stop or node.StopFlag()
    try:
        stack = Stack(opts, scenario, run_dir)
    except node.NodeError:
        shutil.rmtree(run_dir, ignore_errors=True)  # nothing ran: no folder left behind
        raise
    say(f"run folder: {run_dir}")
    if opts.planner == "none":
        planner_config = stack.access.node_configs["planner"]
        say(f"waiting for your planner; give it the Zenoh config {planner_config}")
    failure: str | None = None
    interrupted = False
    records = _Records()
    started = time.monotonic()
    cpu: dict[str, float] = {}
    steal: dict[str, float] = {}
    q_start = None
    try:
        if opts.monitor:
            stack.start_monitor()
            stack.wait_alive(["monitor"], stop)
        stack.start()
        names = ["sas_service", "planner", "robot_sim"]  # with --no-sim: started elsewhere
        names += ["monitor"] if opts.monitor else []
        stack.wait_alive(names, stop)
        say(f"stack alive: {', '.join(sorted(names))}")
        switch = b"on" if enabled(opts.sas) else b"off"  # "paper" is on, with its parameters
        answer = query(stack.session, stack.keys.sas_enabled, switch)
        if not answer or answer.get("enabled") != enabled(opts.sas):
            raise StackFailure(f"sas_service did not switch the SAS {opts.sas}: {answer}")
        ref0 = _wait_first_reference(stack, stop)
        if check is not None:
            seed = check.chosen.q_start
        else:  # the planner's path is not known in advance: the start pose only
            seed = start_configurations(model, ref0, scenario.initial_q, str(scenario.source))[0]
        q_start = seed
        for request in ({"op": "reset", "q": seed.tolist()}, {"op": "start"}):
            answer = query(stack.session, stack.keys.robot_control, wire.encode_json(request))
            if not answer or not answer.get("ok"):
                raise StackFailure(f"robot_sim refused {request['op']}: {answer}")
        started = time.monotonic()
        cpu0, host0 = stack.cpu_seconds(), host_cpu_times()
        if on_running is not None:
            threading.Thread(target=on_running, args=(stack,), daemon=True).start()
        _wait_end(stack, stop)
        stack.check_monitor()  # a monitor that died near the end is still an alarm
        elapsed = time.monotonic() - started
        cpu1 = stack.cpu_seconds()
        cpu = {k: 100.0 * (cpu1[k] - cpu0.get(k, 0.0)) / elapsed for k in cpu1}
        steal = steal_percent(host0, host_cpu_times())
        records = _collect_records(stack, RECORD_TIMEOUT)
    except StackFailure as exc:
        failure = str(exc)
        # a robot still moving (a lockstep robot waits for the dead node) brakes first
        records = _halted_records(stack, f"the launcher stops the run: {failure}"[:200])
    except KeyboardInterrupt:
        interrupted = True
        records = _halted_records(stack, "operator interrupt (Ctrl-C or SIGTERM)")
    finally:
        codes = stack.stop()
        stack.close()
    if interrupted or stop.is_set():
        say("interrupted: every process stopped")
        failure = failure or "interrupted"
    report, sas_report, executed = records.report, records.sas_report, records.executed
    records.fill_references(stack.capture, known)
    outcome = _Outcome(report, sas_report, failure, codes, cpu, steal, q_start, executed)
    unwritten: list[str] = []
    summary = _summarize(opts, scenario, model, stack, outcome, run_dir, unwritten)
    try:
        _write_measured(stack.capture, run_dir / "measured.csv")
    except OSError as exc:
        (run_dir / "measured.csv").unlink(missing_ok=True)
        unwritten.append(f"measured.csv: {exc.strerror or exc}")
    summary["preflight"] = check.as_dict() if check is not None else None
    summary["records"] = records.sources  # where each record of the trace came from
    summary["unwritten"] = list(unwritten)
    unwritten += _write_summary(opts, summary, run_dir)
    code = _exit_code(summary, failure)
    _print_outcome(summary, say)
    if unwritten:
        code = node.EXIT_STACK_FAILURE  # the run's record is not whole: never a plain verdict
    return StackResult(code, summary, run_dir, stack.capture, unwritten)


MEASURED_COLUMNS = [
    "tick",
    "t",
    "status",
    *(f"{c}{j}" for c in ("q", "qd") for j in range(1, 7)),
]


def _write_measured(cap: Capture, path: Path) -> None:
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


def _known_references(opts: StackOptions, scenario: Scenario) -> list[CartesianReference] | None:
    """The references the run's own planner will send, when known in advance (else None)."""
    if opts.planner == "line":
        return references_of(scenario)
    if opts.planner.startswith("csv:"):
        try:
            return load_references(Path(opts.planner[4:]), scenario.params.dt)
        except ReplayError as exc:
            raise node.NodeError(f"--planner {opts.planner}: {exc}") from None
    return None  # an external planner's path is not known before it is sent


def _refused(opts, scenario, model, check: Preflight, run_dir: Path, say) -> StackResult:
    """The pre-flight failed: nothing is started, the summary says why."""
    recorder = RunRecorder(scenario, model, opts.sas, check.configured.q_start)
    recorder.external = check.reason
    recorder.preflight = check.as_dict()
    summary = recorder.summary(False, check.reason.message)
    summary.update({"timing": opts.timing, "planner": opts.planner, "run_dir": str(run_dir)})
    summary.update({"controller_stop": None, "failure": None, "alarms": [], "exit_codes": {}})
    unwritten = _write_summary(opts, summary, run_dir)
    print(summary["verdict"]["message"], file=sys.stderr, flush=True)
    for line in check.lines():
        say(f"  {line}")
    code = node.EXIT_STACK_FAILURE if unwritten else node.EXIT_VIOLATION
    return StackResult(code, summary, run_dir, unwritten=unwritten)


def _write_summary(opts: StackOptions, summary: dict[str, Any], run_dir: Path) -> list[str]:
    """Write the summary (the run folder's and ``--summary``); the files it could not write."""
    text = json.dumps(summary, indent=2, default=str) + "\n"
    failed = []
    for path in [run_dir / "summary.json", *([opts.summary] if opts.summary else [])]:
        try:
            path.write_text(text)
        except OSError as exc:
            path.unlink(missing_ok=True)
            failed.append(f"{path if path.parent != run_dir else path.name}: {exc.strerror or exc}")
    return failed


RECORD_TIMEOUT = 5.0  # [s] per node's report and record query, after a run that ended
FAILED_RECORD_TIMEOUT = 3.0  # [s] per node's report when it may be dead or frozen
HALT_WAIT = 2.0  # [s] an interrupted run waits for robot_sim's controlled stop, at most


def _fetch(
    stack: Stack, key: str, request: dict[str, Any], timeout: float = RECORD_TIMEOUT
) -> list[bytes] | None:
    """A node's whole record (``request`` names it), chunk by chunk; None if not answered."""
    out: list[bytes] = []
    while True:
        payload = wire.encode_json({**request, "from": len(out)})
        answer = query(stack.session, key, payload, timeout=timeout)
        if not answer or not answer.get("ok"):
            return None  # an older or remote node: fall back to what the bus carried
        blob = answer.get("payloads", answer.get("commands"))
        size = answer.get("size") or (wire.HEADER.size + wire.COMMAND_BODY_SIZE)
        if not isinstance(blob, str) or not isinstance(size, int) or size <= 0:
            return None
        raw = base64.b64decode(blob)
        out += [raw[i : i + size] for i in range(0, len(raw) - size + 1, size)]
        if len(raw) < size or len(out) >= int(answer.get("total", 0)):
            return out


def _by_tick(payloads: list[bytes] | None) -> dict[int, bytes] | None:
    """Map each tick to the first payload of that tick."""
    if payloads is None:
        return None
    out: dict[int, bytes] = {}
    for payload in payloads:
        if len(payload) >= wire.HEADER.size:
            out.setdefault(wire.HEADER.unpack_from(payload)[3], payload)
    return out


def _executed(stack: Stack, timeout: float = RECORD_TIMEOUT) -> dict[int, bytes] | None:
    """robot_sim's own record of the commands it accepted (tick → payload), or None."""
    return _by_tick(_fetch(stack, stack.keys.robot_control, {"op": "record"}, timeout))


@dataclass
class _Records:
    """What the nodes still answered at the end of a run, whatever ended it.

    Attributes:
        report: robot_sim's report ({} if it did not answer).
        sas_report: The SAS service's report ({} if it did not answer).
        executed: robot_sim's record of the commands it accepted (None if not answered).
        sources: Per record (commands, states, references, telemetry), where it came from.
    """

    report: dict[str, Any] = field(default_factory=dict)
    sas_report: dict[str, Any] = field(default_factory=dict)
    executed: dict[int, bytes] | None = None
    sources: dict[str, str] = field(default_factory=dict)

    def fill_references(self, cap: Capture, known: list[CartesianReference] | None) -> None:
        """References the SAS's record lacks, from the path the run's planner sent.

        The line and CSV planners' references are known before the run (the pre-flight
        checks them): a SAS killed before its record was fetched loses none of them.
        """
        if known is None or self.sources.get("references") == "sas_service":
            return
        added = 0
        for ref in known:
            if ref.tick not in cap.references:
                last = ref.tick == known[-1].tick
                cap.references[ref.tick] = wire.encode_reference(ref, last=last)
                added += 1
        if added:
            self.sources["references"] = "planner path (known in advance)"


def _collect_records(stack: Stack, timeout: float) -> _Records:
    """robot_sim's report and record, the SAS's report and records: what still answers."""
    keys, out = stack.keys, _Records()
    control = wire.encode_json({"op": "report"})
    out.report = _ask_while_alive(stack, "robot_sim", keys.robot_control, timeout, control)
    cap = stack.capture
    if out.report:  # robot_sim answers: its record says what the robot executed
        out.executed = _executed(stack, timeout)
        out.sources["commands"] = "robot_sim" if out.executed is not None else "missing"
        request = {"op": "record", "what": "states"}
        states = _by_tick(_fetch(stack, keys.robot_control, request, timeout))
        if states is not None:
            cap.measured_payloads.update(states)
    else:
        out.sources["commands"] = "bus" if cap.commands else "missing"
    out.sas_report = _ask_while_alive(stack, "sas_service", f"{keys.prefix}/sas/report", timeout)
    for what, table in (("references", cap.references), ("telemetry", cap.telemetry)):
        got = (
            _by_tick(_fetch(stack, keys.sas_record, {"what": what}, timeout))
            if out.sas_report
            else None
        )
        if got is not None:
            for tick, payload in got.items():
                table.setdefault(tick, payload)
            out.sources[what] = "sas_service"
        else:
            out.sources[what] = "bus" if len(table) > 1 else "missing"
    return out


def _ask_while_alive(
    stack: Stack, name: str, key: str, budget: float, payload: bytes = b""
) -> dict[str, Any]:
    """A node's JSON answer within ``budget`` [s]; asked again while its process lives.

    A frozen node's links expire (nothing serves its key, the query ends at once); when the
    freeze ends it comes back and answers, so it is asked again until the budget is spent.
    """
    deadline = time.monotonic() + budget
    while True:
        answer = query(stack.session, key, payload, timeout=max(0.1, deadline - time.monotonic()))
        if answer:
            return answer
        process = stack.processes.get(name)
        if process is None or process.poll() is not None or time.monotonic() >= deadline:
            return {}  # dead, not ours (--no-sim), or frozen for the whole budget
        time.sleep(0.2)  # not reachable right now (its link expired): it may come back


def _halted_records(stack: Stack, reason: str) -> _Records:
    """A failed or interrupted run: robot_sim brakes (if it still moves), then the records.

    The nodes run in process groups of their own, so a Ctrl-C in the terminal reaches the
    launcher only; robot_sim keeps answering after its stop until the launcher ends it.
    A second Ctrl-C skips this (the nodes are stopped at once, robot_sim braking on SIGTERM).
    """
    try:
        request = wire.encode_json({"op": "halt", "reason": reason})
        if query(stack.session, stack.keys.robot_control, request, timeout=1.0):
            deadline = time.monotonic() + HALT_WAIT
            while time.monotonic() < deadline:
                state = stack.capture.state
                if state is not None and state.status in (
                    wire.RobotStatus.STOPPED,
                    wire.RobotStatus.FINISHED,
                ):
                    break
                time.sleep(0.01)
        return _collect_records(stack, FAILED_RECORD_TIMEOUT)
    except KeyboardInterrupt:
        return _Records()


def _wait_first_reference(stack: Stack, stop: node.StopFlag):
    deadline = time.monotonic() + stack.opts.startup_timeout
    while 0 not in stack.capture.references:
        stack.check_processes()
        if stop.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise StackFailure("no reference for tick 0 from the planner")
        time.sleep(0.01)
    decoded = wire.decode_reference(stack.capture.references[0])
    if isinstance(decoded, wire.Rejection):
        raise StackFailure(f"first reference rejected: {decoded.reason}")
    return decoded.reference


def _wait_end(stack: Stack, stop: node.StopFlag) -> None:
    last_progress = time.monotonic()
    while True:
        state = stack.capture.state
        if state is not None and state.status in (
            wire.RobotStatus.FINISHED,
            wire.RobotStatus.STOPPED,
        ):
            if state.status is wire.RobotStatus.STOPPED:
                time.sleep(0.1)  # let the stop alarm arrive
                # a control-path node that died is why the watchdog stopped the robot: the
                # failure, not a plain controller stop (the process may be noticed only now)
                for name, process in stack.processes.items():
                    code = process.poll()
                    if name != "monitor" and code not in (None, 0):
                        log_path = stack.run_dir / (name + ".log")
                        raise StackFailure(f"{name} exited with code {code} (log: {log_path})")
            return
        if stop.is_set():
            raise KeyboardInterrupt
        try:
            stack.check_processes(motion=True)
        except StackFailure:
            # a node died: give the controller's watchdog time to stop the robot, then fail;
            # in the lead link the robot first runs out the commands it holds (`lead` ticks)
            queued = stack.opts.lead * stack.scenario.params.dt if stack.opts.link == "lead" else 0
            deadline = time.monotonic() + 0.5 + queued
            while time.monotonic() < deadline:
                state = stack.capture.state
                if state is not None and state.status is wire.RobotStatus.STOPPED:
                    break
                time.sleep(0.01)
            raise
        lost = stack.capture.lost & {"robot_sim", "sas_service"}
        if lost and stack.opts.timing == "lockstep":
            raise StackFailure(f"node lost: {', '.join(sorted(lost))}")
        if stack.capture.progress.wait(0.1):
            stack.capture.progress.clear()
            last_progress = time.monotonic()
        elif time.monotonic() - last_progress > stack.opts.hang_timeout:
            raise StackFailure(f"no progress for {stack.opts.hang_timeout:.0f} s (hung process?)")


@dataclass
class _Outcome:
    """What the run left for its summary: reports, failure, exit codes, CPU, the record."""

    report: dict[str, Any]
    sas_report: dict[str, Any]
    failure: str | None
    codes: dict[str, int | None]
    cpu: dict[str, float]
    steal: dict[str, float]
    q_start: Any
    executed: dict[int, bytes] | None


def path_reference(
    payloads: dict[int, bytes],
    tel: wire.Telemetry,
    dt: float,
    decoded: dict[int, CartesianReference],
) -> CartesianReference | None:
    """The reference the SAS followed at ``tel``'s tick: the path at its s, on its clock.

    From the planner's references as captured (``payloads``, decoded once into ``decoded``);
    None if one it needs was not captured or does not decode.
    """
    clock = PathClock(tel.s / dt, tel.rate, tel.rate_change)
    base = math.floor(clock.s)
    for tick in (base, base + 1) if clock.s != base else (base,):
        if tick not in decoded:
            ref = wire.decode_reference(payloads[tick]) if tick in payloads else None
            if ref is None or isinstance(ref, wire.Rejection):
                return None
            decoded[tick] = ref.reference
    return reference_at(decoded, clock, tel.tick, dt)


def _summarize(
    opts, scenario, model, stack, outcome: _Outcome, run_dir: Path, unwritten: list[str]
) -> dict[str, Any]:
    """Judge what the robot executed with the controller's checks; the summary content.

    A file that cannot be written (a full disk) is added to ``unwritten``, with why; the
    judgement goes on without it.

    The commands are robot_sim's own record of what it accepted (``outcome.executed``), not
    the first payload seen on the bus; without that record, the bus's, up to the last one
    accepted.
    """
    report, sas_report, failure = outcome.report, outcome.sas_report, outcome.failure
    codes, cpu, q_start, executed = outcome.codes, outcome.cpu, outcome.q_start, outcome.executed
    cap = stack.capture
    commands = executed if executed is not None else cap.commands
    rejected = 0
    q0 = q_start if q_start is not None else scenario.initial_q
    trace_path = run_dir / "trace.csv"
    try:
        recorder = RunRecorder(scenario, model, opts.sas, q0, trace_path)
    except OSError as exc:  # a full disk: the run is judged all the same, without its trace
        unwritten.append(f"{trace_path.name}: {exc.strerror or exc}")
        recorder = RunRecorder(scenario, model, opts.sas, q0)
    writer = recorder.writer
    halt_info = (sas_report or {}).get("halt")
    halt = StopReason.from_dict(halt_info) if isinstance(halt_info, dict) else None
    # the robot executed the commands up to its last accepted one, not those after a stop
    last = report.get("last_command_tick") if report else None
    last = max(commands, default=-1) if last is None else int(last)
    # in realtime, a tick whose command came late ran on an extrapolated one: not executed
    missed = set(report.get("missed_ticks") or []) if report else set()
    # commands the SAS re-based on an extrapolation after a miss (sas_base.rejoin)
    rebased = set(((sas_report or {}).get("rejoin") or {}).get("rebased_ticks") or [])
    expected = 0
    decoded: dict[int, CartesianReference] = {}  # planner references, for path_reference
    try:
        for tick in sorted(commands):
            if tick > last:
                break
            if tick in missed:
                continue
            cmd = wire.decode_command(commands[tick])
            if isinstance(cmd, wire.Rejection):
                rejected += 1
                continue
            if tick != expected:  # lost on the way to the launcher (not to the robot)
                recorder.gap(cmd.command, tick - expected)
            expected = tick + 1
            # telemetry is best effort (dropped under congestion): the command is judged anyway
            ref = wire.decode_reference(cap.references[tick]) if tick in cap.references else None
            tel = wire.decode_telemetry(cap.telemetry[tick]) if tick in cap.telemetry else None
            if isinstance(ref, wire.Rejection) or isinstance(tel, wire.Rejection):
                rejected += 1
                ref = tel = None
            at_halt = halt if halt is not None and halt.tick == tick else None
            reference = ref.reference if ref is not None else None
            if tel is not None and not (tel.rate == 1.0 and tel.s == tel.t):
                # the hybrid played the path slower: the reference of this tick is the path
                # at the telemetry's s (what the SAS followed), not the planner's of the tick
                reference = path_reference(cap.references, tel, scenario.params.dt, decoded)
            if recorder.record(reference, cmd.command, tel, at_halt, tick in rebased) is not None:
                break
    finally:
        recorder.close()
    if writer is not None and writer.error is not None:
        trace_path.unlink(missing_ok=True)  # no truncated trace is left to pass for a whole one
        unwritten.append(
            f"{trace_path.name} (its {writer.rows + writer.rows_lost - 1} rows):"
            f" {writer.error.strerror or writer.error}"
        )
    controller_stop = report.get("stop_reason") if report else None
    if not report:  # robot_sim is gone (its report unanswered): its own stop alarm says why
        stops = [
            a.get("reason")
            for a in cap.alarms
            if a.get("node") == "robot_sim"
            and a.get("kind") == "controller_stop"
            and isinstance(a.get("reason"), dict)
        ]
        controller_stop = stops[-1] if stops else None
    if controller_stop:
        recorder.external = StopReason.from_dict(controller_stop)
    if halt is not None and recorder.halt is None:
        recorder.halt = halt
    stop_reason = controller_stop.get("message") if controller_stop else None
    completed = failure is None and report.get("status") == "finished"
    summary = recorder.summary(completed, stop_reason or failure)
    summary.update(
        {
            "timing": opts.timing,
            "planner": opts.planner,
            "run_dir": str(run_dir),
            "controller": report,
            "controller_stop": controller_stop,
            "deadline_misses": report.get("deadline_misses"),
            "latency_us": report.get("latency_us"),
            "sas_service": sas_report,
            "alarms": cap.alarms,
            "alarm_counts": dict(cap.alarm_counts),
            "failure": failure,
            "exit_codes": codes,
            "cpu_percent": cpu,
            "host_steal_percent": outcome.steal,
            "launcher_rejected": rejected,
            "record": "robot_sim" if executed is not None else "bus",
            "max_tracking_error_m": _tracking_error(model, cap, last),
            "sas_compute_us": _compute_times(cap),
            "access": {
                "authentication": "mutual TLS" if stack.access.tls else "user/password",
                "access_control": "router and robot_sim",
                "config_dir": str(stack.access.directory),
                "foreign_sessions": dict(stack.foreign),
                "watchers": len(stack.watchers),
            },
        }
    )
    if opts.trace and writer is not None and writer.error is None:
        try:
            opts.trace.write_bytes(trace_path.read_bytes())
        except OSError as exc:
            opts.trace.unlink(missing_ok=True)
            unwritten.append(f"{opts.trace}: {exc.strerror or exc}")
    return summary


def _tracking_error(model: RobotModel, cap: Capture, last: int) -> float | None:
    """Largest distance [m] of the tool at the emulator's measured joints from the path.

    The reference position of the same tick is the nominal path; this is the path tracking
    error of the paper's Table I (the servo loop lags the command), up to the ``last`` tick
    the robot executed a command of (not while it brakes after a stop). None when no tick has
    both.
    """
    worst = None
    for tick, q in list(cap.measured.items()):
        if tick > last:
            continue
        payload = cap.references.get(tick)
        ref = wire.decode_reference(payload) if payload is not None else None
        if ref is None or isinstance(ref, wire.Rejection):
            continue
        error = float(np.linalg.norm(model.forward(q)[0] - ref.reference.position_tool_in_base))
        worst = error if worst is None else max(worst, error)
    return worst


def _compute_times(cap: Capture) -> dict[str, float]:
    """Percentiles of the SAS cycle's compute time, from its telemetry (best effort)."""
    times = []
    for payload in list(cap.telemetry.values()):
        tel = wire.decode_telemetry(payload)
        if not isinstance(tel, wire.Rejection):
            times.append(tel.compute_ns)
    return percentiles_us(times)


def _exit_code(summary: dict[str, Any], failure: str | None) -> int:
    if failure is not None:
        return node.EXIT_STACK_FAILURE
    if not summary["verdict"]["held"]:
        return node.EXIT_VIOLATION
    return node.EXIT_OK


def _print_outcome(summary: dict[str, Any], say) -> None:
    qd = " ".join(f"{v:.2f}" for v in summary["max_abs_qd"])
    say(
        f"{summary['scenario']}: SAS {summary['sas']}, {summary['timing']}, "
        f"{summary['cycles']} cycles; max |qd| per joint [rad/s]: {qd}"
    )
    stop = summary.get("controller_stop")
    if stop:
        print(f"CONTROLLER STOP: {stop['message']}", file=sys.stderr, flush=True)
    if summary.get("failure"):
        print(f"STACK FAILURE: {summary['failure']}", file=sys.stderr, flush=True)
    lat = summary.get("latency_us") or {}
    if lat and summary.get("timing") == "lockstep":  # the robot waits for each command
        say("command latency: not a deadline measure in lockstep (the robot waits); see realtime")
    elif lat:
        say(
            f"command latency [us]: p50 {lat['p50']:.0f} p99 {lat['p99']:.0f} "
            f"max {lat['max']:.0f}; deadline misses {summary['deadline_misses']}"
        )
    for line in count_lines(summary):
        say(line)
    verdict = summary["verdict"]
    if verdict["held"]:
        say("every joint bound, range and the path held at every tick")
    else:
        print(f"NOT HELD ({verdict['kind']}): {verdict['message']}", file=sys.stderr, flush=True)
