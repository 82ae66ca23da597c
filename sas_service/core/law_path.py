"""The joint path a planned time law is planned on: the plan's own deviated path (issue 40).

The hybrid (:mod:`sas_service.core.hybrid`) plans its time law (:mod:`sas_service.core.time_law`)
on the joints of the path it is about to run: the nominal references from the oldest command
still held to past the stop, each turned by the deviation Φ the plan had there and, past the
plan, by a Φ(s) that goes on to the look-ahead's Φ̂ (critically damped over
:data:`PHI_TICKS` path ticks, so that Φ(s) has no kink), solved on the motion's branch.

Between two ticks where a joint moves more than :data:`LAW_STEP` an exact path (no deviation)
is sampled finer, up to :data:`LAW_SPLIT` parts, each pose interpolated as the hybrid's clock
interpolates references (Hermite in position, geodesic in orientation): near the singular
point joint 4 turns fast within a tick. Measured on the Fig. 9 lines 1 mm from p̄ at budget 0:
per tick, the law needed ṡ below ``min_rate`` and the caps lost 12-16 s; sampled finer, the
law lost 0.44-0.49 s against TOPP-RA's 0.22-0.30 s.

Pure: numpy, pinocchio's SO(3) maps and an IK passed in.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from sas_base.kinematics import IkResult
from sas_service.core.linalg import rpy_matrix

PHI_TICKS = 150.0  # past the plan, the law's Φ(s) reaches Φ̂ over about these [path ticks]
LAW_STEP = 0.02  # [rad] a joint moving more than this in a tick: the path sampled finer
LAW_SPLIT = 32  # ... in at most this many parts a tick


class PlanDeviation(NamedTuple):
    """Φ(s) of the plan, and past it.

    Attributes:
        s: The held commands' path ticks, (k,), non-decreasing.
        phi: Their Φ [rad], (k, 3).
        phi_hat: The look-ahead's Φ̂ at the last one [rad], (3,).
        rate: dΦ/ds at the last one [rad / path tick], (3,).
    """

    s: np.ndarray
    phi: np.ndarray
    phi_hat: np.ndarray
    rate: np.ndarray

    @classmethod
    def of(cls, s: np.ndarray, phi: np.ndarray, phi_hat: np.ndarray) -> PlanDeviation:
        """From the held commands' path ticks and Φ, and the last Φ̂."""
        rate = np.zeros(3)
        if s.shape[0] >= 2 and s[-1] > s[-2]:
            rate = (phi[-1] - phi[-2]) / (s[-1] - s[-2])
        return cls(s, phi, phi_hat, rate)

    def at(self, s: float) -> list[float]:
        """Φ [rad] at path tick ``s``: the plan's, then on to Φ̂, critically damped."""
        if s <= self.s[-1]:
            return [float(np.interp(s, self.s, self.phi[:, c])) for c in range(3)]
        gap = self.phi[-1] - self.phi_hat
        u = (s - self.s[-1]) / PHI_TICKS
        return (self.phi_hat + (gap + (self.rate * PHI_TICKS + gap) * u) * math.exp(-u)).tolist()


def law_path(
    row: Callable[[int], np.ndarray | None],
    deviation: PlanDeviation,
    ik: Callable[[np.ndarray, np.ndarray, np.ndarray], IkResult],
    q_start: np.ndarray,
    first: int,
    end: int,
    dt: float,
    fine: bool,
) -> tuple[np.ndarray, np.ndarray] | None:
    """(joints (n, 6) [rad], their path ticks (n,)) from ``first`` to at most ``end``.

    Args:
        row: The reference values (24,) of a path tick, or None if not kept.
        deviation: Φ(s).
        ik: (position [m], ⁰R_tool, q near [rad]) -> the branch's IK, ranges not checked.
        q_start: Joints near the first pose [rad], (6,).
        first: The first path tick.
        end: The last path tick wanted.
        dt: Path tick [s].
        fine: Sample finer where a joint turns fast (an exact path).

    Returns:
        None if fewer than three ticks have references and IK solutions; the path stops at
        the first one that has not.
    """

    def solve(position: np.ndarray, rotation: np.ndarray, s: float, near: np.ndarray):
        phi = deviation.at(s)
        solved = ik(position, rotation @ rpy_matrix(phi[0], phi[1], phi[2]), near)
        return solved.q if solved.ok else None

    rows, joints, near = [], [], q_start
    for tick in range(first, end + 1):
        values = row(tick)
        if values is None:
            break
        q = solve(values[0:3], values[9:18].reshape(3, 3), float(tick), near)
        if q is None:
            break
        rows.append(values.copy())
        joints.append(q)
        near = q
    if len(joints) < 3:
        return None
    out_q, out_s = [joints[0]], [float(first)]
    for k in range(len(joints) - 1):
        moved = float(np.abs(joints[k + 1] - joints[k]).max())
        parts = min(LAW_SPLIT, math.ceil(moved / LAW_STEP)) if fine else 1
        near = joints[k]
        for part in range(1, parts):
            f = part / parts
            position, rotation = between(rows[k], rows[k + 1], f, dt)
            q = solve(position, rotation, first + k + f, near)
            if q is None:
                break
            out_q.append(q)
            out_s.append(first + k + f)
            near = q
        out_q.append(joints[k + 1])
        out_s.append(float(first + k + 1))
    return np.array(out_q), np.array(out_s)


def between(a: np.ndarray, b: np.ndarray, f: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(position [m], ⁰R_tool) a share ``f`` of the way between two consecutive references.

    ``a``, ``b`` are reference rows (p, v, a, R row-major, ω, α) one path tick ``dt`` [s]
    apart; as :func:`sas_service.core.time_scaling.reference_at`: Hermite in position,
    geodesic in orientation.
    """
    f2, f3 = f * f, f * f * f
    position = (
        (2 * f3 - 3 * f2 + 1) * a[0:3]
        + (f3 - 2 * f2 + f) * dt * a[3:6]
        + (-2 * f3 + 3 * f2) * b[0:3]
        + (f3 - f2) * dt * b[3:6]
    )
    ra, rb = a[9:18].reshape(3, 3), b[9:18].reshape(3, 3)
    return position, ra @ pin.exp3(f * pin.log3(ra.T @ rb))
