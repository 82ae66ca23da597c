"""Where references enter the SAS: each one checked against its tick and its neighbours.

:class:`ReferenceIntake` is the pure part of the SAS service's reference channel: it takes the
decoded references in arrival order and keeps, by tick, the first fault of each
(:mod:`sas_base.reference_checks`: t against the tick, v and a against p, ω and α against
⁰_TR; a body that does not decode). A pair (k−1, k) is checked when its second member
arrives, so a planner that sends out of order is checked all the same.

The SAS service stops the motion (a controlled stop, :attr:`SasStatus.REFERENCE_INVALID`) at
the first cycle whose references reach a faulty tick: the look-ahead's horizon, so the stop
starts before the bad sample would be followed. A reference that will not come (a gap in the
stream, the planner gone, nothing within the reference timeout) is recorded here too
(:meth:`ReferenceIntake.missing`) and stops the motion as :attr:`SasStatus.REFERENCE_MISSING`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sas_base.checks import StopReason
from sas_base.messages import CartesianReference
from sas_base.reference_checks import ReferenceFault, check_pair, check_time, pair_tolerances
from sas_service.core.linalg import F1, F2, F8, kernel, matmul, matvec

KEEP = 64  # references kept for the pair checks (the newest by tick)
# the compiled test passes a pair only this far inside every tolerance (in the field's unit):
# nearer the edge, or near a half turn per tick, the exact check_pair decides (and words it)
CLEAR_MARGIN = 1e-9
NEAR_HALF_TURN = 3.0  # [rad] a rotation per tick beyond this goes to check_pair at once


@njit(cache=True, nogil=True)
def _log3(r):  # pragma: no cover - compiled
    """The rotation vector of a rotation matrix ``r`` (3, 3) with an angle below π - 0.14."""
    w = np.empty(3)
    w[0], w[1], w[2] = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    cos = min(1.0, max(-1.0, 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)))
    theta = math.acos(cos)
    if theta < 1e-4:  # θ / (2 sin θ) = ½ (1 + θ²/6 + ...)
        scale = 0.5 * (1.0 + theta * theta / 6.0)
    else:
        scale = 0.5 * theta / math.sin(theta)
    for i in range(3):
        w[i] *= scale
    return w, theta


@kernel(F1, F1, F8, F2)
def pair_clear(before, after, dt, tolerances):  # pragma: no cover - compiled
    """Whether ``after`` (24 values, ``CartesianReference.values``) clearly agrees with ``before``.

    The four tests of :func:`sas_base.reference_checks.check_pair` (rows v, a, ω, α of
    ``tolerances`` (4, 2): absolute, relative), each passed by more than
    :data:`CLEAR_MARGIN`; False sends the pair to ``check_pair``, which has the last word.
    """
    r_before = np.ascontiguousarray(before[9:18]).reshape(3, 3)
    r_after = np.ascontiguousarray(after[9:18]).reshape(3, 3)
    log, theta = _log3(matmul(r_before.T, r_after))  # of R_beforeᵀ R_after
    if not theta < NEAR_HALF_TURN:  # also NaN
        return False
    spin = matvec(r_before, log)  # in the base frame
    rates = np.empty((4, 3))
    for i in range(3):
        rates[0, i] = (after[i] - before[i]) / dt
        rates[1, i] = (after[3 + i] - before[3 + i]) / dt
        rates[2, i] = spin[i] / dt
        rates[3, i] = (after[18 + i] - before[18 + i]) / dt
    ends = (3, 6, 18, 21)  # where v, a, ω, α start in the values
    for row in range(4):
        start = ends[row]
        largest = 0.0
        for i in range(3):
            largest = max(largest, abs(before[start + i]), abs(after[start + i]))
        slack = tolerances[row, 0] + tolerances[row, 1] * largest
        for i in range(3):
            low = min(before[start + i], after[start + i])
            high = max(before[start + i], after[start + i])
            excess = max(low - rates[row, i], rates[row, i] - high)
            if not excess < slack - CLEAR_MARGIN:  # also NaN
                return False
    return True


class ReferenceIntake:
    """The checks of one motion's references, as they arrive.

    Args:
        dt: The robot's tick [s].
    """

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self._tolerances = pair_tolerances()
        self.faults: dict[int, ReferenceFault] = {}
        self._recent: dict[int, CartesianReference] = {}
        self._first_fault: int | None = None

    def reset(self) -> None:
        """Forget everything (a new motion)."""
        self.faults.clear()
        self._recent.clear()
        self._first_fault = None

    def add(self, ref: CartesianReference) -> ReferenceFault | None:
        """Check a decoded reference; the fault it shows, if any (also kept by tick)."""
        tick = ref.tick
        fault = check_time(tick, ref.t, self.dt)
        if fault is None and (before := self._recent.get(tick - 1)) is not None:
            fault = self._pair(before, ref)
        if fault is None and (after := self._recent.get(tick + 1)) is not None:
            fault = self._pair(ref, after)
        self._recent[tick] = ref
        if len(self._recent) > KEEP:
            del self._recent[min(self._recent)]
        if fault is not None:
            self._keep(fault)
        return fault

    def _pair(self, before: CartesianReference, after: CartesianReference) -> ReferenceFault | None:
        """:func:`check_pair`, by its compiled clear-pass test first (a reference a tick)."""
        if pair_clear(before.values(), after.values(), self.dt, self._tolerances):
            return None
        return check_pair(before, after, self.dt)

    def reject(self, tick: int, reason: str) -> ReferenceFault:
        """A payload of ``tick`` whose body did not decode (``reason``, the decoder's)."""
        fault = ReferenceFault("payload", tick, 0.0, 0.0, f"reference tick {tick}: {reason}")
        self._keep(fault)
        return fault

    def missing(self, tick: int, newest: int, why: str) -> ReferenceFault:
        """The reference of ``tick`` will not come (``why``); ``newest``: the latest that did."""
        fault = ReferenceFault(
            "missing", tick, float(newest), float(tick), f"reference tick {tick} missing: {why}"
        )
        self._keep(fault)
        return fault

    def _keep(self, fault: ReferenceFault) -> None:
        self.faults.setdefault(fault.tick, fault)
        if self._first_fault is None or fault.tick < self._first_fault:
            self._first_fault = fault.tick

    def first_fault(self, up_to: int) -> ReferenceFault | None:
        """The earliest fault at a tick no later than ``up_to``, or None."""
        if self._first_fault is None or self._first_fault > up_to:
            return None
        return self.faults[self._first_fault]


def stop_reason(fault: ReferenceFault, tick: int) -> StopReason:
    """The controlled stop's reason, starting at robot tick ``tick``, for a reference fault."""
    return StopReason(
        kind="reference_missing" if fault.field == "missing" else "reference_invalid",
        tick=tick,
        message=f"SAS controlled stop at tick {tick}: {fault.message}",
        quantity=fault.field,
        value=fault.value,
        bound=fault.expected,
    )
