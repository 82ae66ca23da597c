"""The sync link: the strict one-reply-per-cycle link of a real controller.

For each robot state (tick k) the command of tick k, computed up to :data:`SYNC_AHEAD` ticks
ahead and answered from that buffer (``--no-pipeline``: computed on request). The states wait
in a FIFO channel that the compute thread itself blocks on between its cycles, and answers
within the cycle too (its yield point): the reply never waits for the GIL behind the cycle
(in a Zenoh callback it did: 430 µs p50 of a 2 ms tick, measured). A late reply is worthless:
commands go out express, real-time priority, drop.

After a missed deadline the robot executed its extrapolation, not the SAS's command: the
commands from then on are re-based on the executed positions until they rejoin the SAS's own
trajectory (:func:`sas_base.rejoin.rejoin_step`).
"""

from __future__ import annotations

import logging
import os
import threading
from typing import TYPE_CHECKING

import zenoh

from sas_base import wire
from sas_base.wire import RobotStatus
from sas_service.core.hybrid import Planned
from sas_service.shell.sync_rejoin import COMMAND_Q, COMMAND_Q_OFFSET, SYNC_AHEAD, SyncRejoin

if TYPE_CHECKING:
    from sas_service.shell.service import SasServiceNode

log = logging.getLogger("sas_service")
# commands computed up to SYNC_AHEAD ticks before the robot asks, one for each state, right
# after its reply. The compute thread answers the states itself, between its cycles: refills
# in bursts of 20 ticks (10 ms of computing) made a state wait for the end of the cycle under
# way, and a refill at every other state still made one in ten wait (2 cycles in a row,
# measured); one a tick ends long before the next state comes. (No pipeline at all, each
# cycle computed on request, ended runs within a second: the cycle itself, 551 µs p50 a tick
# apart here, was then on the reply's path.) SYNC_AHEAD is defined with the rejoin's buffers.
HOLD_TICKS = 100  # ticks past the last command still answered with its pose at rest
STATE_CHANNEL = 64  # robot states waiting for the compute thread (2.5 ticks' worth of a
# 25-tick pipeline is never reached: it answers one a tick)
WAKE_PERIOD = 0.02  # [s] the compute thread's longest block on the state channel


class SyncLink:
    """The sync link of one SAS service.

    Args:
        service: The service whose commands it answers with.
        session: Its Zenoh session.
        keys: The run's keys.
        pipeline: Compute up to :data:`SYNC_AHEAD` ticks ahead (False: on request).
    """

    name = "sync"
    # a late reply is worthless: drop it, one priority below the states (a burst of commands
    # then never fills the real-time queue that the STATEs, dropped when it is full, go through)
    COMMAND_OPTIONS = dict(
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.DROP,
    )

    def __init__(
        self, service: SasServiceNode, session: zenoh.Session, keys: wire.Keys, pipeline: bool
    ) -> None:
        self.service, self.pipeline = service, pipeline
        cycle = service.cycle
        self.reset()
        # the compute thread blocks on the channel; a local wake-up bounds the block
        self.state_sub = session.declare_subscriber(
            keys.state, zenoh.handlers.FifoChannel(STATE_CHANNEL)
        )
        self._wake_token = os.urandom(16)  # a payload no peer can send
        self._wake_pub = session.declare_publisher(
            keys.state, allowed_destination=zenoh.Locality.SESSION_LOCAL
        )
        self._closing = threading.Event()
        threading.Thread(target=self._wake_loop, name="state-wake", daemon=True).start()
        # and within the cycle, between its stages: a reply never waits for a whole cycle
        cycle.yield_point = self._answer_waiting

    # ------------------------------------------------------------------ the service's calls
    def ahead(self) -> int:
        """How many ticks before the robot asks a command may be computed."""
        return SYNC_AHEAD if self.pipeline else 0

    def reset(self) -> None:
        """A new motion: nothing of the last one's executed history is this one's."""
        s = self.service
        self.rejoin = SyncRejoin(
            s.lock, s.alarm, lambda: s.epoch, s.float_bounds, s.cycle.params.dt
        )
        self._final: tuple[int, float, tuple[float, ...], bool] | None = None  # the last command

    def robot_policy(self, policy: dict) -> None:
        """The robot's deadline policy: the rejoin here follows what the robot executed."""

    def poll(self, next_tick: int | None) -> None:
        """At the top of the compute loop: answer the states waiting."""
        self.serve_states(block=False)

    def wait_for_room(self, next_tick: int) -> bool:
        """Whether the pipeline is full (then wait for the robot's next state)."""
        s = self.service
        with s.lock:  # compute at most `ahead` ticks before the robot asks
            wait = s.requested + self.ahead() < next_tick and s.states.empty()
        if wait:
            self.serve_states(block=True)
        return wait

    def idle(self) -> None:
        """Nothing to compute: answer the robot meanwhile."""
        self.serve_states(block=True)

    def window_ends(self) -> None:
        """The planner's window ends here: nothing to do (the robot asks for each command)."""

    def released(self) -> None:
        """A command held in the hybrid's plan was released: it is answered when asked for."""

    def await_reference(self, runner) -> None:
        """Waiting for a reference: answer the robot; its next state (or a wake-up) ends it."""
        self.serve_states(block=True)

    def after_cycle(self) -> None:
        """After each cycle: a state that came during it is answered now."""
        self.serve_states(block=False)

    def on_state(self, state: wire.RobotState) -> bytes | None:
        """A robot state of this motion (under the lock): the command to answer it with."""
        s = self.service
        payload = None
        if state.status is RobotStatus.RUNNING:
            self.rejoin.note_executed(state.tick, state.q_command)
        if s.robot_running or self._primed():
            payload = s.ready.pop(state.tick, None)
            if payload is None and self._final is not None and state.tick > self._final[0]:
                payload = self._hold(state.tick)
            if s.ready and min(s.ready) < state.tick:  # states the link lost
                for old in [k for k in s.ready if k < state.tick]:
                    del s.ready[old]
        return payload

    def answer(self, tick: int, payload: bytes) -> None:
        """Answer the state of ``tick`` (from the pipeline buffer), re-based if rejoining."""
        s = self.service
        payload = self.rejoin.rebased(tick, payload)
        s.command_pub.put(payload)
        s.bundle.add(payload)

    def last_answered(self) -> bool:
        """Whether the motion's commands are all out: a collection may hold the GIL now.

        The robot still asks for the last ``SYNC_AHEAD`` commands after the last cycle; a
        collection then (a full one takes 10-20 ms) made it miss its last 9 ticks in a
        10-minute run, measured.
        """
        s = self.service
        with s.lock:
            return self._final is None or s.requested >= self._final[0]

    def rejoin_report(self) -> dict:
        """The rejoin's part of ``sas/report``."""
        return self.rejoin.report()

    def send(self, planned: Planned, telemetry: bytes) -> None:
        """Keep one released command until the robot asks (answer now if it has)."""
        s = self.service
        out, tick, last = planned.output, planned.robot_tick, planned.at.last
        payload = wire.encode_command(out.command, s.epoch, last=last, alarm=out.alarm)
        own = COMMAND_Q.unpack_from(payload, COMMAND_Q_OFFSET)
        with s.lock:
            self.rejoin.own_q[tick] = own
            if last:
                self._final = (tick, out.command.t, own, out.alarm)
            requested = s.requested >= tick and (s.robot_running or self._primed())
            first = None
            if not requested:
                s.ready[tick] = payload
                first = self._first_due()
        if requested:
            payload = self.rejoin.rebased(tick, payload)
            s.command_pub.put(payload)  # the robot already asked: answer now
            s.bundle.add(payload)
        if first is not None:
            self.answer(*first)
        s.telemetry_pub.put(telemetry)
        s.bundle.add(telemetry)
        if last:
            s.bundle.flush()

    def declared(self) -> list:
        """What to undeclare at the end."""
        return [self._wake_pub, self.state_sub]

    def stop(self) -> None:
        """Before the end: the wake-up thread stops."""
        self._closing.set()

    # ------------------------------------------------------------------ its own
    def _wake_loop(self) -> None:
        """A local sample on the state channel every WAKE_PERIOD, never sent out.

        The compute thread blocks on the channel while the pipeline is full; with the robot
        stopped no state comes, and this wakes it (for a signal, a new motion, the bundles).
        """
        while not self._closing.wait(WAKE_PERIOD):
            try:
                self._wake_pub.put(self._wake_token)
            except zenoh.ZError:  # the session is closing
                return

    def _answer_waiting(self) -> None:
        """The cycle's yield point: answer the states that came meanwhile."""
        self.serve_states(block=False)

    def serve_states(self, block: bool) -> None:
        """Answer every robot state waiting in the channel (first waiting for one).

        Called by the compute thread only, between its cycles: ``block`` waits for a state (or
        the next wake-up, at most WAKE_PERIOD).
        """
        sub = self.state_sub
        sample = sub.recv() if block else sub.try_recv()
        while sample is not None:
            payload = sample.payload.to_bytes()
            if payload != self._wake_token:
                self.service.state(payload)
            sample = sub.try_recv()

    def _primed(self) -> bool:
        """Whether the first command may go (the robot then starts running).

        Once the buffer is full (or holds the whole motion, or the cycle waits for a reference
        the planner's window does not send yet): the robot, READY, repeats its first state
        until then, and starts with the SAS a full buffer ahead (answered at once, the first
        cycles of a motion made 14 of the 15 misses of a 30-s run, measured).
        """
        s = self.service
        if s.starved:  # a short planner window: the buffer cannot fill before the start
            return True
        return len(s.ready) >= self.ahead() or self._final is not None

    def _first_due(self) -> tuple[int, bytes] | None:
        """The first command, once the buffer is primed, if the robot asked for it (READY).

        A robot in lockstep asks for its first command once and waits; the hybrid releases it
        only after its plan is full, often after that state was seen and left unanswered.
        Under the lock.
        """
        s = self.service
        if s.robot_running or not s.robot_ready or s.requested not in s.ready:
            return None
        if not self._primed():
            return None
        return s.requested, s.ready.pop(s.requested)

    def _hold(self, tick: int) -> bytes | None:
        """The command for a tick past the motion's last one, or None.

        The robot asks for it when it missed the last command (it extrapolated instead, and is
        still running): the last command's pose at rest, flagged last, which the rejoin then
        brings the robot back to within the bounds.
        """
        last_tick, last_t, q, alarm = self._final
        if tick > last_tick + HOLD_TICKS:
            return None  # the robot ran on without it: its own policy stops it
        self.rejoin.own_q[tick] = q
        zeros = [0.0] * 6
        dt = self.service.cycle.params.dt
        t = last_t + (tick - last_tick) * dt
        return wire.encode_command_values(tick, t, self.service.epoch, q, zeros, zeros, True, alarm)
