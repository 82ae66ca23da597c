"""``sas-robot-sim``: the PyBullet Smart SiX and its controller, clock master of the link.

Each tick it publishes the robot state and expects the joint command for that tick. In
``lockstep`` timing it waits for it (deterministic runs); in ``realtime`` timing the tick is
2 ms of wall clock and a late command is a missed deadline, handled by the configured
:class:`~robot_sim.core.controller.DeadlinePolicy` (extrapolate, stop after so many misses).
Commands are kept in a queue keyed by tick (up to ``queue`` ticks ahead), so a SAS service may
send them before their tick comes (the ``lead`` link mode, ``docs/wire.md``). The emulator's own
loop overruns (a state published late on its schedule) are counted apart from the link's
misses, and a late state gives the link its whole period from the moment it was published.
``<prefix>/robot/info`` answers dt, bounds, ranges and the link's rules at any time.
Any command that breaks a bound stops it too (:mod:`robot_sim.core.controller`). Motion starts
only after a reset (``{"op": "reset", "q": [...]}`` then ``{"op": "start"}`` on the control
queryable) whose first command equals the reset pose.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zenoh

if TYPE_CHECKING:
    from robot_sim.core.emulator import SmartSixEmulator

from robot_sim.core.controller import (
    DEADLINE_POLICIES,
    DEFAULT_DEADLINE_POLICY,
    FIRST_COMMAND_TOLERANCE,
    CommandChecker,
    DeadlineCounter,
    DeadlinePolicy,
    StopReason,
    deadline_policy,
    extrapolate,
)
from sas_base import node, wire
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.messages import float_list
from sas_base.stats import low_percentiles_us, percentiles_us
from sas_base.wire import RobotStatus

log = logging.getLogger("robot_sim")
NAME = "robot_sim"
STOP_TICKS = 100  # ticks simulated after a stop, while the arm brakes
MAX_MISSED_REPORTED = 100_000  # missed ticks listed in the report (the count is exact)
RECORD_CHUNK = 250  # payloads per answer to {"op": "record"} (under 64 KiB of JSON)
DEFAULT_QUEUE = 2048  # commands accepted ahead of the current tick [ticks]
OVERRUN_FRACTION = 0.25  # a state published later than this fraction of dt is an overrun
COMMAND_CHANNEL = 1 << 14  # commands held before the loop drains them (a lead is <= 1000)
COMMANDS_PER_DRAIN = 32  # commands taken from the channel at a time while waiting
COMMAND_POLL_MIN = 20e-6  # [s] first pause while waiting for a command, doubled up to
COMMAND_POLL_MAX = 200e-6  # [s] (the sync link's latency grows by at most this)
FRESH_WAIT = 0.5  # [s] lockstep: how long a replacement of a stale queued command may take
MAX_LATENESS_KEPT = 10_000_000  # per-tick lateness samples kept for the report


class RobotSimNode:
    """The emulator's Zenoh shell: state publisher, command subscriber, control queryable."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: wire.Keys,
        emulator: SmartSixEmulator,
        checker: CommandChecker,
        timing: str,
        dt: float,
        lockstep_timeout: float,
        policy: DeadlinePolicy | None = None,
        queue: int = DEFAULT_QUEUE,
        stall: tuple[int, int] | None = None,
    ) -> None:
        self.session, self.keys, self.emulator, self.checker = session, keys, emulator, checker
        # an injected stall (tests): the commands of ticks [first, first + count) are treated
        # as late, in either timing, so a missed deadline happens without realtime luck
        self.stall = stall
        self.stalled = 0  # commands dropped by the injected stall (counted as misses too)
        self.timing, self.dt, self.lockstep_timeout = timing, dt, lockstep_timeout
        self.policy = policy or DEADLINE_POLICIES[DEFAULT_DEADLINE_POLICY]
        self.queue = queue
        self.early = 0  # commands for ticks beyond the queue: rejected
        self.overruns = 0  # ticks whose state was published late on the emulator's schedule
        self.lateness_ns: list[int] = []  # per tick: state published - its scheduled time
        self.slack_ns: list[int] = []  # per executed command: its deadline - its arrival
        self.status = RobotStatus.IDLE
        self.tick = 0
        self._ready_repeats = 0
        self.last_command_tick = -1
        self.q_command = [0.0] * 6  # the command executed last [rad], six floats
        self.last_command = (np.zeros(6), np.zeros(6), np.zeros(6))
        self.stop_reason: StopReason | None = None
        self.halt_request: str | None = None
        self._stop_flag: node.StopFlag | None = None
        self.deadlines = DeadlineCounter(self.policy, dt)
        self.missed_ticks: list[int] = []  # ticks run on an extrapolated command
        self.executed: list[bytes] = []  # every accepted command of the motion, as received
        self.published: list[bytes] = []  # one STATE per tick of the motion, as published
        self.latencies_ns: list[int] = []
        self.rejected = 0
        self.stale = 0  # well-formed commands of another epoch: rejected, never executed
        self.received = 0
        self.epoch = 0  # the run epoch: new (random, non-zero) at every reset
        self.started = threading.Event()
        self._lock = threading.Condition()
        self._commands: dict[int, tuple[int, bytes, int]] = {}  # latency, payload, received
        self._published_ns = 0
        # off the plan: this tick ran an extrapolation; the next STATE shows it, and commands
        # planned before that STATE are made without knowing it (checked before they run)
        self._deviated = False
        self._reveal_ns = 0  # [ns] when that STATE went out (perf_counter_ns)
        self._reveal_tick = -1  # ... and its tick (-1: none yet)
        self._ran_stale = -1  # the tick that ran a command planned before a departure, if last
        self._fresh_wait_tick, self._fresh_wait_until = -1, 0.0  # lockstep: see _await_fresh
        self.stale_dropped = 0  # such commands that failed the checks: dropped as late
        self._link_end_ns = 0  # when the loop last stopped waiting for a command
        self._info: dict | None = None  # the fixed part of robot/info's answer
        # realtime: a state never waits for a congested link (dropped instead); lockstep has
        # no deadline and runs as fast as it can: every state reaches every subscriber
        congestion = (
            zenoh.CongestionControl.DROP if timing == "realtime" else zenoh.CongestionControl.BLOCK
        )
        control = dict(
            express=True, priority=zenoh.Priority.REAL_TIME, congestion_control=congestion
        )
        self.state_pub = session.declare_publisher(keys.state, **control)
        # the observers' copy of the states (monitor, launcher): bundled, bulk priority
        self.state_bundle = node.BundlePublisher(session, keys.state_bundle)
        self.alarm_pub = node.AlarmPublisher(session, keys.alarm(NAME), NAME, log)
        # commands wait in a FIFO channel that this node's control loop drains: no Python runs
        # in Zenoh's thread, so a burst (the lead link sends up to `lead` at once) can never
        # hold the GIL against the loop (both run under the same SCHED_FIFO priority)
        self.sub = session.declare_subscriber(
            keys.command, zenoh.handlers.FifoChannel(COMMAND_CHANNEL)
        )
        self.queryable = session.declare_queryable(keys.robot_control, self._on_control)
        self.info_queryable = session.declare_queryable(keys.robot_info, self._on_info)
        self.token = session.liveliness().declare_token(keys.alive(NAME))

    # ------------------------------------------------------------------ callbacks
    def _on_command(self, sample: zenoh.Sample) -> None:
        """Queue a command by tick: its header peeked at now, its values decoded at its tick.

        In the lead link commands arrive in bursts (25 at once at the default lead): decoding
        a whole burst inside one tick made the emulator's own loop late.
        """
        received_ns = time.perf_counter_ns()
        payload = sample.payload.to_bytes()
        head = wire.peek_command(payload)
        if isinstance(head, wire.Rejection):
            self._rejected(head.reason)
            return
        tick, epoch = head
        with self._lock:
            early = False
            if epoch != self.epoch or self.epoch == 0:
                self.stale += 1
                stale = True
            elif tick > self.tick + self.queue:
                stale, early = False, True
                self.early += 1
            else:
                stale = False
                self.received += 1
                # latency: from the latest state published (the one that released this command)
                latency = received_ns - self._published_ns
                # the latest one received for a tick replaces a queued one (a client's rejoin)
                self._commands[tick] = (latency, payload, received_ns)
                self._lock.notify_all()
        if early:
            self.alarm(
                "early_command",
                f"command for tick {tick} while at tick {self.tick}: beyond the queue of"
                f" {self.queue} ticks, rejected",
            )
        if stale:
            self.alarm(
                "stale_command",
                f"command for tick {tick} of epoch {epoch}, not of the current epoch"
                f" {self.epoch}: rejected",
            )

    def _rejected(self, reason: str) -> None:
        self.rejected += 1
        self.alarm("rejected_payload", reason)

    def _on_control(self, query: zenoh.Query) -> None:
        node.answer_query(query, self._control)

    def _on_info(self, query: zenoh.Query) -> None:
        node.answer_query(query, lambda _payload: self.info())

    def info(self) -> dict:
        """What a planner or SAS needs to know before it starts (``<prefix>/robot/info``).

        It is answered in Zenoh's thread, holding the GIL against the control loop (a planner
        asks every 50 ms for the tick): the fixed part is built once.
        """
        if self._info is None:
            self._info = self._fixed_info()
        return {
            "ok": True,
            "contract": wire.VERSION,
            "dt": self.dt,
            "rate_hz": 1.0 / self.dt,
            "timing": self.timing,
            "status": self.status.name.lower(),
            "tick": self.tick,  # the current tick (0 before start): how a planner may follow it
            "epoch": self.epoch,
            **self._info,
        }

    def _fixed_info(self) -> dict:
        limits = self.checker.limits
        return {
            "joint_ranges": {"lower": limits.q_lower.tolist(), "upper": limits.q_upper.tolist()},
            "velocity_bounds": {
                "lower": limits.qd_lower.tolist(),
                "upper": limits.qd_upper.tolist(),
            },
            "acceleration_bounds": {
                "lower": limits.qdd_lower.tolist(),
                "upper": limits.qdd_upper.tolist(),
            },
            "queue_ticks": self.queue,
            "deadline_policy": {
                "name": self.policy.name,
                "extrapolation": self.policy.extrapolation,
                "max_consecutive": self.policy.max_consecutive,
                "max_total": self.policy.max_total,
                "max_gap_s": self.policy.max_gap,
                "description": self.policy.describe(self.dt),
            },
            "lockstep_timeout_s": self.lockstep_timeout,
            "first_command_tolerance_rad": FIRST_COMMAND_TOLERANCE,
            "frames": {
                "base": "base_link of config/smart_six.urdf (z up, joint 1 axis)",
                "tool": "tool (the fixed tool link of the URDF)",
                "rotation": "oRtool: columns are the tool axes in the base frame, row-major",
            },
        }

    def _control(self, payload: bytes) -> dict:
        request = wire.decode_json(payload)
        if isinstance(request, wire.Rejection):
            return {"ok": False, "error": request.reason}
        op = request.get("op")
        if op == "reset":
            raw = request.get("q")
            if not (
                isinstance(raw, list)
                and len(raw) == 6
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in raw)
                and all(np.isfinite(raw))
            ):
                return {"ok": False, "error": "reset: need 'q' with 6 finite values"}
            q = np.array(raw, dtype=float)
            lower, upper = self.checker.limits.q_lower, self.checker.limits.q_upper
            if np.any(q < lower) or np.any(q > upper):
                return {"ok": False, "error": "reset: 'q' outside the joint ranges"}
            if self.started.is_set() and self.status is RobotStatus.RUNNING:
                return {"ok": False, "error": "reset: robot is moving"}
            self._reset(q)
            return {"ok": True, "epoch": self.epoch}
        if op == "start":
            if self.status is RobotStatus.READY:
                self.started.set()
                return {"ok": True}
            return {"ok": False, "error": f"start: status is {self.status.name}"}
        if op == "report":
            return {"ok": True, **self.report()}
        if op == "record":
            return self._record(request)
        if op == "halt":
            reason = request.get("reason", "halt requested")
            if not isinstance(reason, str):
                return {"ok": False, "error": "halt: 'reason' must be a string"}
            moving = self.started.is_set() and self.status in (
                RobotStatus.READY,
                RobotStatus.RUNNING,
            )
            if moving:
                self.request_halt(reason[:200])  # brakes at the next tick, keeps answering
            return {"ok": True, "halting": moving, "status": self.status.name.lower()}
        return {
            "ok": False,
            "error": f"unknown op {str(op)[:40]!r} (reset, start, halt, report, record)",
        }

    def _record(self, request: dict) -> dict:
        """This motion's record: accepted ``commands`` (default) or published ``states``."""
        answer = node.record_answer(
            {"commands": self.executed, "states": self.published}, request, RECORD_CHUNK
        )
        if answer.get("ok") and request.get("what", "commands") == "commands":
            answer["commands"] = answer.pop("payloads")  # its name in contract version 2
        return answer

    def _reset(self, q: np.ndarray) -> None:
        with self._lock:
            self._commands.clear()  # nothing buffered before the reset may be executed
            epoch = self.epoch
            while epoch in (0, self.epoch):
                epoch = secrets.randbits(63)
            self.epoch = epoch  # commands of any earlier epoch are rejected from now on
            # every counter of the report is the motion's own (the launcher reads it after each)
            self.rejected = self.stale = self.received = self.stalled = self.stale_dropped = 0
            self._deviated, self._reveal_ns, self._reveal_tick = False, 0, -1
            self._ran_stale = -1
            self._fresh_wait_tick, self._fresh_wait_until = -1, 0.0
        self.emulator.reset(q)
        self.checker.reset(q)
        self.q_command = float_list(q)  # a new list
        self.last_command = (q.copy(), np.zeros(6), np.zeros(6))
        self.tick = 0
        self.stop_reason = None
        self.halt_request = None  # a halt asked of the last motion does not stop the next
        self.deadlines = DeadlineCounter(self.policy, self.dt)
        self.missed_ticks = []
        self.executed = []
        self.published = []
        self.latencies_ns.clear()
        self.lateness_ns.clear()
        self.slack_ns.clear()
        self.overruns = 0
        self.early = 0
        self.alarm_pub.restart_counts()
        self._ready_repeats = 0
        self.last_command_tick = -1
        self.status = RobotStatus.READY
        log.info("reset at q = %s, epoch %d", np.round(q, 6).tolist(), self.epoch)

    # ------------------------------------------------------------------ loop
    def alarm(self, kind: str, message: str, **extra: object) -> None:
        """Publish an alarm at the current tick (rate-limited per kind) and log it."""
        self.alarm_pub(kind, message, self.tick, **extra)

    def _publish_state(self, scheduled_ns: int | None = None) -> None:
        """Publish this tick's state; in realtime, measure how late it is on its schedule.

        The lateness is the emulator's own: from its schedule, or from the end of the last wait
        for a command if that ended later (the sync link waits up to a whole period for the
        reply, and the servo step follows it: that delay is the link's, not the emulator's).
        """
        if self._deviated:  # commands already here are dated before this STATE (see below)
            self._drain_commands()
        q, qd = self.emulator.measured_lists()  # on floats: no arrays, no message object
        payload = wire.encode_state_values(
            self.tick, self.tick * self.dt, self.status, self.epoch, q, qd, self.q_command
        )
        self._published_ns = time.perf_counter_ns()
        self.state_pub.put(payload)
        self.state_bundle.add(payload)
        deviated, self._deviated = self._deviated, False
        if deviated:
            self._reveal_ns, self._reveal_tick = self._published_ns, self.tick
        if deviated or self.status is not RobotStatus.RUNNING:  # seen at once
            self.state_bundle.flush()
        if self.status is not RobotStatus.IDLE and len(self.published) <= self.tick:
            self.published.append(payload)  # the first state of each tick
        if scheduled_ns is not None and self.status is RobotStatus.RUNNING:
            late = self._published_ns - max(scheduled_ns, self._link_end_ns)
            if len(self.lateness_ns) < MAX_LATENESS_KEPT:
                self.lateness_ns.append(max(0, late))
            if late > OVERRUN_FRACTION * self.dt * 1e9:
                self.overruns += 1

    def _stop(self, reason: StopReason) -> None:
        self.status = RobotStatus.STOPPED
        self.stop_reason = reason
        q, _ = self.emulator.measured_lists()
        self.last_command = (q, [0.0] * 6, [0.0] * 6)  # brake to the current position
        self.alarm("controller_stop", reason.message, reason=reason.as_dict())

    def _drain_commands(self, limit: int | None = None) -> int:
        """Take the commands waiting in the channel, up to ``limit``; how many it took.

        Each is checked and queued by tick.
        """
        count = 0
        while (limit is None or count < limit) and (sample := self.sub.try_recv()) is not None:
            self._on_command(sample)
            count += 1
        return count

    def _wait_command(
        self, deadline_ns: int | None
    ) -> tuple[wire.CommandValues, int, bytes, int] | None:
        """The command of this tick, or None.

        Polled from the channel until ``deadline_ns`` (realtime), or until the lockstep
        timeout, a halt request or a signal (lockstep).
        """
        tick = self.tick
        stop = self._stop_flag
        until = time.monotonic() + self.lockstep_timeout
        pause = COMMAND_POLL_MIN
        while True:
            # a few at a time: the lead link's first burst (the whole lead) is taken over the
            # next ticks once this tick's command is in, not all inside this tick
            drained = self._drain_commands(COMMANDS_PER_DRAIN)
            with self._lock:
                entry = self._commands.get(tick)
            if entry is not None and (deadline_ns is not None or not self._await_fresh(entry)):
                break
            if drained == COMMANDS_PER_DRAIN and (
                deadline_ns is None or time.perf_counter_ns() < deadline_ns
            ):
                continue  # more are waiting: this tick's may be among them
            if deadline_ns is None:  # lockstep: wait, but never past a halt request or a signal
                self.state_bundle.poll()  # a robot kept waiting shows its tick within 50 ms
                halted = self.halt_request is not None or (stop is not None and stop.is_set())
                if halted or time.monotonic() >= until:
                    break
                time.sleep(pause)
            else:
                remaining = (deadline_ns - time.perf_counter_ns()) / 1e9
                if remaining <= 0:
                    break
                time.sleep(min(pause, remaining))
            pause = min(2 * pause, COMMAND_POLL_MAX)
        with self._lock:
            queued = self._commands.pop(tick, None)
            if queued is None:  # a miss: a command of a tick already past may linger
                for old in [k for k in self._commands if k < tick]:
                    del self._commands[old]
        if queued is None:
            return None
        latency, payload, received_ns = queued
        decoded = wire.decode_command_values(payload)  # checked now that its tick came
        if isinstance(decoded, wire.Rejection):
            self._rejected(decoded.reason)
            return None  # a miss, as a command that never came
        return decoded, latency, payload, received_ns

    def run(self, stop: node.StopFlag) -> None:
        """Tick until stopped by a signal; a motion under way is braked to a stop first."""
        self._stop_flag = stop
        while not stop.is_set():
            self._drain_commands()  # idle: commands are rejected (stale), never left waiting
            if not self.started.wait(0.05):
                continue
            self._run_motion(stop)
            self.started.clear()
        if self.stop_reason is not None and self.stop_reason.kind == "shutdown":
            log.info("stopped the motion in a controlled way: %s", self.stop_reason.message)
        log.info("robot_sim stopped")

    def request_halt(self, reason: str) -> None:
        """Brake to a controlled stop at the next tick (SIGTERM, the launcher lost)."""
        self.halt_request = reason
        with self._lock:
            self._lock.notify_all()

    def _run_motion(self, stop: node.StopFlag) -> None:
        """One motion, to its end or its controlled stop (braking included, even on SIGTERM)."""
        start_ns = time.perf_counter_ns()
        dt_ns = int(round(self.dt * 1e9))
        after_stop = 0
        self._link_end_ns = 0
        while True:
            if stop.is_set() and self.halt_request is None:
                self.halt_request = "shutdown requested (signal)"
            if self.halt_request is not None and self.status in (
                RobotStatus.READY,
                RobotStatus.RUNNING,
            ):
                message = f"controlled stop: {self.halt_request}"
                self._stop(StopReason("shutdown", self.tick, message))
            realtime = self.timing == "realtime"
            if self.status not in (RobotStatus.READY, RobotStatus.RUNNING):
                self._drain_commands()  # stopped or finished: none is executed, none waits
            self._publish_state(start_ns + self.tick * dt_ns if realtime else None)
            # the link gets its whole period from the state, even when the emulator is late
            deadline = (
                max(start_ns + (self.tick + 1) * dt_ns, self._published_ns + dt_ns)
                if realtime
                else None
            )
            entry = None
            if self.status in (RobotStatus.READY, RobotStatus.RUNNING):
                entry = self._wait_command(deadline)
                self._link_end_ns = time.perf_counter_ns()
                if entry is None and (self.halt_request is not None or stop.is_set()):
                    continue  # woken by a halt request: brake at the top of the loop
                self._handle(entry, deadline)
            q, qd, qdd = self.last_command
            self.emulator.step(q, qd, qdd)
            if self.status in (RobotStatus.STOPPED, RobotStatus.FINISHED):
                after_stop += 1
                if after_stop > (STOP_TICKS if self.status is RobotStatus.STOPPED else 1):
                    self.tick += 1
                    self._publish_state()
                    return
            if self.status is RobotStatus.READY:
                # tick 0 is repeated until its command arrives, one period after the last one:
                # waiting for the first command never puts the schedule behind
                start_ns = self._published_ns + dt_ns
            else:
                self.tick += 1
            if deadline is not None:
                delay = (start_ns + self.tick * dt_ns - time.perf_counter_ns()) / 1e9
                if delay > 0:
                    time.sleep(delay)

    def _stalled(self) -> bool:
        """This tick's command is to be treated as late (an injected stall)."""
        if self.stall is None or self.status is not RobotStatus.RUNNING:
            return False
        first, count = self.stall
        return first <= self.tick < first + count

    def _handle(self, entry: tuple | None, deadline_ns: int | None = None) -> None:
        stalled = entry is not None and self._stalled()
        if entry is None or stalled:
            if stalled:  # injected: the command is dropped as if it came after its deadline
                entry = None
                self.stalled += 1
            if self.status is RobotStatus.READY:  # tick 0 is published again, up to a limit
                self._ready_repeats += 1
                waited = (
                    self.lockstep_timeout
                    if self.timing == "lockstep"
                    else (self._ready_repeats * self.dt)
                )
                if waited >= self.lockstep_timeout:
                    self._stop(
                        StopReason(
                            "communication", self.tick, f"no first command within {waited:.1f} s"
                        )
                    )
                return
            if self.timing == "lockstep" and not stalled:
                self._stop(
                    StopReason(
                        "communication",
                        self.tick,
                        f"no command for tick {self.tick} within"
                        f" {self.lockstep_timeout:.1f} s (lockstep)",
                    )
                )
                return
            self._extrapolate()
            return
        wire_command, latency_ns, payload, received_ns = entry
        c = wire_command  # plain floats: six joints are too few for NumPy's per-call cost
        stale = self.status is RobotStatus.RUNNING and self._planned_before(c, received_ns)
        if stale:
            # planned before the client could know what the robot executed (docs/wire.md,
            # "Queued commands after a miss"): executed only if it passes the checks against
            # what was executed, else dropped as a late one
            if self.checker.peek(self.tick, c.q, c.qd, c.qdd) is not None:
                self.stale_dropped += 1
                self.alarm(
                    "stale_plan_dropped",
                    f"tick {self.tick}: a command queued before the robot extrapolated fails"
                    " the checks against what it executed: dropped as late",
                )
                self._extrapolate()
                return
        self._ran_stale = self.tick if stale else -1
        self.deadlines.on_tick(True)
        self.latencies_ns.append(latency_ns)
        if deadline_ns is not None and len(self.slack_ns) < MAX_LATENESS_KEPT:
            self.slack_ns.append(deadline_ns - received_ns)  # how early it was there
        if self.status is RobotStatus.READY:
            gap = max(abs(a - b) for a, b in zip(c.q, self.q_command, strict=True))
            if not gap <= FIRST_COMMAND_TOLERANCE:
                self._stop(
                    StopReason(
                        "first_command", self.tick, "first command differs from the current pose"
                    )
                )
                return
            self.status = RobotStatus.RUNNING
        reason = self.checker.check(self.tick, c.q, c.qd, c.qdd)
        if reason is not None:
            self._stop(reason)
            return
        self.q_command = c.q
        self.last_command = (c.q, c.qd, c.qdd)
        self.last_command_tick = self.tick
        self.executed.append(payload)  # the record of what the robot executed, as received
        if wire_command.last:
            self.status = RobotStatus.FINISHED
            log.info("trajectory finished at tick %d", self.tick)

    def _await_fresh(self, entry: tuple[int, bytes, int]) -> bool:
        """Lockstep: whether to wait on for a replacement of this tick's queued command.

        After a departure from the plan, a command planned before it is replaced by a
        client that rejoins (docs/wire.md): with no deadline, the robot gives it up to
        :data:`FRESH_WAIT` to come, from the first time it looks, then runs the queued one
        under the rule for such commands.
        """
        if self._reveal_tick < 0 or self.status is not RobotStatus.RUNNING:
            return False
        _, payload, received_ns = entry
        decoded = wire.decode_command_values(payload)
        if isinstance(decoded, wire.Rejection) or not self._planned_before(decoded, received_ns):
            return False
        now = time.monotonic()
        if self._fresh_wait_tick != self.tick:
            self._fresh_wait_tick, self._fresh_wait_until = self.tick, now + FRESH_WAIT
        return now < self._fresh_wait_until

    def _planned_before(self, command: wire.CommandValues, received_ns: int) -> bool:
        """Whether ``command`` was planned before the robot's last departure from the plan.

        A departure: an extrapolated tick (shown by the next STATE); and, for the command
        right after a tick that ran such a stale command, that tick. Told by the tick of the
        newest STATE its client knew (COMMAND flag ``seen``), else by when it was received.
        """
        if self._reveal_tick < 0:
            return False
        seen = command.seen
        if seen is None:
            return received_ns < self._reveal_ns
        ran_stale = self._ran_stale == self.tick - 1
        return _seen_before(seen, self._reveal_tick) or (
            ran_stale and _seen_before(seen, self.tick - 1)
        )

    def _extrapolate(self) -> None:
        """This tick runs without a command: the deadline policy's extrapolation, or a stop."""
        stop_message = self.deadlines.on_tick(False)
        if stop_message is not None:
            self._stop(StopReason("communication", self.tick, stop_message))
            return
        if len(self.missed_ticks) < MAX_MISSED_REPORTED:
            self.missed_ticks.append(self.tick)
        self.last_command = extrapolate(self.last_command, self.policy.extrapolation, self.dt)
        self.checker.record(self.last_command[0])
        # the next STATE's q_command is what was executed: the extrapolation (docs/wire.md)
        self.q_command = float_list(self.last_command[0])
        self._deviated = True

    def report(self) -> dict:
        """Run statistics for the launcher's summary."""
        return {
            "status": self.status.name.lower(),
            "tick": self.tick,
            "stop_reason": self.stop_reason.as_dict() if self.stop_reason else None,
            "deadline_misses": self.deadlines.total,
            "injected_stall": list(self.stall) if self.stall else None,
            "stalled_commands": self.stalled,
            "stale_plans_dropped": self.stale_dropped,
            "missed_ticks": list(self.missed_ticks),
            "last_command_tick": self.last_command_tick,
            "dt": self.dt,
            "commands_received": self.received,
            "rejected_payloads": self.rejected,
            "stale_commands": self.stale,
            "epoch": self.epoch,
            "alarm_counts": dict(self.alarm_pub.counts),
            "latency_us": percentiles_us(self.latencies_ns),
            "deadline_policy": self.policy.name,
            "queue_ticks": self.queue,
            "early_commands": self.early,
            "overruns": self.overruns,
            "lateness_us": percentiles_us(self.lateness_ns),
            "slack_us": low_percentiles_us(self.slack_ns),
        }

    def close(self) -> None:
        """Undeclare everything."""
        node.undeclare_all(
            [
                self.token,
                self.info_queryable,
                self.queryable,
                self.sub,
                self.state_pub,
                self.state_bundle,
                self.alarm_pub,
            ]
        )


def _seen_before(seen: int, tick: int) -> bool:
    """Whether a COMMAND's ``seen`` (a STATE tick modulo 2^16) is older than ``tick``."""
    behind = (tick - seen) & 0xFFFF
    return 0 < behind < 0x8000


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-robot-sim``."""
    p = node.parser("sas-robot-sim", "PyBullet Smart SiX emulator and controller")
    node.add_zenoh_arguments(p)
    p.add_argument("--timing", default="lockstep", help="lockstep or realtime")
    p.add_argument("--bounds", default="paper", help="bound set of config/bounds.toml")
    p.add_argument("--rate", type=float, default=500.0, help="tick rate [Hz] (default 500)")
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=10.0,
        help="lockstep: stop if no command arrives within this [s]",
    )
    p.add_argument(
        "--deadline-policy",
        default=DEFAULT_DEADLINE_POLICY,
        help=f"realtime: what a missed deadline does, one of {sorted(DEADLINE_POLICIES)}"
        f" (default {DEFAULT_DEADLINE_POLICY}; docs/wire.md)",
    )
    p.add_argument(
        "--queue",
        type=int,
        default=DEFAULT_QUEUE,
        help=f"commands accepted ahead of the current tick [ticks] (default {DEFAULT_QUEUE})",
    )
    p.add_argument(
        "--inject-stall",
        default=None,
        metavar="TICK:COUNT",
        help="fault injection: treat the commands of COUNT ticks from TICK as late",
    )
    p.add_argument("--gui", action="store_true", help="PyBullet GUI instead of DIRECT")
    p.add_argument("--urdf", type=Path, default=None, help="robot model (default config/)")
    args = p.parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    if args.timing not in ("lockstep", "realtime"):
        raise node.NodeError(f"--timing: got {args.timing!r}, allowed: ['lockstep', 'realtime']")
    node.check_rate(args.rate)
    try:
        policy = deadline_policy(args.deadline_policy)
    except ValueError as exc:
        raise node.NodeError(f"--deadline-policy: {exc}") from None
    if not 0 <= args.queue <= 100_000:
        raise node.NodeError(f"--queue: must be in [0, 100000] ticks, got {args.queue}")
    if not args.lockstep_timeout > 0:
        raise node.NodeError(f"--lockstep-timeout: must be > 0, got {args.lockstep_timeout}")
    stall = None
    if args.inject_stall is not None:
        try:
            first, count = (int(x) for x in args.inject_stall.split(":"))
        except ValueError:
            raise node.NodeError(
                f"--inject-stall: expected TICK:COUNT, got {args.inject_stall!r}"
            ) from None
        if first < 1 or not 1 <= count <= 10_000:
            raise node.NodeError(f"--inject-stall: TICK >= 1, COUNT in [1, 10000]: {first}:{count}")
        stall = (first, count)
    bounds, keys = node.bounds_and_keys(args.bounds, args.prefix)
    config = node.zenoh_config(args)
    urdf = args.urdf or urdf_path()
    model = RobotModel(urdf)
    dt = 1.0 / args.rate
    # PyBullet prints a banner when imported: import it only once the arguments are valid
    from robot_sim.core.emulator import EmulatorError, SmartSixEmulator, connect

    try:
        emulator = SmartSixEmulator(
            connect(args.gui), urdf, dt=dt, substeps=max(2, round(dt / 1e-3))
        )
    except EmulatorError as exc:
        raise node.NodeError(str(exc)) from None
    node.realtime_priority(args.rt_priority)
    node.control_path_threads()
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    node.pin_cpus(node.parse_cpus(args.cpus))
    session = node.open_session(config, io_priority=args.io_priority)
    sim = RobotSimNode(
        session,
        keys,
        emulator,
        CommandChecker(model.lower, model.upper, bounds, dt),
        args.timing,
        dt,
        args.lockstep_timeout,
        policy,
        args.queue,
        stall,
    )
    watch = None
    if args.supervised:

        def launcher_lost(reason: str) -> None:
            sim.request_halt(f"supervision: {reason}")
            stop.set()

        watch = node.LauncherWatch(session, keys.alive(node.LAUNCHER), launcher_lost)
    node.freeze_heap()
    log.info(
        "robot_sim up: %s timing, %.0f Hz, bounds %s, deadline policy %s",
        args.timing,
        args.rate,
        args.bounds,
        policy.describe(dt),
    )
    try:
        sim.run(stop)
    finally:
        if watch is not None:
            watch.close()
        sim.close()
        node.close_session(session)
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
