"""Jerk-limited time law along a path segment, computed by ruckig.

The arc length ``s(t)`` rises from rest to the cruise speed, cruises and stops, with bounded
speed, acceleration and jerk.
"""

from __future__ import annotations

from dataclasses import dataclass

from ruckig import InputParameter, Result, Ruckig, Trajectory


class TimeLawError(ValueError):
    """The time law cannot be computed for the given limits."""


@dataclass(frozen=True)
class TimeLawLimits:
    """Limits of the time law along the path.

    Attributes:
        speed: Cruise speed [m/s].
        acceleration: Maximum path acceleration [m/s²].
        jerk: Maximum path jerk [m/s³].
    """

    speed: float
    acceleration: float
    jerk: float

    def __post_init__(self) -> None:
        for name in ("speed", "acceleration", "jerk"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and value > 0 and value < 1e6):
                raise TimeLawError(f"{name}: must be a positive number, got {value!r}")


class SegmentTimeLaw:
    """Rest-to-rest time law over a length ``length`` [m] within ``limits``."""

    def __init__(self, length: float, limits: TimeLawLimits) -> None:
        inp = InputParameter(1)
        inp.current_position = [0.0]
        inp.current_velocity = [0.0]
        inp.current_acceleration = [0.0]
        inp.target_position = [float(length)]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [limits.speed]
        inp.max_acceleration = [limits.acceleration]
        inp.max_jerk = [limits.jerk]
        self._trajectory = Trajectory(1)
        result = Ruckig(1).calculate(inp, self._trajectory)
        if result not in (Result.Working, Result.Finished):
            raise TimeLawError(f"time_law: ruckig failed ({result}) for length {length} m")
        self.length = float(length)
        self.duration = float(self._trajectory.duration)

    def sample(self, t: float) -> tuple[float, float, float]:
        """Arc length [m], speed [m/s] and acceleration [m/s²] at ``t`` [s] from the start."""
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= self.duration:
            return self.length, 0.0, 0.0
        pos, vel, acc = self._trajectory.at_time(t)
        return float(pos[0]), float(vel[0]), float(acc[0])
