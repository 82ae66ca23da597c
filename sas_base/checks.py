"""The controller's checks of a joint command, shared by every runner and by the SAS.

Like a real robot controller (libfranka's checks are the model), each tick the commanded
position, velocity and acceleration are checked against the joint ranges and the velocity and
acceleration bounds, and so are the backward differences of the commanded positions:

    (q_k - q_{k-1}) / dt               against the velocity bounds,
    (q_k - 2 q_{k-1} + q_{k-2}) / dt²  against the acceleration bounds.

The emulated controller (``robot_sim``), ``sas-stack simulate``, ``run``, ``bench``, ``scan``
and the SAS's own last-line check all call :func:`check_command`, so they cannot disagree about
the same commands. The first failed check, in the order of :data:`QUANTITIES` and of the
joints, is the verdict.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sas_base.messages import Floats as _Floats
from sas_base.messages import float_list

QUANTITIES = (
    "position",
    "velocity",
    "acceleration",
    "velocity (difference)",
    "acceleration (difference)",
)
UNITS = {
    "position": "rad",
    "velocity": "rad/s",
    "acceleration": "rad/s^2",
    "velocity (difference)": "rad/s",
    "acceleration (difference)": "rad/s^2",
}


class _Bounds(Protocol):
    qd_lower: np.ndarray
    qd_upper: np.ndarray
    qdd_lower: np.ndarray
    qdd_upper: np.ndarray


@dataclass(frozen=True)
class StopReason:
    """Why a run stopped (or would have): the controller's or the SAS's verdict.

    Attributes:
        kind: "violation" (a check of :data:`QUANTITIES` failed), "communication",
            "first_command", or a SAS stop status ("branch_lost", "ik_discontinuous",
            "ik_failed", "bound_stop"), or "preflight".
        tick: Tick of the stop.
        message: One line for people.
        joint: Joint 1..6 (0 when not a joint's fault).
        quantity: What broke, one of :data:`QUANTITIES`, or "" when not a bound.
        value: The offending value.
        bound: The bound it broke.
    """

    kind: str
    tick: int
    message: str
    joint: int = 0
    quantity: str = ""
    value: float = 0.0
    bound: float = 0.0

    def as_dict(self) -> dict:
        """For JSON alarms, reports and summaries."""
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, table: dict) -> StopReason:
        """Inverse of :meth:`as_dict` (from a report); unknown keys are ignored."""
        return cls(
            kind=str(table.get("kind", "")),
            tick=int(table.get("tick", -1)),
            message=str(table.get("message", "")),
            joint=int(table.get("joint", 0)),
            quantity=str(table.get("quantity", "")),
            value=float(table.get("value", 0.0)),
            bound=float(table.get("bound", 0.0)),
        )


def position_stop(
    kind: str, tick: int, joint: int, value: float, bound: float, message: str
) -> StopReason:
    """A :class:`StopReason` about joint ``joint`` (1..6)'s position [rad] and a limit [rad]."""
    return StopReason(kind, tick, message, joint, "position", float(value), float(bound))


@dataclass(frozen=True)
class CommandLimits:
    """What a command is checked against: ranges [rad], bounds, tick dt [s]."""

    q_lower: np.ndarray
    q_upper: np.ndarray
    qd_lower: np.ndarray
    qd_upper: np.ndarray
    qdd_lower: np.ndarray
    qdd_upper: np.ndarray
    dt: float

    def __post_init__(self) -> None:
        # the same limits as plain floats: six values are checked faster without numpy
        pairs = (
            (self.q_lower, self.q_upper),
            (self.qd_lower, self.qd_upper),
            (self.qdd_lower, self.qdd_upper),
            (self.qd_lower, self.qd_upper),
            (self.qdd_lower, self.qdd_upper),
        )
        rows = tuple(
            tuple(zip(np.asarray(lo, float).tolist(), np.asarray(hi, float).tolist(), strict=True))
            for lo, hi in pairs
        )
        object.__setattr__(self, "_rows", rows)
        # the 30 bounds in one row each side, for the all-pass test of a whole command
        object.__setattr__(self, "_lower", tuple(lo for row in rows for lo, _ in row))
        object.__setattr__(self, "_upper", tuple(hi for row in rows for _, hi in row))

    @property
    def flat(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The 30 bounds (lower, upper): six joints for each of :data:`QUANTITIES`, in order."""
        return self._lower, self._upper

    @classmethod
    def of(cls, lower: np.ndarray, upper: np.ndarray, bounds: _Bounds, dt: float) -> CommandLimits:
        """From joint ranges and a bound set (a ``JointBounds``)."""
        return cls(
            np.asarray(lower, dtype=float),
            np.asarray(upper, dtype=float),
            bounds.qd_lower,
            bounds.qd_upper,
            bounds.qdd_lower,
            bounds.qdd_upper,
            float(dt),
        )


def _measure(
    dt: float, q: _Floats, qd: _Floats, qdd: _Floats, q1: _Floats, q2: _Floats
) -> tuple[list[float], ...]:
    """The five checked quantities of :data:`QUANTITIES`, as lists of six floats."""
    qs, p1, p2 = float_list(q), float_list(q1), float_list(q2)
    velocity_fd = [(a - b) / dt for a, b in zip(qs, p1, strict=True)]
    dt2 = dt * dt
    acceleration_fd = [(a - 2.0 * b + c) / dt2 for a, b, c in zip(qs, p1, p2, strict=True)]
    return qs, float_list(qd), float_list(qdd), velocity_fd, acceleration_fd


def _first_failure(limits: CommandLimits, tick: int, values: tuple) -> StopReason | None:
    flat = [*values[0], *values[1], *values[2], *values[3], *values[4]]
    # all within (NaN is not): one pass in C over the 30 values, a tenth of the loop below
    if all(map(operator.le, limits._lower, flat)) and all(map(operator.le, flat, limits._upper)):
        return None
    for quantity, row, bounds in zip(QUANTITIES, values, limits._rows, strict=True):
        for j, (value, (lower, upper)) in enumerate(zip(row, bounds, strict=True)):
            if not lower <= value <= upper:
                bound = upper if value > upper else lower
                return StopReason(
                    kind="violation",
                    tick=tick,
                    joint=j + 1,
                    quantity=quantity,
                    value=value,
                    bound=bound,
                    message=(
                        f"joint {j + 1} {quantity} {value:+.4f} {UNITS[quantity]} broke bound"
                        f" {bound:+.4f} at tick {tick}"
                    ),
                )
    return None


def check_command(
    limits: CommandLimits,
    tick: int,
    q: _Floats,
    qd: _Floats,
    qdd: _Floats,
    q_prev: _Floats,
    q_prev2: _Floats,
) -> StopReason | None:
    """The first check the command of ``tick`` fails, or None; pure.

    ``q_prev`` and ``q_prev2`` are the positions executed at the two ticks before. Each is an
    array or a list of six floats. A NaN fails every check.
    """
    return _first_failure(limits, tick, _measure(limits.dt, q, qd, qdd, q_prev, q_prev2))


def assess(
    limits: CommandLimits,
    tick: int,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    q_prev: np.ndarray,
    q_prev2: np.ndarray,
) -> tuple[StopReason | None, list[float]]:
    """:func:`check_command`, and the four rates it measured.

    The rates are 24 floats: q̇, q̈ and their backward differences, six joints each (the order
    of :data:`QUANTITIES` without the position), for :class:`RateExtremes`.
    """
    values = _measure(limits.dt, q, qd, qdd, q_prev, q_prev2)
    return _first_failure(limits, tick, values), [*values[1], *values[2], *values[3], *values[4]]


class RateExtremes:
    """The extremes of the rates :func:`assess` measures, over a run; their bound ratios.

    Each bound has its sign (lower < 0 < upper), so the largest |value| / bound on the value's
    side over the run is max(largest / upper, smallest / lower): two running extremes a value,
    updated in C (``map``), instead of 24 ratios a tick.
    """

    def __init__(self) -> None:
        self.highest = [-math.inf] * 24
        self.lowest = [math.inf] * 24

    def update(self, rates: list[float]) -> None:
        """Take one tick's 24 rates (:func:`assess`)."""
        self.highest = list(map(max, self.highest, rates))
        self.lowest = list(map(min, self.lowest, rates))

    def ratios(self, limits: CommandLimits) -> list[list[float]]:
        """Four lists of six (q̇, q̈ and their backward differences): max |value| / bound.

        On the value's side: 1 is the bound; 0 with no tick.
        """
        out = []
        for row, bounds in enumerate(limits._rows[1:]):
            out.append(
                [
                    max(0.0, self.highest[6 * row + j] / hi, self.lowest[6 * row + j] / lo)
                    for j, (lo, hi) in enumerate(bounds)
                ]
            )
        return out


class CommandChecker:
    """:func:`check_command` with the history of executed positions.

    Args:
        lower: Joint position lower limits [rad], (6,).
        upper: Joint position upper limits [rad], (6,).
        bounds: Velocity and acceleration bounds (a ``JointBounds``).
        dt: Tick [s].
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, bounds: _Bounds, dt: float) -> None:
        self.limits = CommandLimits.of(lower, upper, bounds, dt)
        self.bounds, self.dt = bounds, dt
        self._history: list[list[float]] = []

    def reset(self, q: _Floats) -> None:
        """Start over from rest at ``q``."""
        self._history = [list(float_list(q)), list(float_list(q))]

    @property
    def previous(self) -> tuple[list[float], list[float]]:
        """The positions executed at the last two ticks: (q_{k-1}, q_{k-2}), six floats each."""
        return self._history[-1], self._history[-2]

    def peek(self, tick: int, q: _Floats, qd: _Floats, qdd: _Floats) -> StopReason | None:
        """What :meth:`check` would say, without recording anything."""
        previous, before = self.previous
        return check_command(self.limits, tick, q, qd, qdd, previous, before)

    def assess(
        self, tick: int, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
    ) -> tuple[StopReason | None, list[float]]:
        """:func:`assess` against the history, without recording anything."""
        previous, before = self.previous
        return assess(self.limits, tick, q, qd, qdd, previous, before)

    def check(self, tick: int, q: _Floats, qd: _Floats, qdd: _Floats) -> StopReason | None:
        """The first check the command fails, or None (then it is recorded as executed)."""
        reason = self.peek(tick, q, qd, qdd)
        if reason is None:
            self.record(q)
        return reason

    def record(self, q: _Floats) -> None:
        """Record a position the controller executed without a command (extrapolation)."""
        self._history = [self._history[-1], list(float_list(q))]
