"""``sas-service``: the SAS between the planner and the robot, over Zenoh.

The SAS output depends only on the reference stream (the planner streams it ahead), not on the
measured state, so commands can be computed before the robot asks. Two link modes
(``docs/wire.md``):

- ``lead`` (default): the command of tick k is published as soon as it is computed, up to
  ``lead`` ticks ahead of the latest robot state; robot_sim queues it by tick. The round trip
  then has ``lead`` ticks of slack instead of one period.
- ``sync``: the strict one-reply-per-cycle link of a real controller: for each robot state
  (tick k) the command of tick k, computed up to ``SYNC_AHEAD`` ticks ahead and answered from
  that buffer (``--no-pipeline``: computed on request). The states wait in a FIFO channel
  that the compute thread itself blocks on between its cycles: the reply never waits for the
  GIL behind the cycle (in a Zenoh callback it did: 430 µs p50 of a 2 ms tick, measured).

Commands go out express, real-time priority, drop; telemetry is bulk. References arrive in a
FIFO channel drained by the compute thread (a bounded number per tick), never in Zenoh's
callback, so a planner's burst cannot delay the control path. The SAS is
switched on or off at run time with a query on ``<prefix>/sas/enabled`` (payload ``on`` or
``off``; no payload reads it); ``<prefix>/sas/report`` answers with statistics.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import queue
import struct
import threading
import time

import numpy as np
import zenoh

from sas_base import node, wire
from sas_base.config import ConfigError, read_scenario, scenario_bounds, urdf_path
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference
from sas_base.reference_checks import ReferenceFault
from sas_base.rejoin import rejoin_step
from sas_base.wire import MessageType, RobotStatus
from sas_service.core.config import sas_params
from sas_service.core.cycle import SasCycle, SasState
from sas_service.core.hybrid import HybridRunner, Planned
from sas_service.core.modes import SAS_MODES, enabled, mode_params
from sas_service.shell.intake import ReferenceIntake, stop_reason
from sas_service.shell.lead_rejoin import FIRST_REPLACED, LeadRejoin
from sas_service.shell.telemetry import telemetry_payload

log = logging.getLogger("sas_service")
NAME = "sas_service"
LINKS = ("lead", "sync")
DEFAULT_LEAD = wire.DEFAULT_LEAD  # lead link: ticks computed ahead of the robot's latest state
REFERENCE_CHANNEL = 1 << 15  # references buffered before Zenoh applies back-pressure
STATE_RING = 16  # lead link: robot state bundles kept between two polls (the newest ones)
PREFILL_MAX = 5.0  # [s] lead link: the first commands are held back at most this long (the
# robot waits 10 s for its first command): a start on a short queue, with the CPU busy with
# the start of every node, ended runs within a second (measured)
LEAD_BATCH_DIVISOR = 20  # lead link: bursts of at most lead / 20 ticks (25 at the default lead)
RECORD_CHUNK = 150  # payloads per answer to a record query (under 64 KiB of JSON)
REFERENCE_POLLS_PER_TICK = 4  # lead link: the shortest pause is a quarter tick
MAX_DUE_WAITS = 100_000  # reference ticks whose due waits are kept (a flood cannot grow more)
DUE_WAITS_REPORTED = 20  # the earliest ones reported by sas/report
FIRST_COMMAND_GRACE = 1.0  # [s] a wait for the first command's references is due after it
GAP_TICKS = 25  # a reference this many ticks past a missing one has arrived: it will not come
PLANNER_CONFIRM = 0.5  # [s] to confirm that the planner's token has gone
DRAIN_PER_TICK = 4  # references decoded per computed tick (all, when the one needed is missing)
FAR_DROPS_PER_DRAIN = 2000  # references beyond the window dropped per drain at most (~2 ms)
# sync link: commands computed up to SYNC_AHEAD ticks before the robot asks, one for each
# state, right after its reply. The compute thread answers the states itself, between its
# cycles: refills in bursts of 20 ticks (10 ms of computing) made a state wait for the end of
# the cycle under way, and a refill at every other state still made one in ten wait (2 cycles
# in a row, measured); one a tick ends long before the next state comes. (No pipeline at all,
# each cycle computed on request, ended runs within a second: the cycle itself, 551 µs p50 a
# tick apart here, was then on the reply's path.)
REBASED_REPORTED = 100_000  # re-based ticks listed in the report (the count is exact)
COMMAND_Q_OFFSET = wire.HEADER.size + 12  # [bytes] q of a COMMAND: after flags and epoch
_COMMAND_Q = struct.Struct("<6d")
REJOIN_TOLERANCE = 1e-9  # [rad] a q_command farther than this from the one sent: extrapolated
SYNC_AHEAD = 25
HOLD_TICKS = 100  # sync link: ticks past the last command still answered with its pose at rest
STATE_CHANNEL = 64  # sync link: robot states waiting for the compute thread (2.5 ticks' worth
# of a 25-tick pipeline is never reached: it answers one a tick)
WAKE_PERIOD = 0.02  # [s] sync link: the compute thread's longest block on the state channel


class SasServiceNode:
    """Zenoh shell of the SAS core."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: wire.Keys,
        cycle: SasCycle,
        reference_timeout: float,
        pipeline: bool = True,
        link: str = "lead",
        lead: int = DEFAULT_LEAD,
    ) -> None:
        self.session, self.keys, self.cycle = session, keys, cycle
        jb = cycle.params.joint_bounds  # the rejoin's bounds, as floats (its reply path)
        self._rate_bounds = (jb.qd_lower.tolist(), jb.qd_upper.tolist())
        self._acceleration_bounds = (jb.qdd_lower.tolist(), jb.qdd_upper.tolist())
        self.reference_timeout = reference_timeout
        self.pipeline = pipeline
        self.link, self.lead = link, lead
        self.burst = max(1, lead // LEAD_BATCH_DIVISOR)  # lead link: ticks per burst
        self.ready: dict[int, bytes] = {}  # computed commands not yet requested
        self.requested = -1  # latest tick the robot asked for
        self.references: dict[int, tuple[CartesianReference, bool]] = {}
        self.intake = ReferenceIntake(cycle.params.dt)  # each reference checked as it enters
        self._lowest = 0  # no reference kept is older than this tick
        self.last_tick: int | None = None  # of the path, once its last reference arrived
        self.states: queue.Queue[wire.RobotState] = queue.Queue()
        self.rejected = 0
        self.cycles = 0
        self.late_references = 0
        self.duplicate_references = 0
        self.far_references = 0  # beyond wire.MAX_REFERENCES_AHEAD of the cursor: dropped
        # the window rule, measured: reference tick → how often the SAS waited for it while
        # the robot was running with no command left beyond its current tick (docs/wire.md)
        self.due_waits: dict[int, int] = {}
        self.robot_running = False
        self.robot_ready = False
        self.robot_realtime = False  # the robot's ticks follow the clock (robot/info "timing")
        self._timing: str | None = None
        self._requested_at = 0.0  # [s] monotonic, when the latest robot tick was seen
        self._prefill_until = 0.0  # lead link: hold the first commands back until then [s]
        self._prefilled = False  # lead link: the first commands are out
        self._telemetry_held: list[bytes] = []  # lead link: published with the commands
        self.received_references: list[bytes] = []  # the record of this motion's references
        self.sent_telemetry: list[bytes] = []  # and of its telemetry
        self.runner: HybridRunner | None = None  # the motion under way's SAS state and plan
        self._collecting = True  # the garbage collector is on (off during a motion)
        self._starved = False  # the cycle waits for a reference that has not come
        self.halt: dict | None = None  # why the current motion's controlled stop started
        self.epoch = 0  # the run epoch of the motion under way (from its READY state)
        self._new_epoch = 0
        self._lock = threading.Condition()
        self._lead_wake = threading.Event()  # lead link: a state bundle came
        self.lead_rejoin = LeadRejoin(
            cycle.limits, self._rate_bounds, self._acceleration_bounds, cycle.params.dt
        )
        self._command_meta: dict[int, tuple[float, bool, bool]] = {}  # lead: tick → t, last, alarm
        # sync link, rejoin after a missed deadline (sas_base.rejoin): what the robot executed
        # at the last two ticks (each STATE's q_command), what this node sent per tick
        self._reset_rejoin()
        # lead: commands go out in bursts (the first `lead`, a catch-up): a dropped one would be
        # a missed tick, so they are never dropped; sync: a late reply is worthless, drop it
        # and one priority below the states: a burst of commands then never fills the
        # real-time queue that the STATEs (dropped, never queued, when it is full) go through
        lead_link = link == "lead"
        control = dict(
            # lead: a burst of commands is put at once; without express Zenoh packs it into a
            # few batches (one write, one wake-up of each reader) instead of one message each
            express=not lead_link,
            priority=zenoh.Priority.INTERACTIVE_HIGH if lead_link else zenoh.Priority.REAL_TIME,
            congestion_control=(
                zenoh.CongestionControl.BLOCK if lead_link else zenoh.CongestionControl.DROP
            ),
        )
        self.command_pub = session.declare_publisher(keys.command, **control)
        self.telemetry_pub = session.declare_publisher(
            keys.telemetry,
            priority=zenoh.Priority.DATA,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        # the observers' copy of the commands and telemetry as sent (monitor): bundled, bulk
        self.bundle = node.BundlePublisher(session, keys.sas_bundle)
        self.alarm_pub = node.AlarmPublisher(session, keys.alarm(NAME), NAME, log)
        self.reference_sub = session.declare_subscriber(
            keys.reference, zenoh.handlers.FifoChannel(REFERENCE_CHANNEL)
        )
        # lead: states only pace the computation, read by the compute thread from rings. Once
        # the robot is seen to send state bundles (robot_sim does: about 20 a second, a change
        # of status such as a reset's READY at once), the per-tick subscription is dropped:
        # robot_sim's per-tick STATE then stays in its process (500 sends a second fewer, and
        # as many wake-ups here). A robot that only sends per-tick STATEs (docs/wire.md) is
        # followed on those. sync: each state is answered at once, from its callback
        self.bundle_sub = None
        if lead_link:
            ring = zenoh.handlers.RingChannel
            self.state_sub = session.declare_subscriber(keys.state, ring(STATE_RING))
            self.bundle_sub = session.declare_subscriber(keys.state_bundle, ring(STATE_RING))
            # a bundle wakes the compute thread: robot_sim sends one at once when it leaves
            # the plan (a miss), and the replacements must be there within FIRST_REPLACED ticks
            self._bundle_wake = session.declare_subscriber(
                keys.state_bundle, lambda _sample: self._lead_wake.set()
            )
        else:  # the compute thread blocks on the channel; a local wake-up bounds the block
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
        self.subs = [self.reference_sub, self.state_sub]
        if self.bundle_sub is not None:
            self.subs += [self.bundle_sub, self._bundle_wake]
        self.queryables = [
            session.declare_queryable(keys.sas_enabled, self._on_enabled),
            session.declare_queryable(f"{keys.prefix}/sas/report", self._on_report),
            session.declare_queryable(keys.sas_info, self._on_info),
            session.declare_queryable(keys.sas_record, self._on_record),
        ]
        # the planner's token: once it has gone (confirmed), a reference still missing will
        # not come, and the motion stops at once rather than after the reference timeout
        self.planner_gone = False
        self.subs.append(
            session.liveliness().declare_subscriber(
                keys.alive("planner"), self._on_planner, history=True
            )
        )
        self.token = session.liveliness().declare_token(keys.alive(NAME))
        # the robot's timing, for the window rule's due waits: asked once, off the cycle's
        # thread (a motion never waits for it; until it is known the robot counts as lockstep)
        threading.Thread(target=self._learn_timing, name="robot-timing", daemon=True).start()

    def _learn_timing(self) -> None:
        for _ in range(60):
            timing = self._robot_timing()
            if timing is not None:
                self._timing = timing
                self.robot_realtime = timing == "realtime"
                log.info("the robot's timing: %s", timing)
                return
            time.sleep(0.5)

    def _on_planner(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.planner_gone = False
            return
        try:  # a DELETE of a token still alive has been seen under load: ask before believing
            replies = self.session.liveliness().get(
                self.keys.alive("planner"), timeout=PLANNER_CONFIRM
            )
            alive = any(reply.ok is not None for reply in replies)
        except zenoh.ZError:
            alive = False
        if not alive:
            self.planner_gone = True
            log.info("the planner's liveliness token went away")

    def alarm(self, kind: str, message: str, tick: int = -1) -> None:
        """Publish an alarm (rate-limited per kind) and log it."""
        self.alarm_pub(kind, message, tick)

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.alarm("rejected_payload", reason)

    def _drain_references(self, limit: int) -> int:
        """Decode up to ``limit`` references waiting in the channel; how many there were."""
        count = dropped = 0
        cursor = self.runner.oldest_kept if self.runner is not None else 0
        beyond = cursor + wire.MAX_REFERENCES_AHEAD  # the last tick the window may reach
        while count < limit:
            sample = self.reference_sub.try_recv()
            if sample is None:
                break
            payload = sample.payload.to_bytes()
            # beyond the window the contract allows: dropped by its header, not decoded (a
            # flood of them then drains at about a microsecond each, and holds no memory)
            ahead = wire.peek_tick(payload, MessageType.REFERENCE)
            if ahead is not None and ahead > beyond:
                self.far_references += 1
                self.alarm(
                    "reference_beyond_window",
                    f"reference of tick {ahead}: {ahead - cursor} ticks beyond the SAS's tick"
                    f" {cursor}, more than the {wire.MAX_REFERENCES_AHEAD} a planner's window"
                    " may be: dropped",
                    cursor,
                )
                dropped += 1
                if dropped >= FAR_DROPS_PER_DRAIN:  # a bounded time per call, flood or not
                    break
                continue
            count += 1
            decoded = wire.decode_reference(payload)
            if isinstance(decoded, wire.Rejection):
                self._reject(decoded.reason)
                if decoded.tick is not None:  # a body that failed: the motion stops before it
                    self.intake.reject(decoded.tick, decoded.reason)
                continue
            tick = decoded.reference.tick
            if tick in self.references:
                self.duplicate_references += 1
                continue  # the first one of a tick is kept
            self.intake.add(decoded.reference)
            self.references[tick] = (decoded.reference, decoded.last)
            self._lowest = min(self._lowest, tick)
            self.received_references.append(payload)
            if decoded.last:
                self.last_tick = tick
        return count + dropped

    def _wake_loop(self) -> None:
        """Sync link: a local sample on the state channel every WAKE_PERIOD, never sent out.

        The compute thread blocks on the channel while the pipeline is full; with the robot
        stopped no state comes, and this wakes it (for a signal, a new motion, the bundles).
        """
        while not self._closing.wait(WAKE_PERIOD):
            try:
                self._wake_pub.put(self._wake_token)
            except zenoh.ZError:  # the session is closing
                return

    def _answer_waiting(self) -> None:
        """The cycle's yield point (sync link): answer the states that came meanwhile."""
        self._serve_states(block=False)

    def _serve_states(self, block: bool) -> None:
        """Sync link: answer every robot state waiting in the channel (first waiting for one).

        Called by the compute thread only, between its cycles: ``block`` waits for a state (or
        the next wake-up, at most WAKE_PERIOD).
        """
        sub = self.state_sub
        sample = sub.recv() if block else sub.try_recv()
        while sample is not None:
            payload = sample.payload.to_bytes()
            if payload != self._wake_token:
                self._state(payload)
            sample = sub.try_recv()

    def _poll_states(self) -> None:
        """Lead link: the newest of the states waiting in the ring channels.

        Only the newest is decoded: the SAS needs the robot's latest tick, and a reset's READY
        states repeat until the SAS answers them, so none is lost by skipping older ones. The
        older ones are checked (:func:`wire.peek_state`), so a malformed one is still counted,
        and so is a malformed bundle or one carrying anything but states. The first bundle
        ends the per-tick subscription (see the constructor).
        """
        bundled: list[bytes] = []
        while self.bundle_sub is not None and (sample := self.bundle_sub.try_recv()) is not None:
            parts, rejected = wire.split_bundle(sample.payload.to_bytes(), wire.STATE_BUNDLE_KINDS)
            for reason in rejected:
                self._reject(reason)
            bundled += parts.get(MessageType.STATE, [])
        single: list[bytes] = []
        if self.state_sub is not None:
            while (sample := self.state_sub.try_recv()) is not None:
                single.append(sample.payload.to_bytes())
            if bundled:  # the robot sends bundles: its per-tick states are not needed
                self.subs.remove(self.state_sub)
                node.undeclare_all([self.state_sub])
                self.state_sub = None
                log.info("following the robot's tick on its state bundles")
        if self.link == "lead" and self.robot_running:
            self._follow_executed(bundled + single)
        for states in (bundled, single):
            for older in states[:-1]:
                checked = wire.peek_state(older)
                if isinstance(checked, wire.Rejection):
                    self._reject(checked.reason)
            if states:
                self._state(states[-1])

    def _state(self, payload: bytes) -> None:
        decoded = wire.decode_state(payload)
        if isinstance(decoded, wire.Rejection):
            self._reject(decoded.reason)
            return
        if decoded.status not in (RobotStatus.READY, RobotStatus.RUNNING):
            return
        with self._lock:
            if decoded.epoch != self._new_epoch:
                if decoded.status is RobotStatus.READY:  # a reset: the main thread starts over
                    self._new_epoch = decoded.epoch
                    self.states.put(decoded)
                return  # a motion of another epoch, already under way: not ours to answer
            if decoded.epoch != self.epoch:
                return  # the new motion is being set up by the main thread
            if decoded.tick > self.requested:
                self._requested_at = time.monotonic()
            self.requested = max(self.requested, decoded.tick)
            self.robot_running = decoded.status is RobotStatus.RUNNING
            self.robot_ready = decoded.status is RobotStatus.READY
            payload = None
            if self.link == "sync" and decoded.status is RobotStatus.RUNNING:
                self._note_executed(decoded.tick, decoded.q_command)
            if self.link == "sync" and (self.robot_running or self._primed()):
                payload = self.ready.pop(decoded.tick, None)
                if payload is None and self._final is not None and decoded.tick > self._final[0]:
                    payload = self._hold(decoded.tick)
                if self.ready and min(self.ready) < decoded.tick:  # states the link lost
                    for old in [k for k in self.ready if k < decoded.tick]:
                        del self.ready[old]
            self._lock.notify_all()
        if payload is not None:
            payload = self._rebased(decoded.tick, payload)
            self.command_pub.put(payload)  # answered from the pipeline buffer
            self.bundle.add(payload)

    def _primed(self) -> bool:
        """Sync link: whether the first command may go (the robot then starts running).

        Once the buffer is full (or holds the whole motion, or the cycle waits for a reference
        the planner's window does not send yet): the robot, READY, repeats its
        first state until then, and starts with the SAS a full buffer ahead (answered at once,
        the first cycles of a motion made 14 of the 15 misses of a 30-s run, measured).
        """
        if self._starved:  # a short planner window: the buffer cannot fill before the start
            return True
        return len(self.ready) >= self._ahead() or self._final is not None

    def _hold(self, tick: int) -> bytes | None:
        """Sync link: the command for a tick past the motion's last one, or None.

        The robot asks for it when it missed the last command (it extrapolated instead, and is
        still running): the last command's pose at rest, flagged last, which the rejoin then
        brings the robot back to within the bounds.
        """
        last_tick, last_t, q, alarm = self._final
        if tick > last_tick + HOLD_TICKS:
            return None  # the robot ran on without it: its own policy stops it
        self._own_q[tick] = q
        zeros = [0.0] * 6
        dt = self.cycle.params.dt
        t = last_t + (tick - last_tick) * dt
        return wire.encode_command_values(tick, t, self.epoch, q, zeros, zeros, True, alarm)

    def _reset_rejoin(self) -> None:
        """A new motion: nothing of the last one's executed history is this one's."""
        self.lead_rejoin.reset()
        self._command_meta = {}
        self._executed: list[tuple[int, list[float]]] = []  # (tick, q) executed, last two
        self._sent_q: dict[int, tuple[float, ...]] = {}  # tick → q sent (the last few)
        # tick → q as computed (before any re-basing), from the oldest the rejoin may need on
        self._own_q: dict[int, tuple[float, ...]] = {}
        self._final: tuple[int, float, tuple[float, ...], bool] | None = None  # the last command
        self._rejoining = False
        self.rejoins = 0  # episodes: the robot executed an extrapolation, the SAS rejoined
        self.rejoin_ticks = 0  # commands re-based on the executed positions
        self.rejoin_infeasible = 0  # re-based commands that could not keep a rate bound
        self.rebased_ticks: list[int] = []  # the ticks of those commands (for the launcher)

    def _note_executed(self, tick: int, q_command: np.ndarray) -> None:
        """Sync link, under the lock: the STATE of ``tick`` says what ran at ``tick`` - 1.

        A q_command that is not what this node sent for that tick (or nothing was sent in
        time) is the controller's extrapolation of a missed deadline: the commands from now
        on are re-based on the executed positions until they rejoin the SAS's own
        (:meth:`_rebased`).
        """
        if self._executed and self._executed[-1][0] == tick - 1:
            return  # the same state again
        executed = q_command.tolist()  # floats: the reply path has no time for small arrays
        self._executed = [*self._executed[-1:], (tick - 1, executed)]  # replaced, not mutated
        sent = self._sent_q.get(tick - 1)
        if sent is None or any(
            abs(a - b) > REJOIN_TOLERANCE for a, b in zip(sent, executed, strict=True)
        ):
            if not self._rejoining and tick > 1:
                self.rejoins += 1
                log.info("tick %d: the robot executed an extrapolation: rejoining", tick - 1)
            self._rejoining = tick > 1

    def _rebased(self, tick: int, payload: bytes) -> bytes:
        """Sync link: the command of ``tick``, re-based on what the robot executed if needed.

        After a missed deadline the robot executed its extrapolation, not the SAS's command:
        :func:`sas_base.rejoin.rejoin_step` brings the commands back onto the SAS's trajectory
        with backward differences inside the bounds, against the executed positions.
        """
        with self._lock:
            history = self._executed if self._rejoining else None
            if history is None:  # the usual reply: sent as computed
                self._remember_sent(tick, payload)
                return payload
        if len(history) == 2 and [t for t, _ in history] == [tick - 2, tick - 1]:
            decoded = wire.decode_command_values(payload)
            if not isinstance(decoded, wire.Rejection):
                payload = self._rejoin(tick, decoded, history[-1][1], history[-2][1])
        with self._lock:
            self._remember_sent(tick, payload)
        return payload

    def _remember_sent(self, tick: int, payload: bytes) -> None:
        """Under the lock: the q of the command sent for ``tick``, read off its bytes."""
        self._sent_q[tick] = _COMMAND_Q.unpack_from(payload, COMMAND_Q_OFFSET)
        if len(self._sent_q) > 8:  # the last few are enough (ticks may be skipped)
            for old in sorted(self._sent_q)[:-4]:
                del self._sent_q[old]
        if len(self._own_q) > 2 * SYNC_AHEAD + 8:  # computed ahead: keep the last two sent on
            self._own_q = {t: q for t, q in self._own_q.items() if t >= tick - 2}

    def _own(self, tick: int, decoded: wire.CommandValues, back: int) -> tuple[float, ...]:
        """The SAS's own q [rad] of ``tick`` - ``back``, as computed (before any re-basing).

        From the backward differences of ``decoded`` (the command of ``tick``) if not kept.
        """
        own = self._own_q.get(tick - back)
        if own is not None:
            return own
        dt = self.cycle.params.dt
        q1 = [q - v * dt for q, v in zip(decoded.q, decoded.qd, strict=True)]
        if back == 1:
            return tuple(q1)
        return tuple(
            q - (v - a * dt) * dt for q, v, a in zip(q1, decoded.qd, decoded.qdd, strict=True)
        )

    def _rejoin(
        self, tick: int, decoded: wire.CommandValues, q_prev: list[float], q_prev2: list[float]
    ) -> bytes:
        """One re-based command (see :meth:`_rebased`)."""
        out = rejoin_step(
            q_prev,
            q_prev2,
            decoded.q,
            self._own(tick, decoded, 1),
            self._own(tick, decoded, 2),
            self._rate_bounds,
            self._acceleration_bounds,
            self.cycle.params.dt,
        )
        self.rejoin_ticks += 1
        if len(self.rebased_ticks) < REBASED_REPORTED:
            self.rebased_ticks.append(tick)
        if not out.feasible:
            self.rejoin_infeasible += 1
            self.alarm(
                "rejoin_infeasible",
                f"tick {tick}: after a missed deadline no command keeps the velocity bounds",
                tick,
            )
        if out.joined:
            with self._lock:
                self._rejoining = False
            log.info("tick %d: rejoined the SAS's trajectory", tick)
        return wire.encode_command_values(
            tick, decoded.t, self.epoch, out.q, out.qd, out.qdd, decoded.last, decoded.alarm
        )

    def _on_enabled(self, query: zenoh.Query) -> None:
        node.answer_query(query, self._enabled)

    def _enabled(self, payload: bytes) -> dict:
        """``on`` or ``off`` switches the SAS (exactly these bytes); no payload reads it."""
        if payload in (b"on", b"off"):
            self.cycle.enabled = payload == b"on"
            log.info("SAS switched %s", payload.decode())
        elif payload:
            shown = payload[:40].decode(errors="replace")
            return {"ok": False, "error": f"expected 'on' or 'off', got {shown!r}"}
        return {"ok": True, "enabled": self.cycle.enabled}

    def _on_report(self, query: zenoh.Query) -> None:
        node.answer_query(query, self._report)

    def _on_record(self, query: zenoh.Query) -> None:
        node.answer_query(query, self._record)

    def _record(self, payload: bytes) -> dict:
        """This motion's ``references`` (as received, first of each tick) or ``telemetry``."""
        request = wire.decode_json(payload) if payload else {}
        if isinstance(request, wire.Rejection):
            return {"ok": False, "error": request.reason}
        records = {"references": self.received_references, "telemetry": self.sent_telemetry}
        return node.record_answer(records, request, RECORD_CHUNK)

    def _on_info(self, query: zenoh.Query) -> None:
        node.answer_query(query, lambda _payload: self.info())

    def info(self) -> dict:
        """The window rules a planner must keep (``<prefix>/sas/info``), at any time."""
        modifier = self.cycle.params.modifier
        ahead = self._ahead()
        return {
            "ok": True,
            "contract": wire.VERSION,
            "dt": self.cycle.params.dt,
            "link": self.link,
            "lead_ticks": ahead,
            "preview_ticks": max(modifier.preview, default=0),
            "reference_timeout_s": self.reference_timeout,
            "window": {
                "min_ticks": 1 + max(modifier.preview, default=0),
                "best_ticks": ahead + 1 + max(modifier.preview, default=0) + self._plan_ticks(),
                "max_ticks": None,
                "counted_from": "the tick of the latest robot STATE",
            },
            "enabled": self.cycle.enabled,
            "time_scaling": self._time_scaling(),
        }

    def _plan_ticks(self) -> int:
        """How far the hybrid plans ahead of the commands it releases (0: off)."""
        hybrid = self.cycle.params.time_scaling
        return hybrid.plan_ticks if hybrid.enabled else 0

    def _time_scaling(self) -> dict:
        """The hybrid's part of ``sas/info``: whether it is on, and the reference cursor."""
        hybrid = self.cycle.params.time_scaling
        runner = self.runner
        clock = runner.playback.clock if runner is not None else None
        return {
            "enabled": hybrid.enabled,
            "plan_ticks": self._plan_ticks(),
            "max_deviation_deg": hybrid.max_deviation_deg,
            # the oldest reference tick the SAS still needs: a planner's window counts from
            # it when the hybrid plays the path slower than the robot's tick
            "reference_cursor": runner.oldest_kept if runner is not None else 0,
            "s_ticks": clock.s if clock is not None else 0.0,
            "rate": clock.rate if clock is not None else 1.0,
        }

    def _report(self, _payload: bytes) -> dict:
        return {
            "ok": True,
            "enabled": self.cycle.enabled,
            "cycles": self.cycles,
            "rejected_payloads": self.rejected,
            "late_references": self.late_references,
            "duplicate_references": self.duplicate_references,
            "far_references": self.far_references,
            "reference_faults": len(self.intake.faults),
            "due_waits": sum(self.due_waits.values()),
            "due_wait_ticks": sorted(self.due_waits)[:DUE_WAITS_REPORTED],
            "link": self.link,
            "lead_ticks": self.lead if self.link == "lead" else 0,
            "epoch": self.epoch,
            "alarm_counts": dict(self.alarm_pub.counts),
            "halt": self.halt,
            "rejoin": {
                "episodes": self.rejoins + self.lead_rejoin.counts.episodes,
                "ticks": self.rejoin_ticks + self.lead_rejoin.counts.ticks,
                "infeasible": self.rejoin_infeasible + self.lead_rejoin.counts.infeasible,
                # capped where they grow
                "rebased_ticks": list(self.rebased_ticks) + list(self.lead_rejoin.rebased),
                "rounds": self.lead_rejoin.counts.rounds,  # lead link: replacement plans sent
            },
        }

    def _robot_timing(self) -> str | None:
        """The robot's ``timing`` (lockstep or realtime), from its ``robot/info``; None: unknown."""
        try:
            for reply in self.session.get(self.keys.robot_info, timeout=1.0):
                if reply.ok is not None:
                    info = wire.decode_json(reply.ok.payload.to_bytes())
                    if not isinstance(info, wire.Rejection):
                        timing = info.get("timing")
                        policy = info.get("deadline_policy")
                        if isinstance(policy, dict) and policy.get("extrapolation") in (
                            "acceleration",
                            "velocity",
                        ):
                            self.lead_rejoin.extrapolation = policy["extrapolation"]
                        return timing if timing in ("lockstep", "realtime") else None
        except zenoh.ZError as exc:
            log.warning("could not ask %s for the robot's timing: %s", self.keys.robot_info, exc)
        return None

    def _fault(self, runner: HybridRunner) -> ReferenceFault | None:
        """The first reference fault within what the next cycle needs (None: none)."""
        needed = runner.needed(self.last_tick)
        return self.intake.first_fault(max(needed)) if needed else None

    def _missing(self, runner: HybridRunner, timed_out: bool) -> ReferenceFault | None:
        """A reference the next cycle needs that will not come (None: it may yet).

        It will not when the planner's token has gone, when a reference :data:`GAP_TICKS` or
        more later has arrived (one planner's stream arrives in order: a gap), or after the
        reference timeout. Only with references to stop from (the robot is moving).
        """
        if not self.references:
            return None
        missing = [t for t in runner.needed(self.last_tick) if t not in self.references]
        if not missing:
            return None
        tick, newest = missing[0], max(self.references)
        if self.planner_gone:
            why = "the planner's liveliness token went away"
        elif newest >= tick + GAP_TICKS:
            why = f"a gap in the planner's stream (tick {newest} arrived)"
        elif timed_out:  # the window never reached it: a due wait too, robot running or not
            why = f"not there after {self.reference_timeout:g} s"
            self.due_waits[tick] = self.due_waits.get(tick, 0) + 1
        else:
            return None
        return self.intake.missing(tick, newest, why)

    def _references(
        self, runner: HybridRunner, stop: node.StopFlag
    ) -> tuple[dict[int, CartesianReference], ReferenceFault | None] | None:
        """The references the runner's next cycle needs, by tick, and a fault among them.

        Those are the reference at the path time s (and the next one, between two ticks)
        and the later ones the SAS previews (``[modifier] preview``), as ``simulate`` has
        them: the planner's window must reach that far ahead of the path time s (which the
        telemetry carries; s falls behind the robot's tick when the hybrid slows down).
        A reference up to the last one needed that failed its checks (:class:`ReferenceIntake`)
        is returned instead of waiting for the rest: the cycle starts a controlled stop.
        None: not in time.
        """
        deadline = time.monotonic() + self.reference_timeout
        dt = self.cycle.params.dt

        def ready() -> bool:
            if self._fault(runner) is not None:
                return True
            return all(t in self.references for t in runner.needed(self.last_tick))

        def hopeless(timed_out: bool = False) -> bool:
            return self._missing(runner, timed_out) is not None  # kept as a fault: ready

        def robot_out() -> bool:
            """Whether the robot has no command queued past its current tick."""
            tick = self.requested
            if self.robot_realtime:  # it moved on since its latest state was seen here
                tick += int((time.monotonic() - self._requested_at) / dt)
            return self.robot_running and runner.released_until <= tick + 1

        def due() -> None:
            """Count a wait the robot notices: it runs and has no command queued ahead."""
            missing = [t for t in runner.needed(self.last_tick) if t not in self.references]
            if missing and len(self.due_waits) < MAX_DUE_WAITS:
                self.due_waits[missing[0]] = self.due_waits.get(missing[0], 0) + 1

        self._drain_references(DRAIN_PER_TICK)
        if not ready() and self.link == "lead" and self.ready:
            self._prefilled = True  # the planner's window ends here: start the robot on what
            self._flush()  # there is
        # missing: drain all there is, then poll. With a lead the command is not due for many
        # ticks: the pause is a share of that slack (a 50 µs doubling pause cost 200-360 µs of
        # CPU per tick in the stack, measured); the sync link answers the robot meanwhile and
        # looks again at each of its states
        release_at = time.monotonic() + 2 * dt
        waited_due = False
        started = time.monotonic()
        self._starved = not ready()
        while not ready() and not stop.is_set():
            # a robot waiting for its first command (READY, nothing sent) notices a wait too,
            # once it outlasts the start-up's own latencies
            first = self.robot_ready and runner.released_until == 0
            if not waited_due and (
                robot_out() or (first and time.monotonic() - started > FIRST_COMMAND_GRACE)
            ):
                due()
                waited_due = True
            if self._drain_references(DRAIN_PER_TICK):
                continue  # the channel is in tick order: the one needed comes soon
            now = time.monotonic()
            if hopeless(timed_out=now >= deadline) or now >= deadline:
                break
            if runner.pending and now >= release_at:
                # the planner's window ends inside the hybrid's plan: release the oldest held
                # command, so that the robot (and with it the window) moves on
                for planned in runner.release(1):
                    self._compute(planned)
                if self.link == "lead":
                    self._prefilled = True
                    self._flush()
                release_at = now + dt
                continue
            if self.link == "lead":  # the planner streams one a tick: wait for a few
                self._poll_states()
                self._lead_sleep(self._lead_pause(runner.released_until))
            else:  # answer the robot meanwhile; its next state (or a wake-up) ends the wait
                self._serve_states(block=True)
        if not ready():
            return None
        ticks = runner.needed(self.last_tick)  # once: the fault's horizon and the references
        fault = self.intake.first_fault(max(ticks)) if ticks else None
        if fault is not None:
            if not self.references:
                return None  # nothing to stop from yet
            lowest = min(self.references)
            return {lowest: self.references[lowest][0]}, fault
        with self._lock:
            needed = {t: self.references[t][0] for t in ticks}
            keep = runner.oldest_kept  # a replay may go back there
            if self._lowest < keep:  # only then can one be older: no scan of the window a tick
                if keep - self._lowest <= len(self.references):  # by tick: usually one or two
                    for old in range(self._lowest, keep):
                        self.references.pop(old, None)
                else:
                    for old in [k for k in self.references if k < keep]:
                        del self.references[old]
                self._lowest = keep
        return needed, None

    def run(self, stop: node.StopFlag) -> None:
        """Compute commands tick by tick until stopped."""
        next_tick = None
        while not stop.is_set():
            self.bundle.poll()  # what the observers have not seen goes out within 50 ms
            if self.link == "lead" and (
                next_tick is None
                or self.requested + self.lead < next_tick
                or next_tick % self.burst == 0
                or self._lead_wake.is_set()
            ):  # once a burst: the robot's tick as last seen only holds the lead back
                self._poll_states()
            elif self.link == "sync":
                self._serve_states(block=False)
            try:  # a new motion (robot reset): start over from its pose
                state = self.states.get_nowait()
                self.runner = HybridRunner(self.cycle, SasState.initial(state.q_command), 0)
                self.halt = None
                self.due_waits = {}
                self.robot_running = False
                self.robot_realtime = self._timing == "realtime"  # None yet: as lockstep
                self.intake.reset()
                for _, (ref, _last) in sorted(self.references.items()):
                    self.intake.add(ref)
                self.sent_telemetry = []
                self._prefill_until = time.monotonic() + PREFILL_MAX
                self._prefilled = False
                self._telemetry_held = []
                # references of the new motion may be buffered already: keep those
                self.received_references = [
                    wire.encode_reference(r, last=last)
                    for _, (r, last) in sorted(self.references.items())
                ]
                with self._lock:
                    self.ready.clear()
                    self.requested = 0
                    self.epoch = state.epoch
                    self._reset_rejoin()
                log.info("new motion from tick 0 at epoch %d", state.epoch)
                node.pause_collector()  # until the motion's last command is out
                self._collecting = False
                next_tick = 0
            except queue.Empty:
                pass
            if next_tick is None:
                self._idle(stop)
                continue
            if self.link == "lead":
                if self.requested + self.lead < next_tick:  # the lead is full: wait for states
                    if self._prefilled:
                        self._flush()
                    self._lead_sleep(self._lead_pause(next_tick))
                    continue
                ahead = self.lead
            else:
                ahead = self._ahead()
                with self._lock:  # compute at most `ahead` ticks before the robot asks
                    wait = self.requested + ahead < next_tick and self.states.empty()
                if wait:
                    self._serve_states(block=True)
                    continue
            if self.link == "lead":
                with self._lock:
                    if not self._lock.wait_for(
                        lambda t=next_tick, a=ahead: (
                            self.requested + a >= t or not self.states.empty()
                        ),
                        0.05,
                    ):
                        continue
            if not self.states.empty():
                continue
            runner = self.runner
            if runner.finished:
                if not self._collecting and self._last_answered():
                    found = node.resume_collector()
                    self._collecting = True
                    log.info("motion over: the garbage collector found %d objects", found)
                self._idle(stop)  # the motion's last command is out: wait for the next motion
                continue
            got = self._references(runner, stop)
            if got is None:
                if stop.is_set():
                    break
                self.late_references += 1
                missing = [t for t in runner.needed(self.last_tick) if t not in self.references]
                self.alarm(
                    "no_reference",
                    f"no reference for tick {missing[0] if missing else next_tick}"
                    f" (path time s = {runner.playback.clock.s:.3f} ticks)",
                    next_tick,
                )
                continue
            refs, fault = got
            reason = None
            if fault is not None and not runner.stopping:
                reason = stop_reason(fault, runner.robot_tick)
            for planned in runner.step(refs, self.last_tick, reason):
                self._compute(planned)
                if self.link == "sync":  # a state that came during the cycle: answer it now
                    self._serve_states(block=False)
            next_tick = runner.released_until

    def _last_answered(self) -> bool:
        """Whether the motion's commands are all out: a collection may hold the GIL now.

        In the sync link the robot still asks for the last ``SYNC_AHEAD`` commands after the
        last cycle; a collection then (a full one takes 10-20 ms) made it miss its last 9
        ticks in a 10-minute run, measured.
        """
        if self.link != "sync":
            return True
        with self._lock:
            return self._final is None or self.requested >= self._final[0]

    def _lead_sleep(self, seconds: float) -> None:
        """Lead link: sleep, but not past a state bundle's arrival (a miss is shown by one)."""
        self._lead_wake.wait(seconds)
        self._lead_wake.clear()

    def _follow_executed(self, states: list[bytes]) -> None:
        """Lead link: follow what the robot executed; after it left the plan, re-send.

        Each STATE's q_command is what ran at the tick before; after a departure (a miss), the
        queued commands from :data:`FIRST_REPLACED` ticks on up to where they rejoin the SAS's
        own trajectory are sent again, re-based (:class:`LeadRejoin`) and stamped with the
        STATE seen, replacing the queued ones.
        """
        rejoin = self.lead_rejoin
        robot_tick = -1
        for payload in states:
            decoded = wire.decode_state(payload)
            if isinstance(decoded, wire.Rejection):
                continue  # counted where the newest is decoded, or peeked
            if decoded.status is RobotStatus.RUNNING and decoded.epoch == self.epoch:
                rejoin.note_state(decoded.tick, decoded.q_command.tolist())
                robot_tick = decoded.tick
        if rejoin.departed_at is None or robot_tick < 0:
            return
        delay = FIRST_REPLACED if self.robot_realtime else 0  # lockstep: the robot waits
        plan = rejoin.plan(robot_tick, delay)
        if plan is None:
            return
        log.info(
            "tick %d: the robot left the plan: %d queued commands re-based (%s)",
            robot_tick - 1,
            len(plan.commands),
            "rejoined" if plan.joined else "going on",
        )
        if not plan.feasible:
            self.alarm(
                "rejoin_infeasible",
                f"tick {robot_tick}: after a missed deadline no command keeps the velocity bounds",
                robot_tick,
            )
        # the re-based ones replace theirs; the later ones are the SAS's own trajectory again,
        # which the robot runs as they are (they pass its checks once rejoined). A lockstep
        # robot waits for a replacement of each one planned before the miss: all are sent
        replaced = [(tick, *rejoin.sent[tick]) for tick, *_ in plan.commands]
        if not self.robot_realtime:
            done = {tick for tick, *_ in replaced}
            replaced += [
                (tick, *rejoin.sent[tick])
                for tick in sorted(rejoin.sent)
                if tick >= robot_tick + delay and tick not in done
            ]
        for tick, q, qd, qdd in replaced:
            meta = self._command_meta.get(tick)
            if meta is None:
                continue
            payload = wire.encode_command_values(
                tick, meta[0], self.epoch, q, qd, qdd, meta[1], meta[2], seen=robot_tick
            )
            with self._lock:
                held = tick in self.ready
                if held:
                    self.ready[tick] = payload
            if not held:
                self.command_pub.put(payload)
                self.bundle.add(payload)

    def _idle(self, stop: node.StopFlag) -> None:
        """Wait a little for something to do: sync link, answering the robot meanwhile."""
        if self.link == "sync":
            self._serve_states(block=True)
        else:  # the robot may still run the queue: follow it (a miss is re-based)
            self._lead_sleep(0.01)
            self._poll_states()

    def _ahead(self) -> int:
        """How many ticks before the robot asks a command may be computed."""
        if self.link == "lead":
            return self.lead
        return SYNC_AHEAD if self.pipeline else 0

    def _lead_pause(self, next_tick: int) -> float:
        """Lead link: how long to sleep before looking again for states or references [s].

        Half the slack the robot leaves (the ticks computed ahead of its latest state), at
        most :attr:`burst` ticks and at least a quarter tick: with the lead
        full the SAS then computes in bursts of up to that many ticks. A sleep costs about
        25 µs of CPU on this kind of virtual machine: one wake-up per burst instead of two
        per tick.
        """
        slack = next_tick - self.requested
        ticks = min(self.burst, 0.5 * slack)
        return max(ticks, 1.0 / REFERENCE_POLLS_PER_TICK) * self.cycle.params.dt

    def _flush(self, last: bool = False) -> None:
        """Lead link: publish the commands held back, in tick order, then their telemetry.

        Telemetry goes out at most two bursts' worth at a time (all of it with the last
        command): it may be dropped under congestion (it is bulk), and the first flush, the
        whole lead at once, lost some in a loaded CI run. The backlog drains one burst per
        flush.
        """
        with self._lock:
            held = [self.ready.pop(t) for t in sorted(self.ready)]
        for item in held:
            self.command_pub.put(item)
            self.bundle.add(item)
        count = len(self._telemetry_held) if last else 2 * self.burst
        telemetry = self._telemetry_held[:count]
        del self._telemetry_held[:count]
        for item in telemetry:
            self.telemetry_pub.put(item)
            self.bundle.add(item)
        if last:
            self.bundle.flush()

    def _compute(self, planned: Planned) -> None:
        """Send (lead link: queue) one released command of the plan and its telemetry."""
        out, tick, last = planned.output, planned.robot_tick, planned.at.last
        if self.link == "lead":  # stamped with the newest state seen; re-based if rejoining
            c = out.command
            q, qd, qdd = self.lead_rejoin.computed(
                tick, (c.q.tolist(), c.qd.tolist(), c.qdd.tolist())
            )
            self._command_meta[tick] = (c.t, last, out.alarm)
            if len(self._command_meta) > 2 * self.lead + 64:
                for old in [k for k in self._command_meta if k < self.requested - 8]:
                    del self._command_meta[old]
            payload = wire.encode_command_values(
                tick, c.t, self.epoch, q, qd, qdd, last, out.alarm, seen=max(self.requested, 0)
            )
        else:
            payload = wire.encode_command(out.command, self.epoch, last=last, alarm=out.alarm)
        dt = self.cycle.params.dt
        clock = planned.clock
        telemetry = telemetry_payload(
            out, planned.compute_ns, clock.s * dt, clock.rate, clock.rate_change
        )
        self.sent_telemetry.append(telemetry)
        if self.link == "lead":
            # the first `lead` commands go out together, so the robot starts on a full queue
            # (a slow start, e.g. with the look-ahead, is not held back beyond PREFILL_MAX);
            # then they go out in bursts of `burst` ticks, with their telemetry
            self.ready[tick] = payload
            self._telemetry_held.append(telemetry)
            if not self._prefilled:
                self._prefilled = tick + 1 >= self.lead or time.monotonic() >= self._prefill_until
            if last or (self._prefilled and len(self.ready) >= self.burst):
                self._flush(last)
        else:
            own = _COMMAND_Q.unpack_from(payload, COMMAND_Q_OFFSET)
            with self._lock:
                self._own_q[tick] = own
                if last:
                    self._final = (tick, out.command.t, own, out.alarm)
                requested = self.requested >= tick and (self.robot_running or self._primed())
                if not requested:
                    self.ready[tick] = payload
            if requested:
                payload = self._rebased(tick, payload)
                self.command_pub.put(payload)  # the robot already asked: answer now
                self.bundle.add(payload)
            self.telemetry_pub.put(telemetry)
            self.bundle.add(telemetry)
            if last:
                self.bundle.flush()
        self.cycles += 1
        if out.halt is not None and self.halt is None:
            self.halt = out.halt.as_dict()
            self.alarm(out.halt.kind, out.halt.message, tick)  # once, with the reason
        elif out.alarm and not out.status.stops:
            self.alarm(out.status.value, f"SAS status {out.status.value}", tick)

    def close(self) -> None:
        """Undeclare everything."""
        if self.link == "sync":
            self._closing.set()
        node.undeclare_all(
            [
                self.token,
                *([self._wake_pub] if self.link == "sync" else []),
                *self.queryables,
                *self.subs,
                self.command_pub,
                self.telemetry_pub,
                self.bundle,
                self.alarm_pub,
            ]
        )


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-service``."""
    p = node.parser("sas-service", "Singularity Avoidance System service")
    node.add_zenoh_arguments(p)
    p.add_argument(
        "--scenario", default="paper-test1", help="scenario whose SAS parameters and bounds to use"
    )
    p.add_argument("--bounds", help="bound set of config/bounds.toml (overrides the scenario)")
    p.add_argument(
        "--sas",
        default="on",
        help=f"at start, one of {list(SAS_MODES)} (paper: the paper's SAS, as written)",
    )
    p.add_argument(
        "--time-scaling",
        choices=["on", "off"],
        help="the hybrid (default: [time_scaling] enabled of the configuration)",
    )
    p.add_argument(
        "--reference-timeout",
        type=float,
        default=10.0,
        help="how long to wait for the reference of a tick [s]",
    )
    p.add_argument(
        "--no-pipeline",
        action="store_true",
        help=f"sync link: compute each tick on request instead of up to {SYNC_AHEAD} ticks ahead",
    )
    p.add_argument("--link", default="lead", help=f"link mode, one of {list(LINKS)} (docs/wire.md)")
    p.add_argument(
        "--lead",
        type=int,
        default=DEFAULT_LEAD,
        help=f"lead link: ticks computed ahead of the robot (default {DEFAULT_LEAD})",
    )
    p.add_argument(
        "--compile-only",
        action="store_true",
        help="compile the SAS kernels (numba, cached on disk) and exit; scripts/setup runs it",
    )
    args = p.parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    if args.sas not in SAS_MODES:
        raise node.NodeError(f"--sas: got {args.sas!r}, allowed: {list(SAS_MODES)}")
    if args.link not in LINKS:
        raise node.NodeError(f"--link: got {args.link!r}, allowed: {list(LINKS)}")
    if not 1 <= args.lead <= 1000:
        raise node.NodeError(f"--lead: must be in [1, 1000] ticks, got {args.lead}")
    if not args.reference_timeout > 0:
        raise node.NodeError(f"--reference-timeout: must be > 0, got {args.reference_timeout}")
    try:
        scenario = read_scenario(args.scenario)
        joint_bounds, bounds_name = scenario_bounds(scenario, args.bounds)
        params = mode_params(sas_params(scenario, joint_bounds), args.sas)
        if args.time_scaling is not None:
            hybrid = dataclasses.replace(params.time_scaling, enabled=args.time_scaling == "on")
            params = dataclasses.replace(params, time_scaling=hybrid)
        keys = wire.Keys(args.prefix)
    except (ConfigError, ValueError) as exc:
        raise node.NodeError(str(exc)) from None
    config = node.zenoh_config(args)
    started = time.monotonic()
    cycle = SasCycle(RobotModel(urdf_path()), params, enabled=enabled(args.sas))
    log.info("SAS kernels ready in %.1f s (compiled once, then loaded)", time.monotonic() - started)
    if args.compile_only:
        return node.EXIT_OK
    node.realtime_priority(args.rt_priority)
    node.control_path_threads()
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    node.pin_cpus(node.parse_cpus(args.cpus))
    session = node.open_session(config, io_priority=args.io_priority)
    watch = node.supervise(args, session, keys.alive(node.LAUNCHER), lambda _reason: stop.set())
    service = SasServiceNode(
        session,
        keys,
        cycle,
        args.reference_timeout,
        pipeline=not args.no_pipeline,
        link=args.link,
        lead=args.lead,
    )
    node.freeze_heap()
    log.info(
        "sas_service up: SAS %s, bounds %s, %s link (lead %d)",
        args.sas,
        bounds_name,
        args.link,
        args.lead if args.link == "lead" else 0,
    )
    try:
        service.run(stop)
    finally:
        if watch is not None:
            watch.close()
        service.close()
        node.close_session(session)
        log.info("sas_service stopped")
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
