"""The robot node: one tick of the emulated controller after the other.

Each tick it publishes the robot state and takes the joint command for that tick from the
command link (:mod:`robot_sim.shell.commands`); the controller's checks and deadline policy
(:mod:`robot_sim.core.controller`) decide what runs, and the emulator steps. The operator's
queryables are :mod:`robot_sim.shell.control`'s.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from typing import TYPE_CHECKING

import numpy as np
import zenoh

from robot_sim.core.controller import (
    DEADLINE_POLICIES,
    DEFAULT_DEADLINE_POLICY,
    FIRST_COMMAND_TOLERANCE,
    CommandChecker,
    DeadlineCounter,
    DeadlinePolicy,
    StopReason,
    extrapolate,
)
from robot_sim.core.departures import Departures
from robot_sim.shell.commands import CommandLink
from robot_sim.shell.control import RobotControl
from robot_sim.shell.states import MAX_LATENESS_KEPT, StateLink
from sas_base import node, wire
from sas_base.messages import float_list
from sas_base.wire import RobotStatus

if TYPE_CHECKING:
    from robot_sim.core.emulator import SmartSixEmulator

log = logging.getLogger("robot_sim")
NAME = "robot_sim"
STOP_TICKS = 100  # ticks simulated after a stop, while the arm brakes
MAX_MISSED_REPORTED = 100_000  # missed ticks listed in the report (the count is exact)
DEFAULT_QUEUE = 2048  # commands accepted ahead of the current tick [ticks]


class RobotSimNode:
    """The emulator's Zenoh shell: state publisher, command link, control queryables."""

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
        self.latencies_ns: list[int] = []
        self.epoch = 0  # the run epoch: new (random, non-zero) at every reset
        self.started = threading.Event()
        self.departures = Departures()  # the last departure from the plan (a miss)
        self.stale_dropped = 0  # such commands that failed the checks: dropped as late
        self._link_end_ns = 0  # when the loop last stopped waiting for a command
        self.states = StateLink(session, keys, timing, dt)  # one STATE a tick, its record
        self.alarm_pub = node.AlarmPublisher(session, keys.alarm(NAME), NAME, log)
        self.commands = CommandLink(self, session, keys)  # queued by tick, taken at their tick
        self.control = RobotControl(self, session, keys)  # reset, start, halt, report, info
        self.token = session.liveliness().declare_token(keys.alive(NAME))

    def run(self, stop: node.StopFlag) -> None:
        """Tick until stopped by a signal; a motion under way is braked to a stop first."""
        self._stop_flag = stop
        while not stop.is_set():
            self.commands.drain()  # idle: commands are rejected (stale), never left waiting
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
        with self.commands.lock:
            self.commands.lock.notify_all()

    def alarm(self, kind: str, message: str, **extra: object) -> None:
        """Publish an alarm at the current tick (rate-limited per kind) and log it."""
        self.alarm_pub(kind, message, self.tick, **extra)

    def reset(self, q: np.ndarray) -> None:
        """A new motion at ``q`` [rad]: a new epoch, every record and count of its own."""
        commands = self.commands
        with commands.lock:
            commands.queued.clear()  # nothing buffered before the reset may be executed
            epoch = self.epoch
            while epoch in (0, self.epoch):
                epoch = secrets.randbits(63)
            self.epoch = epoch  # commands of any earlier epoch are rejected from now on
            # every counter of the report is the motion's own (the launcher reads it after each)
            commands.rejected = commands.stale = commands.received = 0
            self.stalled = self.stale_dropped = 0
            self.departures.reset()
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
        self.states.restart()
        self.latencies_ns.clear()
        self.slack_ns.clear()
        commands.early = 0
        self.alarm_pub.restart_counts()
        self._ready_repeats = 0
        self.last_command_tick = -1
        self.status = RobotStatus.READY
        log.info("reset at q = %s, epoch %d", np.round(q, 6).tolist(), self.epoch)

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
                self.commands.drain()  # stopped or finished: none is executed, none waits
            self._publish_state(start_ns + self.tick * dt_ns if realtime else None)
            # the link gets its whole period from the state, even when the emulator is late
            deadline = (
                max(start_ns + (self.tick + 1) * dt_ns, self.states.published_ns + dt_ns)
                if realtime
                else None
            )
            entry = None
            if self.status in (RobotStatus.READY, RobotStatus.RUNNING):
                entry = self.commands.wait(deadline)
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
                start_ns = self.states.published_ns + dt_ns
            else:
                self.tick += 1
            if deadline is not None:
                delay = (start_ns + self.tick * dt_ns - time.perf_counter_ns()) / 1e9
                if delay > 0:
                    time.sleep(delay)

    def _publish_state(self, scheduled_ns: int | None = None) -> None:
        """Publish this tick's state; in realtime, measure how late it is on its schedule.

        The lateness is the emulator's own: from its schedule, or from the end of the last wait
        for a command if that ended later (the sync link waits up to a whole period for the
        reply, and the servo step follows it: that delay is the link's, not the emulator's).
        """
        if self.departures.deviated:  # commands already here are dated before this STATE
            self.commands.drain()
        q, qd = self.emulator.measured_lists()  # on floats: no arrays, no message object
        payload = wire.encode_state_values(
            self.tick, self.tick * self.dt, self.status, self.epoch, q, qd, self.q_command
        )
        states = self.states
        published_ns = states.put(payload)
        deviated, self.departures.deviated = self.departures.deviated, False
        if deviated:
            self.departures.revealed(published_ns, self.tick)
        if deviated or self.status is not RobotStatus.RUNNING:  # seen at once
            states.bundle.flush()
        if self.status is not RobotStatus.IDLE:
            states.keep(payload, self.tick)
        if scheduled_ns is not None and self.status is RobotStatus.RUNNING:
            states.measure(scheduled_ns, self._link_end_ns)

    def _stop(self, reason: StopReason) -> None:
        self.status = RobotStatus.STOPPED
        self.stop_reason = reason
        q, _ = self.emulator.measured_lists()
        self.last_command = (q, [0.0] * 6, [0.0] * 6)  # brake to the current position
        self.alarm("controller_stop", reason.message, reason=reason.as_dict())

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
        stale = self.status is RobotStatus.RUNNING and self.departures.planned_before(
            c, received_ns, self.tick
        )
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
        self.departures.ran_stale = self.tick if stale else -1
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

    def await_fresh(self, entry: tuple[int, bytes, int]) -> bool:
        """Lockstep: whether to wait on for a replacement of this tick's queued command.

        While running, after a departure from the plan (:meth:`Departures.await_fresh`).
        """
        if self.status is not RobotStatus.RUNNING:
            return False
        _, payload, received_ns = entry
        return self.departures.await_fresh(payload, received_ns, self.tick)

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
        self.departures.deviated = True

    def close(self) -> None:
        """Undeclare everything."""
        node.undeclare_all(
            [
                self.token,
                self.control.info_queryable,
                self.control.queryable,
                self.commands.sub,
                *self.states.declared(),
                self.alarm_pub,
            ]
        )
