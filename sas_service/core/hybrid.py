"""The hybrid's plan: the SAS computes ahead of the commands it releases, and replays slower.

With the time scaling on (``[time_scaling] enabled``), the SAS runs ``plan_ticks`` ahead of
the commands it lets out. A controlled stop found in that plan (any :class:`SasStatus` that
stops: a bound the command would break, a joint range, the IK) is not released. The plan is
replayed from a command still held under a *planned time law*
(:mod:`sas_service.core.time_law`): TOPP's backward and forward passes over the plan's own
deviated joint path, from the latest held command that can still brake in time
(:meth:`HybridRunner._plan_law`). Only when no law can be planned, the caps of issue 22: the
plan rewinds to ``rewind_ticks`` before the stop, caps the path speed ṡ at ``cap_factor`` of
what it was, and replays, ṡ easing down with the first-order law of
:func:`sas_service.core.time_scaling.clock_step` within every joint's acceleration room; the
cap is lowered again if the replay stops again, up to ``max_rewinds`` times for one pass, and
lifted ``release_ticks`` reference ticks past the stop's point.

So a path the SAS alone holds is never slowed: with no stop in the plan the released commands
are the SAS's own, bit for bit (only later). Every released command passed the controller's
own checks inside the cycle (:func:`sas_base.checks.check_command`), as without the hybrid;
the deviation stays within the budget because the look-ahead scales a larger Φ̂ down to it.

Without the time scaling the runner releases each command as soon as it is computed, on the
nominal time law: the SAS as before.

Once a controlled stop has started (the SAS's own, or :meth:`HybridRunner.step`'s ``fault``: a
reference that failed its checks), the runner needs no more references: every joint brakes to
rest, holds there, and the motion ends :data:`STOP_HOLD_TICKS` ticks after the last joint came
to rest (its last command carries the last flag), or at the path's end if that comes first.
A planner that stops streaming after a fault therefore cannot leave the robot waiting.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from sas_base.checks import StopReason
from sas_base.messages import CartesianReference
from sas_service.core.cycle import SasCycle, SasOutput, SasState, SasStatus
from sas_service.core.law_path import PlanDeviation, law_path
from sas_service.core.time_law import RateLaw, backward, forward
from sas_service.core.time_scaling import PathClock, Playback, PlaybackTick

LAW_TIGHTEN = 0.95  # a replay that stops again plans on this share of the bounds before
FLOOR_DOUBT = 1.5  # a planned law this close to min_rate is not trusted (caps instead)
STOP_HOLD_TICKS = 50  # after a controlled stop, the motion ends 0.1 s after every joint is at rest


@dataclass(frozen=True)
class Planned:
    """One computed command of the plan.

    Attributes:
        robot_tick: The robot tick it is for.
        at: The reference, preview and path time it was computed from.
        output: The SAS cycle's output (its command's tick is ``robot_tick``).
        compute_ns: Time the cycle took [ns] (a duration, for telemetry only).
        clock: The path clock the reference was taken at (s, ṡ, s̈).
    """

    robot_tick: int
    at: PlaybackTick
    output: SasOutput
    compute_ns: int
    clock: PathClock


@dataclass(frozen=True)
class _Snapshot:
    state: SasState
    clock: PathClock
    cap: float
    cap_until: float | None


class HybridRunner:
    """The SAS cycle played on the hybrid's clock, with its plan and its replays.

    Args:
        cycle: The SAS cycle (its ``params.time_scaling`` says whether the hybrid is on).
        state: The state before the first cycle.
        first: The first reference tick (and robot tick).
    """

    def __init__(self, cycle: SasCycle, state: SasState, first: int = 0) -> None:
        params = cycle.params
        self.cycle, self.params = cycle, params.time_scaling
        self.playback = Playback(self.params, params.modifier, params.dt, first)
        self.delay = self.params.plan_ticks if self.params.enabled else 0
        self.state = state
        self.robot_tick = first  # of the next cycle to compute
        self.pending: deque[tuple[Planned, _Snapshot]] = deque()
        self.cap = 1.0  # on ṡ
        self.cap_until: float | None = None  # [reference ticks] the cap holds until then
        self.rewinds = 0  # of the current pass
        self.law: RateLaw | None = None  # the planned ṡ of the current pass
        self.laws = 0  # planned laws of the current pass
        self.replays = 0  # rewinds in the whole motion
        self.finished = False
        self._reference: CartesianReference | None = None  # of the last cycle computed
        self._reference_clock = PathClock(float(first))  # and where it was on the path
        self._at_rest = 0  # ticks held at rest after a controlled stop
        bounds = params.ebe_bounds
        self._acc = (bounds.qdd_lower, bounds.qdd_upper)
        keep = self.params.law_margin
        self._law_bounds = tuple(
            keep * b for b in (bounds.qd_lower, bounds.qd_upper, bounds.qdd_lower, bounds.qdd_upper)
        )

    @property
    def released_until(self) -> int:
        """The robot tick of the next command to release."""
        return self.robot_tick - len(self.pending)

    @property
    def stopping(self) -> bool:
        """Whether a controlled stop has started (no reference is needed any more)."""
        return self.state.halt is not None

    def needed(self, last: int | None) -> list[int]:
        """The reference ticks the next cycle needs (:meth:`Playback.needed`; none if stopping)."""
        return [] if self.stopping else self.playback.needed(last)

    @property
    def oldest_kept(self) -> int:
        """The oldest reference tick a replay may still need."""
        if self.pending:
            return int(self.pending[0][1].clock.s)
        return self.playback.base

    def step(
        self,
        refs: Mapping[int, CartesianReference],
        last: int | None,
        fault: StopReason | None = None,
    ) -> list[Planned]:
        """Compute the next cycle of the plan; the commands it releases, oldest first.

        ``fault`` starts a controlled stop at this cycle (a reference failed its checks): no
        replay can mend it, so it is never rewound.

        Raises:
            KeyError: A reference :meth:`needed` names is not in ``refs``.
        """
        if self.finished:
            return []
        if self.stopping or fault is not None:
            return self._stop_step(refs, fault)
        clock = self.playback.clock
        snapshot = _Snapshot(self.state, clock, self.cap, self.cap_until)
        start, yielded = time.perf_counter_ns(), self.cycle.yielded_ns
        at = self.playback.tick(refs, self.robot_tick, last)
        out, state = self.cycle.step(self.state, at.reference, at.preview, at.s, at.horizon)
        # the cycle's own time: not the replies its yield point served meanwhile
        elapsed = time.perf_counter_ns() - start - (self.cycle.yielded_ns - yielded)
        if self.delay and out.halt is not None and self.state.halt is None:
            if self._plan_law(clock, last) or self._rewind(clock):
                return []
        self._reference, self._reference_clock = at.reference, clock
        self.pending.append((Planned(self.robot_tick, at, out, elapsed, clock), snapshot))
        self.state = state
        if at.last:
            return self._finish()
        if self.cap_until is not None and at.s > self.cap_until:
            self.cap, self.cap_until, self.rewinds = 1.0, None, 0  # past the pass: full speed
            self.law, self.laws = None, 0
        cmd = out.command
        self.playback.advance(self.cap, cmd.qd, cmd.qdd, *self._acc, last, self.law)
        self.robot_tick += 1
        released = []
        while len(self.pending) > self.delay:
            released.append(self.pending.popleft()[0])
        return released

    def _finish(self) -> list[Planned]:
        self.finished = True
        released = [planned for planned, _ in self.pending]
        self.pending.clear()
        return released

    def _stop_step(
        self, refs: Mapping[int, CartesianReference], fault: StopReason | None
    ) -> list[Planned]:
        """One tick of the controlled stop: brake, hold at rest, end the motion.

        The path clock stays where the stop began (the reference reported with each command).
        """
        clock = dataclasses.replace(self._reference_clock, rate_change=0.0)
        reference = self._reference
        if reference is None:  # a fault before the first cycle: any reference gives R
            reference = self._reference = refs[min(refs)]
        dt = self.cycle.params.dt
        reference = dataclasses.replace(reference, tick=self.robot_tick, t=self.robot_tick * dt)
        snapshot = _Snapshot(self.state, clock, self.cap, self.cap_until)
        start = time.perf_counter_ns()
        out, state = self.cycle.halt(self.state, reference, fault or self.state.halt)
        elapsed = time.perf_counter_ns() - start
        self._at_rest = self._at_rest + 1 if out.status is SasStatus.STOPPED else 0
        end = self._at_rest >= STOP_HOLD_TICKS
        at = PlaybackTick(reference, [], clock.s, end)
        self.pending.append((Planned(self.robot_tick, at, out, elapsed, clock), snapshot))
        self.state = state
        self.robot_tick += 1
        if end:
            return self._finish()
        released = []
        while len(self.pending) > self.delay:
            released.append(self.pending.popleft()[0])
        return released

    def release(self, count: int = 1) -> list[Planned]:
        """Release the ``count`` oldest commands still held, before their plan is complete.

        For a planner whose window ends inside the plan: the robot must start (or go on) for
        its window to move. Each one released is one tick less that a replay can go back.
        """
        return [self.pending.popleft()[0] for _ in range(min(count, len(self.pending)))]

    def _rewind(self, clock: PathClock) -> bool:
        """Replay from ``rewind_ticks`` back with a lower cap on ṡ; False if it cannot."""
        if self.rewinds >= self.params.max_rewinds or not self.pending:
            return False
        back = min(self.params.rewind_ticks, len(self.pending))
        snapshot = self._replay_from(len(self.pending) - back)
        self.cap = self.params.cap_factor * min(snapshot.cap, clock.rate)
        self.cap_until = clock.s + self.params.release_ticks
        self.rewinds += 1
        self.replays += 1
        return True

    def _plan_law(self, clock: PathClock, last: int | None) -> bool:
        """Replay under a planned time law that brakes in time for the stop at ``clock``.

        The joint path is the plan's own (:mod:`sas_service.core.law_path`): the nominal
        references from the oldest command held to ``law_ticks`` past the stop, each turned by
        the deviation Φ the plan had there and, past the plan, by a Φ(s) going on to Φ̂.
        :func:`~sas_service.core.time_law.backward` gives the fastest ṡ from which the rest
        can still keep the bounds; the replay starts at the latest held command below it, far
        enough back for the smoothing, and follows
        :func:`~sas_service.core.time_law.forward`'s law from its speed (the lower of it and
        any earlier law of the same pass). False if no law can be planned (``planned`` off,
        ``max_laws`` reached, nothing held, a pose without IK at the start): the caps then.
        """
        p = self.params
        if not p.planned or self.laws >= p.max_laws or not self.pending:
            return False
        held = [planned for planned, _ in self.pending]
        first = math.ceil(held[0].clock.s)
        end = math.floor(clock.s) + p.law_ticks
        if last is not None:
            end = min(end, last)
        keep = LAW_TIGHTEN**self.laws  # each law of one pass keeps more in reserve
        bounds = tuple(keep * b for b in self._law_bounds)
        planned = self._candidate(held, first, end, bounds)
        if planned is None:
            return False
        index, law, exact = planned
        if not exact and float(law.rates.min()) <= FLOOR_DOUBT * p.min_rate:
            return False  # the law needs the slowest speed: its guessed path is no guide
        self._replay_from(index)
        self.law = law.below(self.law)
        self.cap, self.cap_until = 1.0, float(self.law.end)
        self.laws += 1
        self.replays += 1
        return True

    def _candidate(
        self,
        held: list[Planned],
        first: int,
        end: int,
        bounds: tuple[np.ndarray, ...],
    ) -> tuple[int, RateLaw, bool] | None:
        """(the held command to replay from, its law, whether its path is exact: no deviation).

        None: no held command can brake in time.
        """
        p = self.params
        # exact: the orientation does not change (budget 0, or the SAS off), so the path
        # is known and the law holds as planned, sampled finer where joint 4 turns fast; else
        # Φ(s) past the plan is a guess, and the law is planned tick by tick and smoothed
        exact = p.max_deviation_deg == 0.0 or not self.cycle.enabled
        path = self._deviated_joints(held, first, end, exact)
        if path is None:
            return None
        q, ticks = path
        dt = self.cycle.params.dt
        # the exact path (no deviation): the law as planned; while Φ moves: smoothed, so that
        # s̈ does not step under the NFS
        window = 0 if exact else p.law_window
        top = backward(q, bounds, dt, p.max_rate_change, ticks)
        index = None
        for k in range(len(held) - 1, -1, -1):
            at = held[k].clock
            if at.s >= first and at.rate**2 <= float(np.interp(at.s, ticks, top)):
                index = k
                break
        if index is None:
            return None
        if window:
            index = max(0, index - window - 1)  # the smoothing brakes that much earlier
        start = held[index].clock
        begin = math.ceil(start.s)
        at = int(np.searchsorted(ticks, begin))  # the grid point of tick ``begin``
        law = forward(
            q[at:],
            begin,
            top[at:],
            bounds,
            dt,
            p.max_rate_change,
            start.rate,
            p.min_rate,
            window,
            ticks[at:],
        )
        return index, law, exact

    def _deviated_joints(
        self, held: list[Planned], first: int, end: int, fine: bool
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The law's joint path (:func:`sas_service.core.law_path.law_path`) of the plan."""
        deviation = PlanDeviation.of(
            np.array([planned.clock.s for planned in held]),
            np.array([planned.output.phi for planned in held]),
            np.asarray(held[-1].output.phi_hat, dtype=float),
        )
        branch = self.state.branch or self.cycle.model.branch_of(held[0].output.command.q)
        return law_path(
            self.playback.row,  # the references the runner has taken, not ``refs``
            deviation,
            lambda p, r, q: self.cycle.ik(p, r, q, branch, False),
            held[0].output.command.q,
            first,
            end,
            self.cycle.params.dt,
            fine,
        )

    def _replay_from(self, index: int) -> _Snapshot:
        """Drop the held commands from ``index`` on, restore the state there; its snapshot."""
        planned, snapshot = self.pending[index]
        for _ in range(len(self.pending) - index):
            self.pending.pop()
        self.state = snapshot.state
        self.playback.clock = snapshot.clock
        self.robot_tick = planned.robot_tick
        return snapshot
