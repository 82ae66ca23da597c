"""The hybrid's planned time law: the fastest path speed ṡ(s) a joint path allows (TOPP).

Given the joints q(τ) of a path sampled at every path tick (τ = s dt, the nominal time law's
own time), the commanded joint motion on a time law s(t) is

    q̇ = q' ṡ,      q̈ = q' s̈ + q'' ṡ²          (q' = dq/dτ, q'' = d²q/dτ²)

and with x = ṡ² the law is a path in the (s, x) plane, x_{i+1} = x_i + 2 s̈_i dt over one path
tick. The fastest law under |q̇| and q̈ bounds is found the way time-optimal path
parameterisation by reachability analysis does it (Pham and Pham, "A New Approach to
Time-Optimal Path Parameterization based on Reachability Analysis", IEEE T-RO 2018; here
with one variable a grid point, so each step is a bisection, not an LP):

1. the *backward pass* (:func:`controllable_speeds`): X_i, the largest x at grid point i
   from which some admissible s̈ reaches an x <= X_{i+1}, so that a law below X can always
   brake in time for everything after it (X_{n-1}: the velocity limit there);
2. the *forward pass* (:func:`fastest_law`): from the speed the commands have, the largest
   admissible s̈ at every point that keeps the next x below X: slow as late as possible,
   recover as early as possible;
3. optionally (``window``), the *smoothing* (:func:`smooth_below`): a moving minimum and then
   a moving mean of ṡ, pointwise below the law, so that s̈ changes in ramps, not steps. It
   does not keep the accelerations exactly (up to 25 % over the planned share measured on
   Table I's B2 rows): the hybrid uses it only while the SAS moves Φ, whose filter a step of
   s̈ (a step of every q̈) disturbs, and the cycle's checks and the replays catch the rest.

The joints' accelerations are kept at both ends of every interval (TOPP-RA's first-order
interpolation scheme), which on the paper's lines keeps the executed law within 1-3 % of
the share of the bounds it was planned on (at the collocation points alone: up to 45 % over).

All pure, on numpy arrays; the passes are compiled (numba). :class:`RateLaw` holds the result
for the hybrid's clock (:mod:`sas_service.core.hybrid`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from sas_service.core.linalg import F1, F2, F8, kernel

_FLAT = 1e-9  # [rad/s]: a joint moving slower than this per unit ṡ bounds no s̈


@njit(cache=True, nogil=True)
def _derivatives(q, tau):  # pragma: no cover - compiled
    """(q' (n, 6) [rad/s], q'' (n, 6) [rad/s²]) by central differences at path times ``tau``.

    The grid may be uneven (finer where the joints move fast): the three-point formulas.
    """
    n = q.shape[0]
    d1 = np.zeros_like(q)
    d2 = np.zeros_like(q)
    for i in range(n):
        for j in range(q.shape[1]):
            if i == 0 or i == n - 1:
                lo, hi = max(i - 1, 0), min(i + 1, n - 1)
                d1[i, j] = (q[hi, j] - q[lo, j]) / (tau[hi] - tau[lo])
                continue
            h0, h1 = tau[i] - tau[i - 1], tau[i + 1] - tau[i]
            back, ahead = (q[i, j] - q[i - 1, j]) / h0, (q[i + 1, j] - q[i, j]) / h1
            d1[i, j] = (back * h1 + ahead * h0) / (h0 + h1)
            d2[i, j] = 2.0 * (ahead - back) / (h0 + h1)
    if n >= 3:
        for j in range(q.shape[1]):
            d2[0, j] = d2[1, j]
            d2[n - 1, j] = d2[n - 2, j]
    return d1, d2


@njit(cache=True, nogil=True)
def _rate_change_range(d1, d2, x, qdd_lower, qdd_upper, u_max):  # pragma: no cover
    """(lowest, highest) s̈ [1/s] the joints allow at x = ṡ² (lowest > highest: none)."""
    low, high = -u_max, u_max
    for j in range(d1.shape[0]):
        lo, hi = qdd_lower[j] - d2[j] * x, qdd_upper[j] - d2[j] * x
        if abs(d1[j]) < _FLAT:
            if lo > 0.0 or hi < 0.0:
                return 1.0, -1.0
            continue
        if d1[j] > 0.0:
            low, high = max(low, lo / d1[j]), min(high, hi / d1[j])
        else:
            low, high = max(low, hi / d1[j]), min(high, lo / d1[j])
    return low, high


@njit(cache=True, nogil=True)
def _speed_limits(d1, qd_lower, qd_upper, rate_max):  # pragma: no cover - compiled
    """The largest ṡ² point by point, from the velocity bounds and ``rate_max``."""
    n = d1.shape[0]
    limits = np.empty(n)
    for i in range(n):
        x = rate_max * rate_max
        for j in range(d1.shape[1]):
            v = d1[i, j]
            if v > _FLAT:
                x = min(x, (qd_upper[j] / v) ** 2)
            elif v < -_FLAT:
                x = min(x, (qd_lower[j] / v) ** 2)
        limits[i] = x
    return limits


@njit(cache=True, nogil=True)
def _interval_range(d1, d2, e1, e2, x, qdd_lower, qdd_upper, dt, u_max):  # pragma: no cover
    """(lowest, highest) s̈ [1/s] over one interval, from x = ṡ² at its start.

    The joints' accelerations are kept at both ends of the interval (TOPP-RA's first-order
    interpolation scheme): at the start with (q', q'') = (``d1``, ``d2``), at the end with
    (``e1``, ``e2``) and x + 2 s̈ dt, i.e. coefficients e1 + 2 dt e2 on s̈ and e2 on x.
    """
    low, high = _rate_change_range(d1, d2, x, qdd_lower, qdd_upper, u_max)
    end = np.empty(d1.shape[0])
    for j in range(d1.shape[0]):
        end[j] = e1[j] + 2.0 * dt * e2[j]
    low2, high2 = _rate_change_range(end, e2, x, qdd_lower, qdd_upper, u_max)
    return max(low, low2), min(high, high2)


@njit(cache=True, nogil=True)
def _brakes(d1, d2, e1, e2, x, reach, qdd_lower, qdd_upper, dt, u_max):  # pragma: no cover
    """Whether at x = ṡ² some admissible s̈ takes the next tick's x to ``reach`` or below."""
    u_lo, u_hi = _interval_range(d1, d2, e1, e2, x, qdd_lower, qdd_upper, dt, u_max)
    u_lo = max(u_lo, -x / (2.0 * dt))  # x may not go below zero
    return u_lo <= u_hi and x + 2.0 * dt * u_lo <= reach


@kernel(F2, F1, F1, F1, F1, F1, F8)
def controllable_speeds(
    q, tau, qd_lower, qd_upper, qdd_lower, qdd_upper, u_max
):  # pragma: no cover - compiled
    """X (n,): the largest ṡ² at each path tick from which the rest can keep the bounds.

    Args:
        q: Joints along the path [rad], (n, 6), n >= 3.
        tau: Their path times [s], (n,), increasing.
        qd_lower: Joint velocity lower bounds [rad/s], (6,).
        qd_upper: Joint velocity upper bounds [rad/s], (6,).
        qdd_lower: Joint acceleration lower bounds [rad/s²], (6,).
        qdd_upper: Joint acceleration upper bounds [rad/s²], (6,).
        u_max: |s̈| at most [1/s].
    """
    d1, d2 = _derivatives(q, tau)
    limits = _speed_limits(d1, qd_lower, qd_upper, 1.0)
    n = q.shape[0]
    top = np.empty(n)
    top[n - 1] = limits[n - 1]
    for i in range(n - 2, -1, -1):
        e1, e2 = d1[i + 1], d2[i + 1]
        dt = tau[i + 1] - tau[i]
        if _brakes(d1[i], d2[i], e1, e2, limits[i], top[i + 1], qdd_lower, qdd_upper, dt, u_max):
            top[i] = limits[i]
            continue
        low, high = 0.0, limits[i]  # the x that can brake form an interval [0, x*]
        while high - low > 1e-12 * max(1.0, high):
            x = 0.5 * (low + high)
            if _brakes(d1[i], d2[i], e1, e2, x, top[i + 1], qdd_lower, qdd_upper, dt, u_max):
                low = x
            else:
                high = x
        top[i] = low
    return top


@kernel(F2, F1, F1, F1, F1, F8, F8, F8)
def fastest_law(
    q, tau, top, qdd_lower, qdd_upper, u_max, x_start, x_floor
):  # pragma: no cover - compiled
    """The ṡ² (n,) of the fastest law from ``x_start`` that stays below ``top``.

    Args:
        q: Joints along the path [rad], (n, 6).
        tau: Their path times [s], (n,), increasing.
        top: :func:`controllable_speeds` of ``q``.
        qdd_lower: Joint acceleration lower bounds [rad/s²], (6,).
        qdd_upper: Joint acceleration upper bounds [rad/s²], (6,).
        u_max: |s̈| at most [1/s].
        x_start: ṡ² at the first tick.
        x_floor: ṡ² at least (the hybrid's slowest path speed, squared).
    """
    d1, d2 = _derivatives(q, tau)
    n = q.shape[0]
    x = np.empty(n)
    x[0] = x_start
    for i in range(n - 1):
        dt = tau[i + 1] - tau[i]
        u_lo, u_hi = _interval_range(
            d1[i], d2[i], d1[i + 1], d2[i + 1], x[i], qdd_lower, qdd_upper, dt, u_max
        )
        u = min(u_hi, (top[i + 1] - x[i]) / (2.0 * dt))
        u = max(u, -u_max)  # above ``top`` (a late start): brake as hard as allowed
        x[i + 1] = max(x[i] + 2.0 * dt * u, x_floor)
    return x


def smooth_below(rates: np.ndarray, window: int) -> np.ndarray:
    """A moving minimum, then a moving mean, of ``rates`` over ``window`` ticks each side.

    The mean of the minima over a window is at most the minimum at its centre's, so the
    result never exceeds ``rates``; its steps are spread over 2 ``window`` + 1 ticks. The
    first value is kept (the law starts at the speed the commands have).
    """
    if window <= 0 or rates.shape[0] < 3:
        return rates.copy()
    n, w = rates.shape[0], window
    padded = np.concatenate([np.full(w, rates[0]), rates, np.full(w, rates[-1])])
    view = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1)
    eroded = view.min(axis=1)
    padded = np.concatenate([np.full(w, eroded[0]), eroded, np.full(w, eroded[-1])])
    smooth = np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1).mean(axis=1)
    smooth = np.minimum(smooth[:n], rates)
    smooth[0] = rates[0]
    return smooth


@dataclass(frozen=True)
class RateLaw:
    """A planned ṡ along the path: ``rates[i]`` at path tick ``first + i`` (or ``ticks[i]``).

    Attributes:
        first: The path tick of ``rates[0]``.
        rates: ṡ at those points, in (0, 1].
        ticks: The points' path ticks, increasing (None: every tick from ``first``); finer
            than a tick where the joints move fast.
    """

    first: int
    rates: np.ndarray
    ticks: np.ndarray | None = None

    @property
    def points(self) -> np.ndarray:
        """The path ticks of ``rates``."""
        if self.ticks is not None:
            return self.ticks
        return np.arange(self.first, self.first + self.rates.shape[0], dtype=float)

    @property
    def end(self) -> float:
        """The last path tick the law covers."""
        if self.ticks is not None:
            return float(self.ticks[-1])
        return self.first + self.rates.shape[0] - 1

    def rate_at(self, s: float) -> float:
        """ṡ at path time ``s`` [ticks], linear between points.

        Past the end: 1. Before the start: the first value.
        """
        if s >= self.end:
            return 1.0 if s > self.end else float(self.rates[-1])
        if self.ticks is None:
            u = max(0.0, s - self.first)
            i = int(math.floor(u))
            f = u - i
        else:
            if s <= self.ticks[0]:
                return float(self.rates[0])
            i = int(np.searchsorted(self.ticks, s, side="right")) - 1
            f = (s - self.ticks[i]) / (self.ticks[i + 1] - self.ticks[i])
        return float((1.0 - f) * self.rates[i] + f * self.rates[i + 1])

    def below(self, other: RateLaw | None) -> RateLaw:
        """The pointwise minimum of this law and ``other`` over this one's points.

        ``other`` bounds nothing before its first point.
        """
        if other is None:
            return self
        start = float(other.points[0])
        theirs = np.array([other.rate_at(t) if t >= start else 1.0 for t in self.points])
        return RateLaw(self.first, np.minimum(self.rates, theirs), self.ticks)


Bounds = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # q̇ low, high; q̈ low, high


def _times(n: int, dt: float, ticks: np.ndarray | None) -> np.ndarray:
    """Path times [s] of ``n`` points: ``ticks`` · dt, or every tick."""
    if ticks is None:
        return np.arange(n, dtype=float) * dt
    return np.ascontiguousarray(ticks, dtype=float) * dt


def backward(
    q: np.ndarray, bounds: Bounds, dt: float, u_max: float, ticks: np.ndarray | None = None
) -> np.ndarray:
    """X (n,): :func:`controllable_speeds` of joints ``q`` (n, 6) [rad], with ṡ <= 1.

    ``ticks``: the points' path ticks (None: consecutive ticks); ``dt`` the path tick [s].
    """
    qd_lo, qd_hi, qdd_lo, qdd_hi = (np.ascontiguousarray(b, dtype=float) for b in bounds)
    q = np.ascontiguousarray(q, dtype=float)
    tau = _times(q.shape[0], dt, ticks)
    return controllable_speeds(q, tau, qd_lo, qd_hi, qdd_lo, qdd_hi, u_max)


def forward(
    q: np.ndarray,
    first: int,
    top: np.ndarray,
    bounds: Bounds,
    dt: float,
    u_max: float,
    rate_start: float,
    rate_floor: float,
    window: int = 0,
    ticks: np.ndarray | None = None,
) -> RateLaw:
    """The :class:`RateLaw` from ``rate_start`` at path tick ``first``, below ``top``.

    Args:
        q: Joints along the path from ``first`` [rad], (n, 6).
        first: The path tick of ``q[0]``.
        top: :func:`backward` of ``q``.
        bounds: (q̇ lower, q̇ upper, q̈ lower, q̈ upper) [rad/s, rad/s²], each (6,).
        dt: Path tick [s].
        u_max: |s̈| at most [1/s].
        rate_start: ṡ at ``first``.
        rate_floor: ṡ at least.
        window: :func:`smooth_below`'s half-width [points]; 0: the law as planned.
        ticks: The points' path ticks (None: consecutive ticks from ``first``).
    """
    _, _, qdd_lo, qdd_hi = (np.ascontiguousarray(b, dtype=float) for b in bounds)
    x = fastest_law(
        np.ascontiguousarray(q, dtype=float),
        _times(q.shape[0], dt, ticks),
        np.ascontiguousarray(top, dtype=float),
        qdd_lo,
        qdd_hi,
        u_max,
        rate_start * rate_start,
        rate_floor * rate_floor,
    )
    rates = smooth_below(np.minimum(np.sqrt(np.maximum(x, 0.0)), 1.0), window)
    points = None if ticks is None else np.ascontiguousarray(ticks, dtype=float)
    return RateLaw(first, rates, points)
