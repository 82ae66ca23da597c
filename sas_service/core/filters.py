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
   (Accepted only if the sample in between does not pass r.)
2. Otherwise, bang-bang below a *discrete* braking curve. In a frame where the target lies
   ahead (distance d > 0) and braking uses D = -a⁻ (the bound on the braking side), the
   largest next velocity w from which held decelerations within D can still stop on the
   sampling grid without passing r is computed exactly (:func:`_max_next_velocity`; the
   continuous curve w²/2D would allow stops shorter than a sample, which a sampled system
   cannot make, and overshoot). Apply the largest acceleration that keeps the next velocity
   below that w and below v⁺, above v⁻, and within [a⁻, a⁺]. The motion is the discrete
   minimum-time one: accelerate, cruise at the velocity bound, brake along the curve, whose
   last sample lands exactly on (r, 0).

The acceleration bounds are never left. The velocity bounds are kept whenever the velocity
starts inside them; if a new cycle's bounds exclude the current velocity, the filter returns
inside at the fastest rate the acceleration bounds allow.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from sas_service.core.bounds import EquivalentBounds
from sas_service.core.linalg import F1, F8, kernel

_EPS = 1e-12
LANDED = 1e-12  # [rad]: closer than this to the reference, at rest, counts as on it


class FilterState(NamedTuple):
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


@njit(cache=True, nogil=True)
def track(
    x: float, v: float, r: float, v_lo: float, v_hi: float, a_lo: float, a_hi: float, dt: float
) -> float:
    """Acceleration [units/s²] to hold over the next sample to track ``r`` (module docstring)."""
    e = x - r
    dt2 = dt * dt
    # 1. two-step landing, accepted only if the intermediate sample does not pass r
    u1 = -(e + 1.5 * v * dt) / dt2
    u2 = -v / dt - u1
    tol_lo = a_lo - 1e-9 * (1.0 + abs(a_lo))
    tol_hi = a_hi + 1e-9 * (1.0 + abs(a_hi))
    v1 = v + u1 * dt
    e1 = e + v * dt + 0.5 * u1 * dt2
    if (
        tol_lo <= u1 <= tol_hi
        and tol_lo <= u2 <= tol_hi
        and v_lo - _EPS <= v1 <= v_hi + _EPS
        and e1 * e >= 0.0
    ):
        return min(max(u1, a_lo), a_hi)
    # 2. bang-bang below the discrete braking curve, in a frame where r lies ahead
    d = -e
    if d < 0.0 or (d == 0.0 and v > 0.0):
        d, v = -d, -v
        v_lo, v_hi = -v_hi, -v_lo
        a_lo, a_hi = -a_hi, -a_lo
        sign = -1.0
    else:
        sign = 1.0
    w_max = _max_next_velocity(d, v, -a_lo, dt)
    u = min((w_max - v) / dt, (v_hi - v) / dt)
    u = max(u, (v_lo - v) / dt)
    return sign * min(max(u, a_lo), a_hi)


@njit(cache=True, nogil=True)
def _max_next_velocity(d: float, v: float, brake: float, dt: float) -> float:
    """Largest next velocity w from which held decelerations <= ``brake`` stop within ``d``.

    The next sample covers (v + w) dt / 2. Stopping from w = ν D dt on the sampling grid
    takes at least S(w) = D dt² (j² + (2j + 1)(ν - j)) / 2 with j = ⌊ν⌋ (j full samples at -D,
    then one at -(ν - j) D): the continuous w²/2D plus a sampling term. Solving
    d - (v + w) dt/2 = S(w) gives, with K = (d - v dt/2) / (D dt²) and j the integer with
    j(j+1)/2 <= K < (j+1)(j+2)/2, ν = j/2 + K/(j + 1).
    """
    reach = d - 0.5 * v * dt  # distance left if w = 0
    if brake <= _EPS or reach < 0.0:
        return min(0.0, 2.0 * d / dt - v)  # cannot brake (or must already): stop at r at best
    k_ratio = reach / (brake * dt * dt)
    j = math.floor(0.5 * (math.sqrt(1.0 + 8.0 * k_ratio) - 1.0))
    while j * (j + 1) > 2.0 * k_ratio:  # guard the floor against rounding
        j -= 1
    while (j + 1) * (j + 2) <= 2.0 * k_ratio:
        j += 1
    return (0.5 * j + k_ratio / (j + 1)) * brake * dt


def filter_step(
    state: FilterState, reference: np.ndarray, bounds: EquivalentBounds, dt: float
) -> FilterState:
    """One sample of the three filters: the state at the next tick.

    The returned ``acceleration`` is Φ̈ for the current tick (held until the next one).
    """
    position, velocity, acc = _filter_step(
        state.position,
        state.velocity,
        np.asarray(reference, dtype=np.float64),
        bounds.velocity_lower,
        bounds.velocity_upper,
        bounds.acceleration_lower,
        bounds.acceleration_upper,
        float(dt),
    )
    return FilterState(position=position, velocity=velocity, acceleration=acc)


@kernel(F1, F1, F1, F1, F1, F1, F1, F8)
def _filter_step(
    position, velocity, reference, v_lo, v_hi, a_lo, a_hi, dt
):  # pragma: no cover - compiled
    """(Φ, Φ̇) at the next tick and Φ̈ held until then, component by component."""
    n = position.shape[0]
    next_position, next_velocity, acc = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        x, v, r = position[i], velocity[i], reference[i]
        u = track(x, v, r, v_lo[i], v_hi[i], a_lo[i], a_hi[i], dt)
        x_next = x + v * dt + 0.5 * u * dt * dt
        v_next = v + u * dt
        # landed to within rounding (the two-step landing is exact in real arithmetic): snap
        # to the reference, so "at rest on the reference" is exact, not a denormal away
        if abs(x_next - r) < LANDED and abs(v_next) < LANDED / dt:
            x_next, v_next = r, 0.0
        acc[i], next_position[i], next_velocity[i] = u, x_next, v_next
    return next_position, next_velocity, acc
