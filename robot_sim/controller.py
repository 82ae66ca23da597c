"""The controller's checks, as pure logic: bounds, backward differences, deadlines.

Like a real robot controller (libfranka's checks are the model), each tick the commanded
position, velocity and acceleration are checked against the configured bounds, and so are the
backward differences of the commanded positions. A violation means a controlled stop. The
command checks themselves are :mod:`sas_base.checks`, the same code every runner judges
commands with.
"""

from __future__ import annotations

from sas_base.checks import CommandChecker, StopReason

__all__ = ["CommandChecker", "DeadlineCounter", "StopReason"]

MISSES_BEFORE_STOP = 10  # 20 ms at 500 Hz, as Franka's and UR's controllers do
FIRST_COMMAND_TOLERANCE = 1e-9  # [rad]


class DeadlineCounter:
    """Counts missed deadlines; a stop after :data:`MISSES_BEFORE_STOP` consecutive ones."""

    def __init__(self, limit: int = MISSES_BEFORE_STOP) -> None:
        self.limit = limit
        self.consecutive = 0
        self.total = 0

    def on_tick(self, received: bool) -> bool:
        """Record a tick; True when the robot must stop for loss of communication."""
        if received:
            self.consecutive = 0
            return False
        self.consecutive += 1
        self.total += 1
        return self.consecutive >= self.limit
