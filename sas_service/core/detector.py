"""Singularity Detector (SD), eq. (5) of the paper.

The alarm is raised when the wrist is near the singularity q5 = 0 and approaching it fast,
or when it is very near whatever the speed:

    SD = (|q5| <= ā1 and |q̇5| >= b̄) or |q5| <= ā2,   with ā1 > ā2.

(The printed eq. (5) has ``|q̇5| <= ā2`` in its second condition; the text makes clear it is
``|q5| <= ā2``.)
"""

from __future__ import annotations

from dataclasses import dataclass

from sas_service.core.errors import ParameterError


@dataclass(frozen=True)
class DetectorParams:
    """Thresholds of eq. (5).

    Attributes:
        a1: "Far" threshold on |q5| [rad].
        a2: "Near" threshold on |q5| [rad], below ``a1``.
        b: Threshold on |q̇5| [rad/s].
    """

    a1: float = 0.25
    a2: float = 0.16
    b: float = 0.65

    def __post_init__(self) -> None:
        if not (0.0 < self.a2 < self.a1):
            raise ParameterError(f"detector: need 0 < a2 < a1, got a1={self.a1}, a2={self.a2}")
        if not self.b > 0.0:
            raise ParameterError(f"detector.b: must be > 0, got {self.b}")


def singularity_alarm(q5: float, q5_dot: float, params: DetectorParams) -> bool:
    """Eq. (5): whether the wrist singularity is near, given q5 [rad] and q̇5 [rad/s]."""
    return eq5(q5, q5_dot, params.a1, params.a2, params.b)


def eq5(q5: float, q5_dot: float, a1: float, a2: float, b: float) -> bool:
    """Eq. (5) on plain floats (also compiled, in :mod:`sas_service.core.look_ahead`)."""
    near = abs(q5)
    return (near <= a1 and abs(q5_dot) >= b) or near <= a2
