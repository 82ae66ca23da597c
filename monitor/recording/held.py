"""Telemetry held until the robot executed its tick: the views show what ran, not what was sent.

Live, the SAS's telemetry runs ahead of the robot (the lead link): each sample waits until
the robot executed its tick (:meth:`HeldTelemetry.release`), and a sample of a tick the robot
never executed (after a stop) is never drawn.
"""

from __future__ import annotations

import numpy as np

TELEMETRY_HELD = 5_000  # telemetry rows held for the robot to execute (10 s at 500 Hz)

Rows = tuple[np.ndarray, np.ndarray]  # ticks (n,), rows (n, w)


class HeldTelemetry:
    """The telemetry rows of ticks the robot has not executed yet (at most about 10 s)."""

    def __init__(self) -> None:
        self.drop()

    def add(self, ticks: np.ndarray, rows: np.ndarray) -> list[Rows]:
        """Hold these rows; those of ticks executed already come back at once."""
        self._held.append((np.asarray(ticks), rows))
        released = self.release(self._executed_through)  # what came after its tick's state
        while self._held_rows > TELEMETRY_HELD and len(self._held) > 1:  # the oldest go
            self._held_rows -= len(self._held.pop(0)[0])
        return released

    def release(self, tick: int) -> list[Rows]:
        """The robot executed every tick up to ``tick``: the rows held up to there."""
        self._executed_through = max(self._executed_through, tick)
        released: list[Rows] = []
        kept: list[Rows] = []
        for ticks, rows in self._held:
            done = ticks <= tick
            if done.any():
                released.append((ticks[done], rows[done]))
            if not done.all():
                kept.append((ticks[~done], rows[~done]))
        self._held = kept
        self._held_rows = sum(len(t) for t, _ in kept)
        return released

    def drop(self) -> None:
        """Forget the rows of ticks not executed (a new motion starts, or the run ended)."""
        self._held: list[Rows] = []
        self._held_rows = 0
        self._executed_through = -1  # the last tick the robot executed (this motion)
