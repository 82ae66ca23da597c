"""Alarms in the recording, where they happened: the alarm log, violation points, tick marks."""

from __future__ import annotations

import numpy as np
import rerun as rr

from monitor.recording.layout import ACCELERATION, VELOCITY, time_columns
from sas_base.style import rgb

MARKS_KEPT = 20  # ticks marked by a vertical line in the joint panels (violations, stops)
MARK_REACH = 1.25  # a mark runs from 1.25 x the lower bound to 1.25 x the upper one
MARKED_KINDS = {  # alarm kinds marked by a vertical line, and the line's label
    "bound_violation": "violation",
    "controller_stop": "controller stop",
    "communication_loss": "controller stop (link)",
}


class Marks:
    """The alarm log and the marks of one recording.

    Args:
        rec: The recording stream.
        bound_rows: Per joint, its (q̇⁻, q̇⁺, q̈⁻, q̈⁺) bounds as floats.
        dt: Tick [s].
        named: The entities whose series are named already (shared with the recorder).
    """

    def __init__(
        self, rec: rr.RecordingStream, bound_rows: list[tuple], dt: float, named: set[str]
    ) -> None:
        self.rec, self._bound_rows, self.dt, self._named = rec, bound_rows, dt, named
        self._marked: set[int] = set()  # ticks with a vertical line (mark_tick)

    def log_alarm(self, tick: int, text: str, level: str) -> None:
        """One line of the alarm log, at its tick."""
        self.rec.set_time("tick", sequence=max(tick, 0))
        self.rec.set_time("sim_time", duration=max(tick, 0) * self.dt)
        self.rec.log("alarms", rr.TextLog(text, level="WARN" if level == "warning" else "ERROR"))

    def show_alarm(self, alarm) -> None:
        """An alarm (:class:`monitor.recording.alarms.Alarm`) in the alarm log.

        A bound violation is also a labelled point where it happened (:meth:`mark_violation`).
        """
        self.log_alarm(alarm.tick, f"{alarm.kind}: {alarm.message}", alarm.severity)
        if alarm.kind in MARKED_KINDS:
            self.mark_tick(alarm.tick, MARKED_KINDS[alarm.kind])
        details = alarm.details
        joint, value = details.get("joint"), details.get("value")
        kind_ok = alarm.kind == "bound_violation" and isinstance(joint, int)
        if kind_ok and isinstance(value, int | float):
            self.mark_violation(alarm.tick, joint, str(details.get("quantity")), float(value))

    def mark_violation(self, tick: int, joint: int, quantity: str, value: float) -> None:
        """A labelled point where a bound broke, in that joint's panel.

        ``quantity`` is ``velocity`` or ``acceleration``, ``value`` in its unit.
        """
        if quantity not in ("velocity", "acceleration") or not 1 <= joint <= 6 or tick < 0:
            return
        entity = f"joints/j{joint}/{quantity}/violation"
        if entity not in self._named:
            label = f"violation (joint {joint} {quantity})"
            points = rr.SeriesPoints(
                names=[label], colors=[rgb("violation")], markers=["cross"], marker_sizes=[6.0]
            )
            self.rec.log(entity, points, static=True)
            self._named.add(entity)
        self.rec.set_time("tick", sequence=tick)
        self.rec.set_time("sim_time", duration=tick * self.dt)
        self.rec.log(entity, rr.Scalars([value]))

    def mark_tick(self, tick: int, what: str) -> None:
        """A vertical line at ``tick`` in every joint panel: a bound broke or the robot stopped.

        Each mark is its own series (two samples at one tick, from below the lower bound to
        above the upper one), so marks at different ticks are never joined. At most
        :data:`MARKS_KEPT` ticks are marked; a run that stops has one or two.
        """
        if tick < 0 or tick in self._marked or len(self._marked) >= MARKS_KEPT:
            return
        self._marked.add(tick)
        indexes = time_columns([tick, tick], self.dt)
        label = f"{what} (tick {tick})"
        for j, (lo, hi, lo2, hi2) in enumerate(self._bound_rows):
            for entity, low, high in ((VELOCITY[j], lo, hi), (ACCELERATION[j], lo2, hi2)):
                mark = f"{entity}/mark_{tick}"
                line = rr.SeriesLines(
                    names=[label],
                    colors=[rgb("violation")],
                    widths=[1.5],
                    aggregation_policy="Off",  # averaged, the two samples would be one point
                )
                self.rec.log(mark, line, static=True)
                span = MARK_REACH * np.array([low, high])
                self.rec.send_columns(
                    mark, indexes=indexes, columns=rr.Scalars.columns(scalars=span)
                )
