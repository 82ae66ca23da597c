"""The SAS service's compute loop: references in, the SAS cycle, commands out on a link.

The SAS output depends only on the reference stream (the planner streams it ahead), not on the
measured state, so commands can be computed before the robot asks. One compute thread runs
the loop: it drains the reference window (:mod:`sas_service.shell.references`), waits for
what the next cycle needs, runs the hybrid around the SAS cycle
(:class:`~sas_service.core.hybrid.HybridRunner`) and hands each released command to the link
(:mod:`sas_service.shell.lead_link`, :mod:`sas_service.shell.sync_link`), which decides when
it goes out. The queryables are :mod:`sas_service.shell.control`'s.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque

import zenoh

from sas_base import node, wire
from sas_base.messages import CartesianReference
from sas_base.reference_checks import ReferenceFault
from sas_base.wire import RobotStatus
from sas_service.core.cycle import SasCycle, SasState
from sas_service.core.hybrid import HybridRunner, Planned
from sas_service.shell.control import ServiceControl
from sas_service.shell.intake import stop_reason
from sas_service.shell.lead_link import LeadLink
from sas_service.shell.link import Link
from sas_service.shell.peers import Peers
from sas_service.shell.references import ReferenceWindow
from sas_service.shell.sync_link import SyncLink
from sas_service.shell.telemetry import telemetry_payload

log = logging.getLogger("sas_service")
NAME = "sas_service"
LINKS = ("lead", "sync")
DEFAULT_LEAD = wire.DEFAULT_LEAD  # lead link: ticks computed ahead of the robot's latest state
REFERENCE_CHANNEL = 1 << 15  # references buffered before Zenoh applies back-pressure
FIRST_COMMAND_GRACE = 1.0  # [s] a wait for the first command's references is due after it
DRAIN_PER_TICK = 4  # references decoded per computed tick (all, when the one needed is missing)
STARVED_QUEUE = 50  # [ticks] the robot's queue kept while the window ends inside the hybrid's plan


class SasServiceNode:
    """Zenoh shell of the SAS core: the compute loop over one link.

    Args:
        session: Its Zenoh session.
        keys: The run's keys.
        cycle: The SAS cycle (its ``enabled`` is switched at run time).
        reference_timeout: How long to wait for a reference [s].
        pipeline: Sync link: compute ahead of the robot's states (False: on request).
        link: ``lead`` or ``sync``.
        lead: Lead link: ticks computed ahead of the robot's latest state.
    """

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
        self.reference_timeout = reference_timeout
        self.lead = lead
        self.ready: dict[int, bytes] = {}  # computed commands not yet requested (or held)
        self.requested = -1  # latest tick the robot asked for
        self.states: queue.Queue[wire.RobotState] = queue.Queue()  # READY states: new motions
        self.rejected = 0
        self.cycles = 0
        self.late_references = 0
        self.robot_running = False
        self.robot_ready = False
        self.robot_realtime = False  # the robot's ticks follow the clock (robot/info "timing")
        self._requested_at = 0.0  # [s] monotonic, when the latest robot tick was seen
        self.sent_telemetry: list[bytes] = []  # the record of this motion's telemetry
        self.runner: HybridRunner | None = None  # the motion under way's SAS state and plan
        # released by the plan but beyond the link's room (the plan's end releases it whole)
        self.unsent: deque[Planned] = deque()
        self._collecting = True  # the garbage collector is on (off during a motion)
        self.starved = False  # the cycle waits for a reference that has not come
        self.halt: dict | None = None  # why the current motion's controlled stop started
        self.epoch = 0  # the run epoch of the motion under way (from its READY state)
        self._new_epoch = 0
        self.lock = threading.Condition()
        jb = cycle.params.joint_bounds  # the rejoins' bounds, as floats (the reply path's)
        self.float_bounds = (
            (jb.qd_lower.tolist(), jb.qd_upper.tolist()),
            (jb.qdd_lower.tolist(), jb.qdd_upper.tolist()),
        )
        link_class = LeadLink if link == "lead" else SyncLink
        self.command_pub = session.declare_publisher(keys.command, **link_class.COMMAND_OPTIONS)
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
        self.references = ReferenceWindow(
            self.reference_sub, cycle.params.dt, self.lock, self.alarm, self.reject
        )
        self.link: Link = (
            LeadLink(self, session, keys, lead)
            if link == "lead"
            else SyncLink(self, session, keys, pipeline)
        )
        self.control = ServiceControl(self, session, keys)
        self.peers = Peers(session, keys, self.link.robot_policy, self._on_robot_timing)
        self.token = session.liveliness().declare_token(keys.alive(NAME))

    # ------------------------------------------------------------------ around the loop
    def _on_robot_timing(self, timing: str) -> None:
        """The robot's timing is known: it follows the clock, or waits for each command."""
        self.robot_realtime = timing == "realtime"

    def alarm(self, kind: str, message: str, tick: int = -1) -> None:
        """Publish an alarm (rate-limited per kind) and log it."""
        self.alarm_pub(kind, message, tick)

    def reject(self, reason: str) -> None:
        """Count a malformed payload and raise its alarm."""
        self.rejected += 1
        self.alarm("rejected_payload", reason)

    def state(self, payload: bytes) -> None:
        """One robot STATE: the robot's tick; a reset's READY starts a new motion.

        Called by the compute thread only (the links read the states). The link answers a
        state of this motion if it does (the sync link).
        """
        decoded = wire.decode_state(payload)
        if isinstance(decoded, wire.Rejection):
            self.reject(decoded.reason)
            return
        if decoded.status not in (RobotStatus.READY, RobotStatus.RUNNING):
            return
        with self.lock:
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
            payload = self.link.on_state(decoded)
            self.lock.notify_all()
        if payload is not None:
            self.link.answer(decoded.tick, payload)

    # ------------------------------------------------------------------ the loop
    def run(self, stop: node.StopFlag) -> None:
        """Compute commands tick by tick until stopped."""
        next_tick = None
        link = self.link
        while not stop.is_set():
            self.bundle.poll()  # what the observers have not seen goes out within 50 ms
            link.poll(next_tick)
            try:  # a new motion (robot reset): start over from its pose
                next_tick = self._new_motion(self.states.get_nowait())
            except queue.Empty:
                pass
            if next_tick is None:
                link.idle()
                continue
            if link.wait_for_room(next_tick) or not self.states.empty():
                continue
            runner = self.runner
            if self.unsent:  # within the link's room again: the next one goes out
                self._compute(self.unsent.popleft())
                link.after_cycle()
                next_tick = self._next_tick(runner)
                continue
            if runner.finished:
                if not self._collecting and link.last_answered():
                    found = node.resume_collector()
                    self._collecting = True
                    log.info("motion over: the garbage collector found %d objects", found)
                link.idle()  # the motion's last command is out: wait for the next motion
                continue
            got = self._references(runner, stop)
            if got is None:
                if stop.is_set():
                    break
                self._no_reference(runner, next_tick)
                continue
            refs, fault = got
            reason = None
            if fault is not None and not runner.stopping:
                reason = stop_reason(fault, runner.robot_tick)
            self.unsent.extend(runner.step(refs, self.references.last_tick, reason))
            while self.unsent and self.unsent[0].robot_tick <= self.requested + link.ahead():
                self._compute(self.unsent.popleft())
                link.after_cycle()
            next_tick = self._next_tick(runner)

    def _next_tick(self, runner: HybridRunner) -> int:
        """The robot tick of the next command to send: the oldest unsent, else the plan's."""
        return self.unsent[0].robot_tick if self.unsent else runner.released_until

    def _new_motion(self, state: wire.RobotState) -> int:
        """A robot reset: the motion starts over from its pose at tick 0; the next tick."""
        self.runner = HybridRunner(self.cycle, SasState.initial(state.q_command), 0)
        self.unsent.clear()
        self.halt = None
        self.robot_running = False
        self.robot_ready = True  # the state that starts a motion is a READY one
        self.robot_realtime = self.peers.timing == "realtime"  # None yet: as lockstep
        self.references.new_motion()
        self.sent_telemetry = []
        with self.lock:
            self.ready.clear()
            self.requested = 0
            self.epoch = state.epoch
            self.link.reset()
        log.info("new motion from tick 0 at epoch %d", state.epoch)
        node.pause_collector()  # until the motion's last command is out
        self._collecting = False
        return 0

    def _no_reference(self, runner: HybridRunner, next_tick: int) -> None:
        """The next cycle's references did not come in time: count it and raise an alarm."""
        self.late_references += 1
        missing = self.references.missing_ticks(runner)
        self.alarm(
            "no_reference",
            f"no reference for tick {missing[0] if missing else next_tick}"
            f" (path time s = {runner.playback.clock.s:.3f} ticks)",
            next_tick,
        )

    def _robot_out(self, runner: HybridRunner) -> bool:
        """Whether the robot runs and has no command queued past its current tick."""
        tick = self.requested
        if self.robot_realtime:  # it moved on since its latest state was seen here
            tick += int((time.monotonic() - self._requested_at) / self.cycle.params.dt)
        return self.robot_running and runner.released_until <= tick + 1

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
        window, link = self.references, self.link
        deadline = time.monotonic() + self.reference_timeout
        dt = self.cycle.params.dt
        cursor = runner.oldest_kept
        window.drain(DRAIN_PER_TICK, cursor)
        if not window.ready(runner):
            link.window_ends()
        # missing: drain all there is, then poll. With a lead the command is not due for many
        # ticks: the pause is a share of that slack (a 50 µs doubling pause cost 200-360 µs of
        # CPU per tick in the stack, measured); the sync link answers the robot meanwhile and
        # looks again at each of its states
        release_at = time.monotonic() + 2 * dt
        waited_due = False
        started = time.monotonic()
        self.starved = not window.ready(runner)
        while not window.ready(runner) and not stop.is_set():
            # a robot waiting for its first command (READY, nothing sent) notices a wait too,
            # once it outlasts the start-up's own latencies
            first = self.robot_ready and runner.released_until == 0
            if not waited_due and (
                self._robot_out(runner)
                or (first and time.monotonic() - started > FIRST_COMMAND_GRACE)
            ):
                window.count_due(runner)
                waited_due = True
            if window.drain(DRAIN_PER_TICK, runner.oldest_kept):
                continue  # the channel is in tick order: the one needed comes soon
            now = time.monotonic()
            timed_out = now >= deadline
            gone = self.peers.planner_gone
            missing = window.missing(runner, timed_out, gone, self.reference_timeout)
            if missing is not None or timed_out:  # kept as a fault: ready
                break
            if runner.pending and now >= release_at:
                # the planner's window ends inside the hybrid's plan: release the oldest held
                # commands, so that the robot (and with it the window) moves on, on a queue of
                # STARVED_QUEUE ticks (one a tick, a robot in realtime misses at the first
                # jitter: 20 misses in a row, measured)
                short = self.requested + min(link.ahead(), STARVED_QUEUE) - runner.released_until
                for planned in runner.release(max(1, short)):
                    self._compute(planned)
                link.released()
                release_at = now + dt
                continue
            link.await_reference(runner)
        if not window.ready(runner):
            return None
        return window.needed(runner)

    def _compute(self, planned: Planned) -> None:
        """Send (lead link: queue) one released command of the plan and its telemetry."""
        out, tick = planned.output, planned.robot_tick
        dt = self.cycle.params.dt
        clock = planned.clock
        telemetry = telemetry_payload(
            out, planned.compute_ns, clock.s * dt, clock.rate, clock.rate_change
        )
        self.sent_telemetry.append(telemetry)
        self.link.send(planned, telemetry)
        self.cycles += 1
        if out.halt is not None and self.halt is None:
            self.halt = out.halt.as_dict()
            self.alarm(out.halt.kind, out.halt.message, tick)  # once, with the reason
        elif out.alarm and not out.status.stops:
            self.alarm(out.status.value, f"SAS status {out.status.value}", tick)

    def close(self) -> None:
        """Undeclare everything."""
        self.link.stop()
        node.undeclare_all(
            [
                self.token,
                *self.control.queryables,
                self.reference_sub,
                *self.link.declared(),
                self.peers.planner_sub,
                self.command_pub,
                self.telemetry_pub,
                self.bundle,
                self.alarm_pub,
            ]
        )
