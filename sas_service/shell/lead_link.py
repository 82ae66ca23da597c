"""The lead link: commands computed up to ``lead`` ticks ahead and sent as soon as they are.

robot_sim queues them by tick, so the round trip has ``lead`` ticks of slack instead of one
period (docs/wire.md, "Link modes"). The robot's states only pace the computation: they are
read from ring channels by the compute thread, the newest only. Commands go out in bursts
(the first ``lead`` together, then ``lead / 20`` ticks at a time) with their telemetry; after
a missed deadline the queued ones are re-based on what the robot executed and sent again
(:class:`~sas_service.shell.lead_rejoin.LeadRejoin`).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

import zenoh

from sas_base import node, wire
from sas_base.wire import MessageType, RobotStatus
from sas_service.core.hybrid import Planned
from sas_service.shell.lead_rejoin import FIRST_REPLACED, LeadRejoin

if TYPE_CHECKING:
    from sas_service.shell.service import SasServiceNode

log = logging.getLogger("sas_service")
STATE_RING = 16  # robot state bundles kept between two polls (the newest ones)
PREFILL_MAX = 5.0  # [s] the first commands are held back at most this long (the robot waits
# 10 s for its first command): a start on a short queue, with the CPU busy with the start of
# every node, ended runs within a second (measured)
LEAD_BATCH_DIVISOR = 20  # bursts of at most lead / 20 ticks (25 at the default lead)
REFERENCE_POLLS_PER_TICK = 4  # the shortest pause is a quarter tick


class LeadLink:
    """The lead link of one SAS service.

    Args:
        service: The service whose commands it sends.
        session: Its Zenoh session.
        keys: The run's keys.
        lead: Ticks computed ahead of the robot's latest state.
    """

    name = "lead"
    # a burst of commands is put at once; without express Zenoh packs it into a few batches
    # (one write, one wake-up of each reader) instead of one message each. A dropped one would
    # be a missed tick: never dropped
    COMMAND_OPTIONS = dict(
        express=False,
        priority=zenoh.Priority.INTERACTIVE_HIGH,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )

    def __init__(
        self, service: SasServiceNode, session: zenoh.Session, keys: wire.Keys, lead: int
    ) -> None:
        self.service, self.lead = service, lead
        self.burst = max(1, lead // LEAD_BATCH_DIVISOR)  # ticks per burst
        cycle = service.cycle
        self.rejoin = LeadRejoin(cycle.limits, *service.float_bounds, cycle.params.dt)
        self._command_meta: dict[int, tuple[float, bool, bool]] = {}  # tick → t, last, alarm
        self._prefill_until = 0.0  # hold the first commands back until then [s]
        self.prefilled = False  # the first commands are out
        self._telemetry_held: list[bytes] = []  # published with the commands
        self._wake = threading.Event()  # a state bundle came
        # states only pace the computation, read by the compute thread from rings. Once the
        # robot is seen to send state bundles (robot_sim does: about 20 a second, a change of
        # status such as a reset's READY at once), the per-tick subscription is dropped:
        # robot_sim's per-tick STATE then stays in its process (500 sends a second fewer, and
        # as many wake-ups here). A robot that only sends per-tick STATEs (docs/wire.md) is
        # followed on those
        ring = zenoh.handlers.RingChannel
        self.state_sub = session.declare_subscriber(keys.state, ring(STATE_RING))
        self.bundle_sub = session.declare_subscriber(keys.state_bundle, ring(STATE_RING))
        # a bundle wakes the compute thread: robot_sim sends one at once when it leaves the
        # plan (a miss), and the replacements must be there within FIRST_REPLACED ticks
        self._bundle_wake = session.declare_subscriber(
            keys.state_bundle, lambda _sample: self._wake.set()
        )
        self.subs = [self.state_sub, self.bundle_sub, self._bundle_wake]

    # ------------------------------------------------------------------ the service's calls
    def ahead(self) -> int:
        """How many ticks before the robot asks a command may be computed."""
        return self.lead

    def reset(self) -> None:
        """A new motion (under the service's lock): nothing of the last one is this one's."""
        self.rejoin.reset()
        self._command_meta = {}
        self._prefill_until = time.monotonic() + PREFILL_MAX
        self.prefilled = False
        self._telemetry_held = []

    def robot_policy(self, policy: dict) -> None:
        """The robot's deadline policy (``robot/info``): the rejoin guesses its extrapolation."""
        if policy.get("extrapolation") in ("acceleration", "velocity"):
            self.rejoin.extrapolation = policy["extrapolation"]

    def poll(self, next_tick: int | None) -> None:
        """At the top of the compute loop: the robot's tick, once a burst."""
        s = self.service
        if (
            next_tick is None
            or s.requested + self.lead < next_tick
            or next_tick % self.burst == 0
            or self._wake.is_set()
        ):  # the robot's tick as last seen only holds the lead back
            self.poll_states()

    def wait_for_room(self, next_tick: int) -> bool:
        """Whether the lead is full (the loop goes round again after a pause)."""
        s = self.service
        if s.requested + self.lead < next_tick:  # the lead is full: wait for states
            if self.prefilled:
                self.flush()
            self.sleep(self.pause(next_tick))
            return True
        with s.lock:
            return not s.lock.wait_for(
                lambda t=next_tick, a=self.lead: s.requested + a >= t or not s.states.empty(),
                0.05,
            )

    def idle(self) -> None:
        """Nothing to compute: the robot may still run the queue, follow it (a miss is re-based)."""
        self.sleep(0.01)
        self.poll_states()

    def window_ends(self) -> None:
        """The planner's window ends here: start the robot on what there is."""
        if self.service.ready:
            self.prefilled = True
            self.flush()

    def released(self) -> None:
        """A command held in the hybrid's plan was released: send it."""
        self.prefilled = True
        self.flush()

    def await_reference(self, runner) -> None:
        """Waiting for a reference: the planner streams one a tick, wait for a few."""
        self.poll_states()
        self.sleep(self.pause(runner.released_until))

    def after_cycle(self) -> None:
        """After each cycle: nothing (the states are polled once a burst)."""

    def on_state(self, state: wire.RobotState) -> bytes | None:
        """A robot state of this motion (under the lock): never answered in this link."""
        return None

    def answer(self, tick: int, payload: bytes) -> None:
        """Send ``payload`` for the state of ``tick`` (never asked: :meth:`on_state` is None)."""
        self.service.command_pub.put(payload)
        self.service.bundle.add(payload)

    def last_answered(self) -> bool:
        """Whether the motion's commands are all out: they are, once computed."""
        return True

    def rejoin_report(self) -> dict:
        """The rejoin's part of ``sas/report``."""
        counts = self.rejoin.counts
        return {
            "episodes": counts.episodes,
            "ticks": counts.ticks,
            "infeasible": counts.infeasible,
            "rebased_ticks": list(self.rejoin.rebased),  # capped where they grow
            "rounds": counts.rounds,  # replacement plans sent
        }

    def send(self, planned: Planned, telemetry: bytes) -> None:
        """Queue one released command with its telemetry; send a burst when one is full."""
        s = self.service
        out, tick, last = planned.output, planned.robot_tick, planned.at.last
        c = out.command  # stamped with the newest state seen; re-based if rejoining
        q, qd, qdd = self.rejoin.computed(tick, (c.q.tolist(), c.qd.tolist(), c.qdd.tolist()))
        self._command_meta[tick] = (c.t, last, out.alarm)
        if len(self._command_meta) > 2 * self.lead + 64:
            for old in [k for k in self._command_meta if k < s.requested - 8]:
                del self._command_meta[old]
        payload = wire.encode_command_values(
            tick, c.t, s.epoch, q, qd, qdd, last, out.alarm, seen=max(s.requested, 0)
        )
        # the first `lead` commands go out together, so the robot starts on a full queue (a
        # slow start, e.g. with the look-ahead, is not held back beyond PREFILL_MAX); then they
        # go out in bursts of `burst` ticks, with their telemetry
        s.ready[tick] = payload
        self._telemetry_held.append(telemetry)
        if not self.prefilled:
            self.prefilled = tick + 1 >= self.lead or time.monotonic() >= self._prefill_until
        if last or (self.prefilled and len(s.ready) >= self.burst):
            self.flush(last)

    def declared(self) -> list:
        """What to undeclare at the end."""
        return list(self.subs)

    def stop(self) -> None:
        """Before the end: nothing runs in a thread of this link's."""

    # ------------------------------------------------------------------ its own
    def sleep(self, seconds: float) -> None:
        """Sleep, but not past a state bundle's arrival (a miss is shown by one)."""
        self._wake.wait(seconds)
        self._wake.clear()

    def pause(self, next_tick: int) -> float:
        """How long to sleep before looking again for states or references [s].

        Half the slack the robot leaves (the ticks computed ahead of its latest state), at
        most :attr:`burst` ticks and at least a quarter tick: with the lead full the SAS then
        computes in bursts of up to that many ticks. A sleep costs about 25 µs of CPU on this
        kind of virtual machine: one wake-up per burst instead of two per tick.
        """
        slack = next_tick - self.service.requested
        ticks = min(self.burst, 0.5 * slack)
        return max(ticks, 1.0 / REFERENCE_POLLS_PER_TICK) * self.service.cycle.params.dt

    def poll_states(self) -> None:
        """The newest of the states waiting in the ring channels.

        Only the newest is decoded: the SAS needs the robot's latest tick, and a reset's READY
        states repeat until the SAS answers them, so none is lost by skipping older ones. The
        older ones are checked (:func:`wire.peek_state`), so a malformed one is still counted,
        and so is a malformed bundle or one carrying anything but states. The first bundle
        ends the per-tick subscription (see the constructor).
        """
        s = self.service
        bundled: list[bytes] = []
        while (sample := self.bundle_sub.try_recv()) is not None:
            parts, rejected = wire.split_bundle(sample.payload.to_bytes(), wire.STATE_BUNDLE_KINDS)
            for reason in rejected:
                s.reject(reason)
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
        if s.robot_running:
            self._follow_executed(bundled + single)
        for states in (bundled, single):
            for older in states[:-1]:
                checked = wire.peek_state(older)
                if isinstance(checked, wire.Rejection):
                    s.reject(checked.reason)
            if states:
                s.state(states[-1])

    def _follow_executed(self, states: list[bytes]) -> None:
        """Follow what the robot executed; after it left the plan, re-send.

        Each STATE's q_command is what ran at the tick before; after a departure (a miss), the
        queued commands from :data:`FIRST_REPLACED` ticks on up to where they rejoin the SAS's
        own trajectory are sent again, re-based (:class:`LeadRejoin`) and stamped with the
        STATE seen, replacing the queued ones.
        """
        s, rejoin = self.service, self.rejoin
        robot_tick = -1
        for payload in states:
            decoded = wire.decode_state(payload)
            if isinstance(decoded, wire.Rejection):
                continue  # counted where the newest is decoded, or peeked
            if decoded.status is RobotStatus.RUNNING and decoded.epoch == s.epoch:
                rejoin.note_state(decoded.tick, decoded.q_command.tolist())
                robot_tick = decoded.tick
        if rejoin.departed_at is None or robot_tick < 0:
            return
        delay = FIRST_REPLACED if s.robot_realtime else 0  # lockstep: the robot waits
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
            s.alarm(
                "rejoin_infeasible",
                f"tick {robot_tick}: after a missed deadline no command keeps the velocity bounds",
                robot_tick,
            )
        self._resend(plan, robot_tick, delay)

    def _resend(self, plan, robot_tick: int, delay: int) -> None:
        """Send the re-based commands of ``plan``, replacing the queued ones."""
        s, rejoin = self.service, self.rejoin
        # the re-based ones replace theirs; the later ones are the SAS's own trajectory again,
        # which the robot runs as they are (they pass its checks once rejoined). A lockstep
        # robot waits for a replacement of each one planned before the miss: all are sent
        replaced = [(tick, *rejoin.sent[tick]) for tick, *_ in plan.commands]
        if not s.robot_realtime:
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
                tick, meta[0], s.epoch, q, qd, qdd, meta[1], meta[2], seen=robot_tick
            )
            with s.lock:
                held = tick in s.ready
                if held:
                    s.ready[tick] = payload
            if not held:
                s.command_pub.put(payload)
                s.bundle.add(payload)

    def flush(self, last: bool = False) -> None:
        """Publish the commands held back, in tick order, then their telemetry.

        Telemetry goes out at most two bursts' worth at a time (all of it with the last
        command): it may be dropped under congestion (it is bulk), and the first flush, the
        whole lead at once, lost some in a loaded CI run. The backlog drains one burst per
        flush.
        """
        s = self.service
        with s.lock:
            held = [s.ready.pop(t) for t in sorted(s.ready)]
        for item in held:
            s.command_pub.put(item)
            s.bundle.add(item)
        count = len(self._telemetry_held) if last else 2 * self.burst
        telemetry = self._telemetry_held[:count]
        del self._telemetry_held[:count]
        for item in telemetry:
            s.telemetry_pub.put(item)
            s.bundle.add(item)
        if last:
            s.bundle.flush()
