"""Lead link: rejoin after the robot left the plan, for commands already queued (issue 25).

In the lead link the commands of the next second are queued in the robot when it misses a
deadline (or an injected stall drops some). The controller's rule for them (docs/wire.md,
"Queued commands after a miss"): after a tick off the plan (an extrapolation, or a queued
command planned before the STATE that showed the last one), a command planned before that
STATE runs only if it passes the checks against what was executed, else it is dropped as
late. :class:`LeadRejoin` is the client's side, without Zenoh: it follows what the robot
executed (each STATE's ``q_command``), tells when it left the plan, and plans replacements
that come back to the SAS's own trajectory within the bounds
(:func:`sas_base.rejoin.plan_queued_rejoin`); the node sends them, stamped with the STATE it
knew (the COMMAND's ``seen``), and they replace the queued ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sas_base.checks import CommandLimits, check_command
from sas_base.rejoin import QueuedRejoin, extrapolate, plan_queued_rejoin, rejoin_step

REJOIN_TOLERANCE = 1e-9  # [rad]: an executed q this close to the one sent is the command
FIRST_REPLACED = 4  # ticks after the STATE that showed the miss: the first replacement's
KEPT_BEHIND = 4  # ticks of history kept behind the robot's
REBASED_REPORTED = 10_000  # re-based ticks listed in the report (the count is exact)

Command = tuple[list[float], list[float], list[float]]  # q, q̇, q̈ as floats


@dataclass
class RejoinCounts:
    """What the lead link's rejoin did over a motion (the SAS report's ``rejoin``)."""

    episodes: int = 0  # the robot left the plan and a rejoin was planned
    rounds: int = 0  # replacement plans sent (one per STATE that showed a new departure)
    ticks: int = 0  # commands re-based on the executed positions
    infeasible: int = 0  # re-based commands that could not keep a rate bound


class LeadRejoin:
    """The lead link's record of what was sent and executed, and its rejoin plans.

    Args:
        limits: The controller's checks (ranges and bounds), to predict which queued commands
            it will still run.
        qd_bounds: Velocity bounds (lower, upper) [rad/s] for the re-based commands.
        qdd_bounds: Acceleration bounds (lower, upper) [rad/s²].
        dt: Tick [s].
    """

    def __init__(
        self,
        limits: CommandLimits,
        qd_bounds: tuple[Sequence[float], Sequence[float]],
        qdd_bounds: tuple[Sequence[float], Sequence[float]],
        dt: float,
    ) -> None:
        self.limits, self.dt = limits, dt
        self.qd_bounds, self.qdd_bounds = qd_bounds, qdd_bounds
        self.extrapolation = "acceleration"  # the robot's deadline policy's (robot/info)
        self.reset()

    def reset(self) -> None:
        """A new motion."""
        self.sent: dict[int, Command] = {}  # tick → the command last sent for it
        self.own: dict[int, list[float]] = {}  # tick → the SAS's own q, as computed
        self.executed: list[tuple[int, list[float]]] = []  # (tick, q) executed, the last two
        self.executed_command: tuple[int, Command] | None = None  # at the last tick seen
        self.departed_at: int | None = None  # the STATE tick that showed a departure
        self.continuing: list[list[float]] | None = None  # not joined yet: the last two q
        self._episode_until = -1  # the last tick the last plan replaced
        self.rebased: list[int] = []  # the ticks of re-based commands (capped, for the launcher)
        self.counts = RejoinCounts()

    def computed(self, tick: int, command: Command) -> Command:
        """A command the cycle computed: the one to send (re-based while not joined yet)."""
        self.own[tick] = list(command[0])
        if self.continuing is not None and tick - 1 in self.own and tick - 2 in self.own:
            q1, q2 = self.continuing
            step = rejoin_step(
                q1,
                q2,
                command[0],
                self.own[tick - 1],
                self.own[tick - 2],
                self.qd_bounds,
                self.qdd_bounds,
                self.dt,
            )
            self.counts.ticks += 1
            self.counts.infeasible += not step.feasible
            self.continuing = None if step.joined else [step.q, q1]
            command = (step.q, step.qd, step.qdd)
            self._rebased(tick)
        self.sent[tick] = command
        return command

    def note_state(self, tick: int, q_command: Sequence[float]) -> None:
        """The STATE of ``tick``: the robot executed ``q_command`` at ``tick`` - 1."""
        if self.executed and self.executed[-1][0] >= tick - 1:
            return  # seen already
        q = [float(v) for v in q_command]
        sent = self.sent.get(tick - 1)
        if sent is not None and max(abs(a - b) for a, b in zip(sent[0], q, strict=True)) <= (
            REJOIN_TOLERANCE
        ):
            command: Command = sent
        else:
            command = self._guess(tick - 1, q)
            if tick - 1 in self.sent:  # a command was sent for that tick: it left the plan
                self.departed_at = tick
        self.executed = [*self.executed[-1:], (tick - 1, q)]
        self.executed_command = (tick - 1, command)
        _drop_before(self.sent, tick - KEPT_BEHIND)
        _drop_before(self.own, tick - KEPT_BEHIND)

    def _guess(self, tick: int, q: list[float]) -> Command:
        """The command the robot executed at ``tick`` instead of the one sent: q, q̇, q̈.

        Its extrapolation of the last one if that is what q is, else q with the backward
        difference as q̇ and q̈ = 0 (a stale command it ran: the next plan then starts there).
        """
        last = self.executed_command
        if last is not None and last[0] == tick - 1:
            guess = extrapolate(last[1], self.extrapolation, self.dt)
            if max(abs(a - b) for a, b in zip(guess[0].tolist(), q, strict=True)) <= 1e-9:
                return (guess[0].tolist(), guess[1].tolist(), guess[2].tolist())
        previous = self.executed[-1][1] if self.executed else q
        qd = [(a - b) / self.dt for a, b in zip(q, previous, strict=True)]
        return (q, qd, [0.0] * len(q))

    def plan(self, robot_tick: int, delay: int = FIRST_REPLACED) -> QueuedRejoin | None:
        """Replacements for the queued commands after a departure the last STATE showed.

        None when there is none to plan for, or the last two executed ticks are not both
        known. The replacements start ``delay`` ticks after ``robot_tick`` (realtime: the
        time they take to get there; lockstep: 0, the robot waits for them); the
        caller re-sends every other queued command too, stamped, so that none is left
        planned before the departure.
        """
        if self.departed_at is None or len(self.executed) < 2 or self.executed_command is None:
            return None
        (t2, q2), (t1, q1) = self.executed
        if t1 != robot_tick - 1 or t2 != robot_tick - 2:
            return None
        self.departed_at = None
        queued = {k: c for k, c in self.sent.items() if k >= robot_tick}
        if not queued:
            return None
        first = robot_tick + delay
        last = max(queued)
        plan = plan_queued_rejoin(
            robot_tick,
            (q1, q2),
            self.executed_command[1],
            queued,
            self.own.get,
            self._passes,
            self.extrapolation,
            first,
            last,
            self.qd_bounds,
            self.qdd_bounds,
            self.dt,
        )
        self.counts.rounds += 1
        self.counts.ticks += len(plan.commands)
        self.counts.infeasible += not plan.feasible
        for tick, q, qd, qdd in plan.commands:
            self.sent[tick] = (q, qd, qdd)
            self._rebased(tick)
        if self.continuing is None and robot_tick > self._episode_until:
            self.counts.episodes += 1
        self._episode_until = plan.commands[-1][0] if plan.commands else robot_tick
        self.continuing = None if plan.joined else list(plan.tail)
        return plan

    def _rebased(self, tick: int) -> None:
        if len(self.rebased) < REBASED_REPORTED and (not self.rebased or self.rebased[-1] != tick):
            self.rebased.append(tick)

    def _passes(self, tick: int, command, q1: Sequence[float], q2: Sequence[float]) -> bool:
        q, qd, qdd = command
        return check_command(self.limits, tick, q, qd, qdd, q1, q2) is None


def _drop_before(by_tick: dict, tick: int) -> None:
    """Remove the entries older than ``tick`` from a dict filled in tick order (oldest first).

    Replacements only overwrite existing keys, so the insertion order stays the tick order and
    only the front is looked at (this runs for every STATE the lead link follows).
    """
    while by_tick:
        oldest = next(iter(by_tick))
        if oldest >= tick:
            return
        del by_tick[oldest]
