"""Nonlinear Filtering System (NFS): bounded second-order tracking filters.

One scalar filter per component of Φ tracks the OM's candidate Φ̂ while keeping Φ̇ in
[v⁻, v⁺] and Φ̈ in [a⁻, a⁺] (v⁻ <= 0 <= v⁺, a⁻ <= 0 <= a⁺), bounds that the EBE changes every
cycle and that are asymmetric. It is a discrete-time filter in the spirit of the paper's
ref. [33] and of the discrete-time nonlinear filters of Zanasi, Guarino Lo Bianco and Tonielli
(Automatica, 2000), derived here for a piecewise-constant acceleration u held over each
sample time dt, for which the integration below is exact:

    x⁺ = x + v dt + u dt²/2,    v⁺ = v + u dt.

Each step, with e = x - r:

1. Two-step landing. The accelerations u₁ = -(e + 1.5 v dt)/dt², u₂ = -v/dt - u₁ bring the
   state exactly to (r, 0) in two samples. If both lie within [a⁻, a⁺] and v + u₁dt within
   [v⁻, v⁺], apply u₁. Near the target this is the whole filter: no overshoot, no
   chattering, and at rest on a constant reference u = 0 exactly.
2. Otherwise, bang-bang with a braking curve. In a frame where the target lies ahead
   (distance d > 0) and braking uses D = -a⁻ (the bound on the braking side), the largest
   next velocity w from which braking at D still stops before the target satisfies
   w² + D dt w + D v dt - 2 D d <= 0 (exact for held accelerations). Apply the largest
   acceleration that keeps the next velocity below that w and below v⁺, above v⁻, and within
   [a⁻, a⁺]. Since the integration is exact, a state on the braking curve stays on it under
   u = -D, and it reaches the landing region of step 1: the motion is the discrete
   minimum-time one (accelerate, cruise at the velocity bound, brake) up to the final sample.

The acceleration bounds are never left. The velocity bounds are kept whenever the velocity
starts inside them; if a new cycle's bounds exclude the current velocity, the filter returns
inside at the fastest rate the acceleration bounds allow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sas_service.bounds import EquivalentBounds

_EPS = 1e-12


@dataclass(frozen=True)
class FilterState:
    """State of the three filters.

    Attributes:
        position: Φ [rad], (3,).
        velocity: Φ̇ [rad/s], (3,).
        acceleration: Φ̈ held over the sample that led to this state [rad/s²], (3,).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray

    @classmethod
    def at_rest(cls) -> FilterState:
        """Φ = Φ̇ = Φ̈ = 0."""
        return cls(np.zeros(3), np.zeros(3), np.zeros(3))


def track(
    x: float, v: float, r: float, v_lo: float, v_hi: float, a_lo: float, a_hi: float, dt: float
) -> float:
    """Acceleration [units/s²] to hold over the next sample to track ``r`` (module docstring)."""
    e = x - r
    dt2 = dt * dt
    u1 = -(e + 1.5 * v * dt) / dt2
    u2 = -v / dt - u1
    tol_lo = a_lo - 1e-9 * (1.0 + abs(a_lo))
    tol_hi = a_hi + 1e-9 * (1.0 + abs(a_hi))
    v1 = v + u1 * dt
    if tol_lo <= u1 <= tol_hi and tol_lo <= u2 <= tol_hi and v_lo - _EPS <= v1 <= v_hi + _EPS:
        return min(max(u1, a_lo), a_hi)
    d = -e
    if d < 0.0 or (d == 0.0 and v > 0.0):
        d, v = -d, -v
        v_lo, v_hi = -v_hi, -v_lo
        a_lo, a_hi = -a_hi, -a_lo
        sign = -1.0
    else:
        sign = 1.0
    brake = -a_lo
    disc = brake * brake * dt2 + 8.0 * brake * d - 4.0 * brake * v * dt
    if disc < 0.0:
        u = a_lo  # overshoot cannot be avoided: brake as hard as allowed
    else:
        w_max = 0.5 * (-brake * dt + math.sqrt(disc))
        u = min((w_max - v) / dt, (v_hi - v) / dt)
        u = max(u, (v_lo - v) / dt)
        u = min(max(u, a_lo), a_hi)
    return sign * u


def filter_step(
    state: FilterState, reference: np.ndarray, bounds: EquivalentBounds, dt: float
) -> FilterState:
    """One sample of the three filters: the state at the next tick.

    The returned ``acceleration`` is Φ̈ for the current tick (held until the next one).
    """
    acc = np.array(
        [
            track(
                state.position[i],
                state.velocity[i],
                reference[i],
                bounds.velocity_lower[i],
                bounds.velocity_upper[i],
                bounds.acceleration_lower[i],
                bounds.acceleration_upper[i],
                dt,
            )
            for i in range(3)
        ]
    )
    return FilterState(
        position=state.position + state.velocity * dt + 0.5 * acc * dt * dt,
        velocity=state.velocity + acc * dt,
        acceleration=acc,
    )
