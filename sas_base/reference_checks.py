"""The checks a Cartesian reference must pass where it enters the stack (docs/wire.md, "Checks").

A planner sends, for each robot tick k, the tool's pose (p, ⁰_TR) and its first two
derivatives (v, a, ω, α). The SAS uses v, a, ω and α as the feedforward of the joint command
(q̇ = J⁻¹ v̄, q̈ = J⁻¹ (ā − J̇ q̇), eqs. (15) and (20) of the paper), so a planner whose v
disagrees with its own p moves the robot at the wrong speed while every joint bound holds.
These pure functions say whether a reference agrees with its tick and with its predecessor:

- **t**: t = k·dt, within :data:`T_TOLERANCE`.
- **v, a, ω, α**: over one tick, the mean rate of a quantity lies between its derivative's
  values at the tick's two ends (the mean value theorem, exact for a piecewise-constant
  acceleration such as a trapezoidal profile's step), give or take a tolerance: Δp/dt between
  v_{k−1} and v_k, Δv/dt between a_{k−1} and a_k; for the orientation the rotation vector
  log(R_{k−1}ᵀ R_k)/dt, expressed in the base frame, between ω_{k−1} and ω_k, and Δω/dt
  between α_{k−1} and α_k.

The tolerances (:data:`TOLERANCES`) are an absolute floor plus a share of the larger of the
two end values. A derivative of a smooth path that peaks inside the tick leaves its end values
by about |d³/dt³| dt²/8: 0.02 mm/s at 100 m/s³ of jerk; float rounding of p (~1e-16 m) over
2 ms is 1e-13 m/s. The floors (1 mm/s, 50 mm/s², 1 mrad/s, 50 mrad/s²) are 10⁴ times larger
and still far below what matters: 1 mm/s of feedforward error at the SAS's speeds moves the
tool by well under a tenth of a millimetre before the position loop takes it out. The shares
(2 % for v and ω, 5 % for a and α) allow a planner that samples its derivatives from a
spline of its own rather than differentiating exactly; the issue-23 case, v 1.5 times the time
law's, is 50 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sas_base.messages import CartesianReference

T_TOLERANCE = 1e-9  # [s] |t − k·dt|: k·dt is exact to 4e-12 s up to k = 10⁷ (5.6 h at 2 ms)


@dataclass(frozen=True)
class Tolerance:
    """How far a mean rate may leave the interval of its derivative's end values.

    Attributes:
        absolute: Floor, in the derivative's unit.
        relative: Share of the larger end value's largest component.
    """

    absolute: float
    relative: float

    def slack(self, start: np.ndarray, end: np.ndarray) -> float:
        """The allowed distance for end values ``start`` and ``end``."""
        return self.absolute + self.relative * max(np.abs(start).max(), np.abs(end).max())


TOLERANCES = {
    "v": Tolerance(1e-3, 0.02),  # [m/s]
    "a": Tolerance(0.05, 0.05),  # [m/s²]
    "omega": Tolerance(1e-3, 0.02),  # [rad/s]
    "alpha": Tolerance(0.05, 0.05),  # [rad/s²]
}
FIELDS = ("v", "a", "omega", "alpha")  # the order they are checked and reported in
_ABSOLUTE = np.array([TOLERANCES[f].absolute for f in FIELDS])
_RELATIVE = np.array([TOLERANCES[f].relative for f in FIELDS])
UNITS = {"v": "m/s", "a": "m/s²", "omega": "rad/s", "alpha": "rad/s²"}
WHAT = {
    "v": "Δp/dt",
    "a": "Δv/dt",
    "omega": "log(R_{k-1}ᵀ R_k)/dt (base frame)",
    "alpha": "Δω/dt",
}


@dataclass(frozen=True)
class ReferenceFault:
    """A reference that disagrees with its tick or its predecessor.

    Attributes:
        field: ``t``, ``v``, ``a``, ``omega``, ``alpha`` (the consistency checks), ``payload``
            (a body that does not decode: not a rotation, not finite) or ``missing`` (a
            reference that will not come; value: the newest tick that did).
        tick: The reference's tick.
        value: The offending value: t [s], or the mean rate [unit of the field], its worst
            component.
        expected: What it should be: k·dt, or the nearest end of the allowed interval.
        message: One line for people, naming the field, tick, value and expected value.
    """

    field: str
    tick: int
    value: float
    expected: float
    message: str


def pair_tolerances() -> np.ndarray:
    """:data:`TOLERANCES` as an array (4, 2): rows v, a, ω, α (:data:`FIELDS`); abs., relative."""
    return np.column_stack((_ABSOLUTE, _RELATIVE))


def check_time(tick: int, t: float, dt: float) -> ReferenceFault | None:
    """Whether a reference's header t is its tick's time k·dt (``dt`` [s])."""
    expected = tick * dt
    if abs(t - expected) <= T_TOLERANCE:
        return None
    return ReferenceFault(
        "t",
        tick,
        float(t),
        expected,
        f"reference tick {tick}: t = {t!r} s, expected tick·dt = {expected!r} s"
        f" (± {T_TOLERANCE:g} s)",
    )


def rotation_rate(o_r_before: np.ndarray, o_r_after: np.ndarray, dt: float) -> np.ndarray:
    """The mean angular velocity [rad/s] in the base frame that turns one into the other in dt."""
    return o_r_before @ pin.log3(o_r_before.T @ o_r_after) / dt


def check_pair(
    before: CartesianReference, after: CartesianReference, dt: float
) -> ReferenceFault | None:
    """Whether ``after`` (tick k) agrees with ``before`` (tick k−1): v, a, ω, α; first fault."""
    b, a = before, after
    # the four checks at once, rows v, a, ω, α: the mean rate over the tick, and the
    # derivative at its two ends (numpy on (4, 3) arrays: a reference a tick, on the SAS
    # service's compute thread; 44-60 µs here against 75-122 µs one field after the other, in
    # the same runs, with the same faults and messages)
    rates, start, end = np.empty((4, 3)), np.empty((4, 3)), np.empty((4, 3))
    rates[0] = a.position_tool_in_base - b.position_tool_in_base
    rates[1] = a.velocity_tool_in_base - b.velocity_tool_in_base
    rates[2] = rotation_rate(b.oRtool, a.oRtool, 1.0)
    rates[3] = a.angular_velocity - b.angular_velocity
    rates /= dt
    start[0], end[0] = b.velocity_tool_in_base, a.velocity_tool_in_base
    start[1], end[1] = b.acceleration_tool_in_base, a.acceleration_tool_in_base
    start[2], end[2] = b.angular_velocity, a.angular_velocity
    start[3], end[3] = b.angular_acceleration, a.angular_acceleration
    low, high = np.minimum(start, end), np.maximum(start, end)
    excess = np.maximum(low - rates, rates - high)
    largest = np.maximum(np.abs(start).max(axis=1), np.abs(end).max(axis=1))
    slack = _ABSOLUTE + _RELATIVE * largest
    failed = excess.max(axis=1) > slack
    if not failed.any():
        return None
    row = int(np.argmax(failed))  # the first field that fails, in the order of FIELDS
    name, axis = FIELDS[row], int(np.argmax(excess[row]))
    value = float(rates[row, axis])
    lo, hi = float(low[row, axis]), float(high[row, axis])
    nearest = lo if value < lo else hi
    unit, tol = UNITS[name], float(slack[row])
    return ReferenceFault(
        name,
        a.tick,
        value,
        nearest,
        f"reference tick {a.tick}: {name} disagrees with the path:"
        f" {WHAT[name]} [{'xyz'[axis]}] = {value:+.6g} {unit}, expected within"
        f" [{lo:+.6g}, {hi:+.6g}] {unit} (the {name} of ticks"
        f" {b.tick} and {a.tick}) ± {tol:.3g} {unit}",
    )
