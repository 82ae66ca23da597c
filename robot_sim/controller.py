"""The controller's checks, as pure logic: bounds, backward differences, deadlines.

Like a real robot controller (libfranka's checks are the model), each tick the commanded
position, velocity and acceleration are checked against the configured bounds, and so are the
backward differences of the commanded positions. A violation means a controlled stop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sas_service.bounds import JointBounds

MISSES_BEFORE_STOP = 10  # 20 ms at 500 Hz, as Franka's and UR's controllers do
FIRST_COMMAND_TOLERANCE = 1e-9  # [rad]


@dataclass(frozen=True)
class StopReason:
    """Why the controller stopped the robot.

    Attributes:
        kind: "violation", "communication" or "first_command".
        tick: Tick of the stop.
        message: One line for people.
        joint: Joint 1..6 (0 when not a joint's fault).
        quantity: What broke: "position", "velocity", "acceleration", "velocity (difference)",
            "acceleration (difference)", or "" for a communication loss.
        value: The offending value.
        bound: The bound it broke.
    """

    kind: str
    tick: int
    message: str
    joint: int = 0
    quantity: str = ""
    value: float = 0.0
    bound: float = 0.0

    def as_dict(self) -> dict:
        """For JSON alarms and reports."""
        return dict(self.__dict__)


class CommandChecker:
    """Checks commands against bounds and the backward differences of commanded positions.

    Args:
        lower: Joint position lower limits [rad], (6,).
        upper: Joint position upper limits [rad], (6,).
        bounds: Velocity and acceleration bounds.
        dt: Tick [s].
    """

    def __init__(
        self, lower: np.ndarray, upper: np.ndarray, bounds: JointBounds, dt: float
    ) -> None:
        self.lower, self.upper, self.bounds, self.dt = lower, upper, bounds, dt
        self._history: list[np.ndarray] = []

    def reset(self, q: np.ndarray) -> None:
        """Start over from rest at ``q``."""
        self._history = [np.array(q, dtype=float), np.array(q, dtype=float)]

    def check(self, tick: int, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> StopReason | None:
        """The first bound the command breaks, or None (then it is recorded)."""
        b = self.bounds
        previous, before = self._history[-1], self._history[-2]
        velocity_fd = (q - previous) / self.dt
        acceleration_fd = (q - 2.0 * previous + before) / (self.dt * self.dt)
        checks = (
            ("position", q, self.lower, self.upper),
            ("velocity", qd, b.qd_lower, b.qd_upper),
            ("acceleration", qdd, b.qdd_lower, b.qdd_upper),
            ("velocity (difference)", velocity_fd, b.qd_lower, b.qd_upper),
            ("acceleration (difference)", acceleration_fd, b.qdd_lower, b.qdd_upper),
        )
        for quantity, values, lower, upper in checks:
            bad = np.flatnonzero((values < lower) | (values > upper))
            if bad.size:
                j = int(bad[0])
                bound = float(lower[j] if values[j] < lower[j] else upper[j])
                value = float(values[j])
                return StopReason(
                    kind="violation",
                    tick=tick,
                    joint=j + 1,
                    quantity=quantity,
                    value=value,
                    bound=bound,
                    message=(
                        f"joint {j + 1} {quantity} {value:+.4f} broke bound {bound:+.4f}"
                        f" at tick {tick}"
                    ),
                )
        self.record(q)
        return None

    def record(self, q: np.ndarray) -> None:
        """Record a position the controller executed without a command (extrapolation)."""
        self._history = [self._history[-1], np.array(q, dtype=float)]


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
