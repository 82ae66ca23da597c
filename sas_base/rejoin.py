"""Rejoin a joint trajectory after the controller executed something else (a missed deadline).

On a missed deadline the controller extrapolates the last command (its deadline policy), so
the positions it executed differ from the ones the client computed. The controller checks
every new command by backward differences against what it *executed*: a client that goes on
from its own trajectory breaks the acceleration bound near a singularity, where the
trajectory's jerk is large (issue 25). A client must re-base on the executed positions (the
``q_command`` of each STATE, docs/wire.md) and come back to its own trajectory with commands
whose backward differences keep the bounds. This module is that step, pure, per joint:

- the target is the client's own command (r, ṙ, r̈) of tick k, whose ṙ and r̈ are its backward
  differences (so r at k-1 and k-2 follow from them);
- the error e = q - r of the executed positions, and its rate ė, are driven to zero with an
  input ë held within [m·q̈⁻ - r̈, m·q̈⁺ - r̈] and a rate within [m·q̇⁻ - ṙ, m·q̇⁺ - ṙ]
  (``margin`` m below 1, so the command's own rates stay inside the bounds by their
  difference);
- two-step landing when it fits (e and ė both zero after the next tick and the one after),
  otherwise the largest braking input along a discrete braking curve, clipped to the bounds.

The output's backward differences are then ṙ + ė and r̈ + ë: inside the bounds whenever
the target's are, whatever the error. If the rate bounds cannot be kept with an input inside
the acceleration bounds (the error's rate already too large for one tick's braking), the step
says so (``feasible`` False) and the client starts a controlled stop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

JOINED = 1e-10  # [rad] and [rad/s·dt]: an error this small is the trajectory itself
BRAKING_SHARE = 0.5  # of the acceleration room used along the braking curve (the rest: slack)


@dataclass(frozen=True)
class RejoinResult:
    """One tick of :func:`rejoin_step`.

    Attributes:
        q: Command position [rad], (6,).
        qd: Its backward difference against the executed q_{k-1} [rad/s], (6,).
        qdd: Its second backward difference [rad/s²], (6,).
        joined: The command is the target's (error and its rate below :data:`JOINED`).
        feasible: Every bound kept; False: the rate bound could not be held (stop).
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    joined: bool
    feasible: bool


def rejoin_step(
    q_prev: np.ndarray,
    q_prev2: np.ndarray,
    target_q: np.ndarray,
    target_qd: np.ndarray,
    target_qdd: np.ndarray,
    qd_bounds: tuple[np.ndarray, np.ndarray],
    qdd_bounds: tuple[np.ndarray, np.ndarray],
    dt: float,
    margin: float = 0.98,
) -> RejoinResult:
    """The command of tick k from the executed q_{k-1}, q_{k-2} toward the target's command.

    Args:
        q_prev: Position executed at tick k-1 [rad], (6,).
        q_prev2: Position executed at tick k-2 [rad], (6,).
        target_q: The client's own command of tick k [rad], (6,).
        target_qd: Its velocity, the backward difference of its trajectory [rad/s], (6,).
        target_qdd: Its acceleration, the second backward difference [rad/s²], (6,).
        qd_bounds: Velocity bounds (lower, upper) [rad/s], each (6,).
        qdd_bounds: Acceleration bounds (lower, upper) [rad/s²], each (6,).
        dt: Tick [s].
        margin: Share of each bound the command may use (the rest is the target's room).

    Returns:
        The command, its backward differences, whether it has rejoined and kept every bound.
    """
    r, rd, rdd = (np.asarray(x, dtype=float) for x in (target_q, target_qd, target_qdd))
    r1 = r - rd * dt  # the target at k-1 and k-2, from its backward differences
    r2 = r1 - (rd - rdd * dt) * dt
    e1 = np.asarray(q_prev, dtype=float) - r1
    e2 = np.asarray(q_prev2, dtype=float) - r2
    de1 = (e1 - e2) / dt
    v_lo, v_hi = margin * qd_bounds[0] - rd, margin * qd_bounds[1] - rd
    u_lo = np.minimum(margin * qdd_bounds[0] - rdd, 0.0)
    u_hi = np.maximum(margin * qdd_bounds[1] - rdd, 0.0)
    # two-step landing: e(k) = 0 now, ė back to 0 at k+1 (with this tick's room)
    u1 = (-e1 / dt - de1) / dt
    u2 = e1 / (dt * dt)
    de_land = de1 + u1 * dt
    lands = (
        (u1 >= u_lo)
        & (u1 <= u_hi)
        & (u2 >= u_lo)
        & (u2 <= u_hi)
        & (de_land >= v_lo)
        & (de_land <= v_hi)
    )
    # else: toward the braking curve ė* = -sign(e)·sqrt(2·B·|e|), B the room on the braking side
    brake = np.where(e1 > 0.0, -u_lo, u_hi) * BRAKING_SHARE
    wanted = -np.sign(e1) * np.sqrt(2.0 * brake * np.abs(e1))
    wanted = np.clip(wanted, v_lo, v_hi)
    u_curve = np.clip((wanted - de1) / dt, u_lo, u_hi)
    # the rate bound holds for the input chosen, if any input inside the acceleration bounds can
    u_rate_lo, u_rate_hi = (v_lo - de1) / dt, (v_hi - de1) / dt
    feasible_joint = (np.maximum(u_lo, u_rate_lo) <= np.minimum(u_hi, u_rate_hi) + 1e-12) | lands
    u_curve = np.clip(u_curve, np.maximum(u_lo, u_rate_lo), np.minimum(u_hi, u_rate_hi))
    u = np.where(lands, u1, u_curve)
    de = de1 + u * dt
    e = e1 + de * dt
    q = r + e
    qd = rd + de
    qdd = rdd + u
    joined = bool(np.all(np.abs(e) < JOINED) and np.all(np.abs(de) * dt < JOINED))
    return RejoinResult(q, qd, qdd, joined, bool(np.all(feasible_joint)))
