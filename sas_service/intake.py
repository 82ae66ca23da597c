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

from sas_base.checks import StopReason
from sas_base.messages import CartesianReference
from sas_base.reference_checks import ReferenceFault, check_pair, check_time

KEEP = 64  # references kept for the pair checks (the newest by tick)


class ReferenceIntake:
    """The checks of one motion's references, as they arrive.

    Args:
        dt: The robot's tick [s].
    """

    def __init__(self, dt: float) -> None:
        self.dt = dt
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
            fault = check_pair(before, ref, self.dt)
        if fault is None and (after := self._recent.get(tick + 1)) is not None:
            fault = check_pair(ref, after, self.dt)
        self._recent[tick] = ref
        if len(self._recent) > KEEP:
            del self._recent[min(self._recent)]
        if fault is not None:
            self._keep(fault)
        return fault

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
