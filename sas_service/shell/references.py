"""The SAS service's reference window: references kept by tick as they arrive, checked.

References arrive in a FIFO channel drained by the compute thread (a bounded number per
tick), never in Zenoh's callback, so a planner's burst cannot delay the control path. Each is
checked where it enters (:class:`~sas_service.shell.intake.ReferenceIntake`); one beyond the
window a planner may keep (``wire.MAX_REFERENCES_AHEAD``) is dropped by its header, undecoded.
The window also tells which reference a cycle waits for, and when one will not come.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from sas_base import wire
from sas_base.messages import CartesianReference
from sas_base.reference_checks import ReferenceFault
from sas_base.wire import MessageType
from sas_service.core.hybrid import HybridRunner
from sas_service.shell.intake import ReferenceIntake

MAX_DUE_WAITS = 100_000  # reference ticks whose due waits are kept (a flood cannot grow more)
GAP_TICKS = 25  # a reference this many ticks past a missing one has arrived: it will not come
FAR_DROPS_PER_DRAIN = 2000  # references beyond the window dropped per drain at most (~2 ms)


class ReferenceWindow:
    """The references of the motion under way, by tick, and the record of those received.

    Args:
        sub: The reference subscriber (a FIFO channel).
        dt: The tick [s].
        lock: The service's lock (the window is pruned under it).
        alarm: ``alarm(kind, message, tick)`` of the service.
        reject: ``reject(reason)`` of the service (a malformed payload).

    Attributes:
        by_tick: tick → (reference, its ``last`` flag), the first one of each tick.
        last_tick: The path's last tick, once its last reference arrived (None before).
        received: This motion's references as received (the record query's).
        due_waits: reference tick → how often the SAS waited for it while the robot ran with
            no command left beyond its current tick (the window rule, measured; docs/wire.md).
        duplicates, far: References dropped: a second one of a tick; beyond the window.
    """

    def __init__(
        self,
        sub,
        dt: float,
        lock: threading.Condition,
        alarm: Callable[[str, str, int], None],
        reject: Callable[[str], None],
    ) -> None:
        self.sub, self._lock, self._alarm, self._reject = sub, lock, alarm, reject
        self.intake = ReferenceIntake(dt)  # each reference checked as it enters
        self.by_tick: dict[int, tuple[CartesianReference, bool]] = {}
        self._lowest = 0  # no reference kept is older than this tick
        self.last_tick: int | None = None
        self.received: list[bytes] = []
        self.due_waits: dict[int, int] = {}
        self.duplicates = 0
        self.far = 0  # beyond wire.MAX_REFERENCES_AHEAD of the cursor: dropped

    def new_motion(self) -> None:
        """A new motion: its checks and record start over from the references kept."""
        self.due_waits = {}
        self.intake.reset()
        for _, (ref, _last) in sorted(self.by_tick.items()):
            self.intake.add(ref)
        # references of the new motion may be buffered already: keep those
        self.received = [
            wire.encode_reference(r, last=last) for _, (r, last) in sorted(self.by_tick.items())
        ]

    def drain(self, limit: int, cursor: int) -> int:
        """Decode up to ``limit`` references waiting in the channel; how many there were.

        ``cursor`` is the oldest reference tick the SAS still needs: the window a planner
        may keep counts from it.
        """
        count = dropped = 0
        beyond = cursor + wire.MAX_REFERENCES_AHEAD  # the last tick the window may reach
        while count < limit:
            sample = self.sub.try_recv()
            if sample is None:
                break
            payload = sample.payload.to_bytes()
            # beyond the window the contract allows: dropped by its header, not decoded (a
            # flood of them then drains at about a microsecond each, and holds no memory)
            ahead = wire.peek_tick(payload, MessageType.REFERENCE)
            if ahead is not None and ahead > beyond:
                self.far += 1
                self._alarm(
                    "reference_beyond_window",
                    f"reference of tick {ahead}: {ahead - cursor} ticks beyond the SAS's tick"
                    f" {cursor}, more than the {wire.MAX_REFERENCES_AHEAD} a planner's window"
                    " may be: dropped",
                    cursor,
                )
                dropped += 1
                if dropped >= FAR_DROPS_PER_DRAIN:  # a bounded time per call, flood or not
                    break
                continue
            count += 1
            self._take(payload)
        return count + dropped

    def _take(self, payload: bytes) -> None:
        """Decode, check and keep one reference (the first one of its tick)."""
        decoded = wire.decode_reference(payload)
        if isinstance(decoded, wire.Rejection):
            self._reject(decoded.reason)
            if decoded.tick is not None:  # a body that failed: the motion stops before it
                self.intake.reject(decoded.tick, decoded.reason)
            return
        tick = decoded.reference.tick
        if tick in self.by_tick:
            self.duplicates += 1
            return  # the first one of a tick is kept
        self.intake.add(decoded.reference)
        self.by_tick[tick] = (decoded.reference, decoded.last)
        self._lowest = min(self._lowest, tick)
        self.received.append(payload)
        if decoded.last:
            self.last_tick = tick

    def missing_ticks(self, runner: HybridRunner) -> list[int]:
        """The ticks the runner's next cycle needs that have not arrived, in order."""
        return [t for t in runner.needed(self.last_tick) if t not in self.by_tick]

    def fault(self, runner: HybridRunner) -> ReferenceFault | None:
        """The first reference fault within what the next cycle needs (None: none)."""
        needed = runner.needed(self.last_tick)
        return self.intake.first_fault(max(needed)) if needed else None

    def ready(self, runner: HybridRunner) -> bool:
        """Whether the next cycle can run: its references are here, or one is faulty."""
        if self.fault(runner) is not None:
            return True
        return all(t in self.by_tick for t in runner.needed(self.last_tick))

    def missing(
        self, runner: HybridRunner, timed_out: bool, planner_gone: bool, timeout: float
    ) -> ReferenceFault | None:
        """A reference the next cycle needs that will not come (None: it may yet).

        It will not when the planner's token has gone, when a reference :data:`GAP_TICKS` or
        more later has arrived (one planner's stream arrives in order: a gap), or after the
        reference timeout [s]. Only with references to stop from (the robot is moving).
        """
        if not self.by_tick:
            return None
        missing = self.missing_ticks(runner)
        if not missing:
            return None
        tick, newest = missing[0], max(self.by_tick)
        if planner_gone:
            why = "the planner's liveliness token went away"
        elif newest >= tick + GAP_TICKS:
            why = f"a gap in the planner's stream (tick {newest} arrived)"
        elif timed_out:  # the window never reached it: a due wait too, robot running or not
            why = f"not there after {timeout:g} s"
            self.due_waits[tick] = self.due_waits.get(tick, 0) + 1
        else:
            return None
        return self.intake.missing(tick, newest, why)

    def count_due(self, runner: HybridRunner) -> None:
        """Count a wait the robot notices: it runs and has no command queued ahead."""
        missing = self.missing_ticks(runner)
        if missing and len(self.due_waits) < MAX_DUE_WAITS:
            self.due_waits[missing[0]] = self.due_waits.get(missing[0], 0) + 1

    def needed(
        self, runner: HybridRunner
    ) -> tuple[dict[int, CartesianReference], ReferenceFault | None] | None:
        """Once :meth:`ready`: the next cycle's references by tick and a fault among them.

        A fault up to the last reference needed is returned with the oldest reference kept
        (the cycle starts a controlled stop from it); None: nothing to stop from yet. The
        references older than the runner's oldest kept tick are dropped.
        """
        ticks = runner.needed(self.last_tick)  # once: the fault's horizon and the references
        fault = self.intake.first_fault(max(ticks)) if ticks else None
        if fault is not None:
            if not self.by_tick:
                return None  # nothing to stop from yet
            lowest = min(self.by_tick)
            return {lowest: self.by_tick[lowest][0]}, fault
        with self._lock:
            needed = {t: self.by_tick[t][0] for t in ticks}
            keep = runner.oldest_kept  # a replay may go back there
            if self._lowest < keep:  # only then can one be older: no scan of the window a tick
                if keep - self._lowest <= len(self.by_tick):  # by tick: usually one or two
                    for old in range(self._lowest, keep):
                        self.by_tick.pop(old, None)
                else:
                    for old in [k for k in self.by_tick if k < keep]:
                        del self.by_tick[old]
                self._lowest = keep
        return needed, None
