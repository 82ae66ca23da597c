"""Joint velocity and acceleration bounds, eqs. (1)-(2) of the paper: the bound sets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sas_base.errors import ParameterError


@dataclass(frozen=True)
class JointBounds:
    """Bounds (1)-(2) on joint velocity [rad/s] and acceleration [rad/s²], each (6,).

    Lower bounds must be < 0 and upper bounds > 0, as in the paper.
    """

    qd_lower: np.ndarray
    qd_upper: np.ndarray
    qdd_lower: np.ndarray
    qdd_upper: np.ndarray

    def __post_init__(self) -> None:
        for name in ("qd_lower", "qd_upper", "qdd_lower", "qdd_upper"):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (6,) or not np.all(np.isfinite(value)):
                raise ParameterError(f"bounds.{name}: need 6 finite values, got {value.tolist()}")
            sign = -1.0 if name.endswith("lower") else 1.0
            if not np.all(sign * value > 0):
                raise ParameterError(
                    f"bounds.{name}: must be {'< 0' if sign < 0 else '> 0'}, got {value.tolist()}"
                )
            object.__setattr__(self, name, value)

    @classmethod
    def symmetric(cls, velocity: float, acceleration: float) -> JointBounds:
        """±velocity [rad/s] and ±acceleration [rad/s²] on every joint."""
        v = np.full(6, float(velocity))
        a = np.full(6, float(acceleration))
        return cls(-v, v, -a, a)
