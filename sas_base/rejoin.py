"""Rejoin a joint trajectory after the controller executed something else (a missed deadline).

On a missed deadline the controller extrapolates the last command (its deadline policy), so
the positions it executed differ from the ones the client computed. The controller checks
every new command by backward differences against what it *executed*: a client that goes on
from its own trajectory breaks the acceleration bound near a singularity, where the
trajectory's jerk is large (issue 25). A client must re-base on the executed positions (the
``q_command`` of each STATE, docs/wire.md) and come back to its own trajectory with commands
whose backward differences keep the bounds. This module is that step, pure, per joint:

- the target is the client's own trajectory r at ticks k, k-1 and k-2 (the positions it computed
  for them, before any re-basing), whose backward differences are ṙ and r̈;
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

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

JOINED = 1e-10  # [rad] and [rad/s·dt]: an error this small is the trajectory itself
BRAKING_SHARE = 0.5  # of the acceleration room used along the braking curve (the rest: slack)
FEASIBLE_SLACK = 1e-12  # [rad/s²] rounding allowed where the rate and acceleration rooms meet


@dataclass(frozen=True)
class RejoinResult:
    """One tick of :func:`rejoin_step`.

    Attributes:
        q: Command position [rad], six floats.
        qd: Its backward difference against the executed q_{k-1} [rad/s], six floats.
        qdd: Its second backward difference [rad/s²], six floats.
        joined: The command is the target's (error and its rate below :data:`JOINED`).
        feasible: Every bound kept; False: the rate bound could not be held (stop).
    """

    q: list[float]
    qd: list[float]
    qdd: list[float]
    joined: bool
    feasible: bool


def rejoin_step(
    q_prev: Sequence[float],
    q_prev2: Sequence[float],
    target_q: Sequence[float],
    target_prev: Sequence[float],
    target_prev2: Sequence[float],
    qd_bounds: tuple[Sequence[float], Sequence[float]],
    qdd_bounds: tuple[Sequence[float], Sequence[float]],
    dt: float,
    margin: float = 0.98,
) -> RejoinResult:
    """The command of tick k from the executed q_{k-1}, q_{k-2} toward the target's command.

    On plain floats, joint by joint: it runs on the sync link's reply path, where six joints
    are too few for NumPy's per-call cost (about 250 µs a reply with arrays, measured).

    Args:
        q_prev: Position executed at tick k-1 [rad], six values.
        q_prev2: Position executed at tick k-2 [rad], six values.
        target_q: The client's own command of tick k [rad], six values.
        target_prev: Its own command of tick k-1 [rad] (as computed, not as re-based).
        target_prev2: Its own command of tick k-2 [rad].
        qd_bounds: Velocity bounds (lower, upper) [rad/s], six values each.
        qdd_bounds: Acceleration bounds (lower, upper) [rad/s²], six values each.
        dt: Tick [s].
        margin: Share of each bound the command may use (the rest is the target's room).

    Returns:
        The command, its backward differences, whether it has rejoined and kept every bound.
    """
    q_out, qd_out, qdd_out = [], [], []
    joined = feasible = True
    for j in range(len(target_q)):
        r, r1, r2 = float(target_q[j]), float(target_prev[j]), float(target_prev2[j])
        rd = (r - r1) / dt  # the target's backward differences, as the controller takes them
        rdd = (r - 2.0 * r1 + r2) / (dt * dt)
        e1 = float(q_prev[j]) - r1
        e2 = float(q_prev2[j]) - r2
        de1 = (e1 - e2) / dt
        v_lo, v_hi = margin * qd_bounds[0][j] - rd, margin * qd_bounds[1][j] - rd
        u_lo = min(margin * qdd_bounds[0][j] - rdd, 0.0)
        u_hi = max(margin * qdd_bounds[1][j] - rdd, 0.0)
        # two-step landing: e(k) = 0 now, ė back to 0 at k+1 (with this tick's room)
        u1 = (-e1 / dt - de1) / dt
        u2 = e1 / (dt * dt)
        de_land = de1 + u1 * dt
        lands = u_lo <= u1 <= u_hi and u_lo <= u2 <= u_hi and v_lo <= de_land <= v_hi
        if lands:
            u = u1
        else:
            # toward the braking curve ė* = -sign(e)·sqrt(2·B·|e|), B the room on that side
            brake = (-u_lo if e1 > 0.0 else u_hi) * BRAKING_SHARE
            wanted = -math.copysign(1.0, e1) * math.sqrt(2.0 * brake * abs(e1)) if e1 else 0.0
            wanted = min(max(wanted, v_lo), v_hi)
            u = min(max((wanted - de1) / dt, u_lo), u_hi)
            # the rate bound holds for the input chosen if any input inside the acceleration
            # bounds can keep it
            lo, hi = max(u_lo, (v_lo - de1) / dt), min(u_hi, (v_hi - de1) / dt)
            if lo > hi + FEASIBLE_SLACK:
                feasible = False
            u = min(max(u, lo), hi)
        de = de1 + u * dt
        e = e1 + de * dt
        q_out.append(r + e)
        qd_out.append(rd + de)
        qdd_out.append(rdd + u)
        joined = joined and abs(e) < JOINED and abs(de) * dt < JOINED
    return RejoinResult(q_out, qd_out, qdd_out, joined, feasible)


def extrapolate(
    command: tuple[np.ndarray | Sequence[float], ...], kind: str, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The controller's command one tick (``dt`` [s]) after ``command`` = (q, q̇, q̈).

    ``kind`` is the deadline policy's extrapolation: ``"acceleration"`` (constant q̈) or
    ``"velocity"`` (constant q̇, q̈ = 0). A client that predicts what the controller will
    execute after a miss runs the same arithmetic.
    """
    q, qd, qdd = (np.asarray(x, dtype=float) for x in command)
    if kind == "acceleration":
        return q + qd * dt + 0.5 * qdd * dt * dt, qd + qdd * dt, qdd
    return q + qd * dt, qd, np.zeros_like(qdd)


Command = tuple[Sequence[float], Sequence[float], Sequence[float]]  # q, q̇, q̈


@dataclass(frozen=True)
class QueuedRejoin:
    """The replacements :func:`plan_queued_rejoin` plans for commands already queued.

    Attributes:
        commands: (tick, q, q̇, q̈) to send, from the first target tick on, in tick order.
        joined: The last of them is the client's own command again.
        feasible: Every one keeps every bound (False: the client should stop).
        tail: The positions (q_k, q_{k-1}) [rad] the robot will have executed after the last
            of them, to go on from while not joined.
    """

    commands: list[tuple[int, list[float], list[float], list[float]]]
    joined: bool
    feasible: bool
    tail: tuple[list[float], list[float]]


def plan_queued_rejoin(
    tick: int,
    history: tuple[Sequence[float], Sequence[float]],
    executed: Command,
    queued: Mapping[int, Command],
    own: Callable[[int], Sequence[float] | None],
    passes: Callable[[int, Command, Sequence[float], Sequence[float]], bool],
    extrapolation: str,
    first: int,
    last: int,
    qd_bounds: tuple[Sequence[float], Sequence[float]],
    qdd_bounds: tuple[Sequence[float], Sequence[float]],
    dt: float,
) -> QueuedRejoin:
    """Lead link: replace the queued commands after the robot left the plan (docs/wire.md).

    The robot is at ``tick`` (its STATE said it executed, at ``tick`` - 1 and ``tick`` - 2, the
    positions ``history``, the last one by the command ``executed``). Until the replacements
    can be there (tick ``first``), it runs what it holds: each ``queued`` command if it
    ``passes`` the checks against what was executed (the controller's rule for commands
    planned before it showed the miss), else its extrapolation. From ``first`` on, each
    replacement comes back to the client's ``own`` trajectory (:func:`rejoin_step`), up to
    where it has rejoined or to ``last``.
    """
    q1, q2 = list(history[0]), list(history[1])
    command: Command = executed
    for k in range(tick, first):  # what the robot will do before the replacements arrive
        held = queued.get(k)
        if held is not None and passes(k, held, q1, q2):
            command = held
        else:
            command = extrapolate(command, extrapolation, dt)
        q1, q2 = [float(v) for v in command[0]], q1
    commands: list[tuple[int, list[float], list[float], list[float]]] = []
    feasible, joined = True, False
    for k in range(first, last + 1):
        target, target1, target2 = own(k), own(k - 1), own(k - 2)
        if target is None or target1 is None or target2 is None:
            break
        step = rejoin_step(q1, q2, target, target1, target2, qd_bounds, qdd_bounds, dt)
        commands.append((k, step.q, step.qd, step.qdd))
        feasible = feasible and step.feasible
        q1, q2 = step.q, q1
        if step.joined:
            joined = True
            break
    return QueuedRejoin(commands, joined, feasible, (q1, q2))
