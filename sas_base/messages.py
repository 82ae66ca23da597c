"""Typed, immutable messages exchanged between the blocks (and, later, the processes).

Every message carries its ``tick`` (index of the 2 ms cycle) and ``t`` (sim time [s], equal to
``tick * dt``); wall clock never appears in a message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _vector(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(value, dtype=float)  # a private, read-only copy
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    # a finite sum means finite values (checked element-wise only when it is not)
    if not math.isfinite(array.sum()) and not np.isfinite(array).all():
        raise ValueError(f"{name}: non-finite value in {array.tolist()}")
    array.flags.writeable = False
    return array


Floats = np.ndarray | list[float]  # a few values (six joints): an array or a list of floats


def float_list(values: object) -> list[float]:
    """``values`` as a list of floats: a list as it is, an array through ``tolist``.

    For per-tick paths that work on six floats, where NumPy's per-call cost is the larger part.
    """
    if type(values) is list:
        return values
    return np.asarray(values, dtype=float).tolist()


ROTATION_TOLERANCE = 1e-6  # a rotation matrix has R Rᵀ = I to this, entry by entry


def _orthonormal_rows(r: list[float]) -> bool:
    """Whether the row-major 3 x 3 ``r`` is a rotation (R Rᵀ = I to within tolerance, det +1).

    On plain floats: three times NumPy's speed for one matrix.
    """
    rows = (r[0:3], r[3:6], r[6:9])
    for i in range(3):
        for j in range(i, 3):
            a, b = rows[i], rows[j]
            dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
            if not abs(dot - (1.0 if i == j else 0.0)) <= ROTATION_TOLERANCE:  # NaN fails
                return False
    x, y, z = rows
    det = (
        x[0] * (y[1] * z[2] - y[2] * z[1])
        - x[1] * (y[0] * z[2] - y[2] * z[0])
        + x[2] * (y[0] * z[1] - y[1] * z[0])
    )
    return det > 0.0  # orthonormal with det -1 is a reflection


@dataclass(frozen=True)
class CartesianReference:
    """Nominal tool trajectory sample of Section II of the paper, in the base frame.

    Attributes:
        tick: Cycle index.
        t: Sim time [s].
        position_tool_in_base: p_T [m], (3,).
        velocity_tool_in_base: v_T [m/s], (3,).
        acceleration_tool_in_base: a_T [m/s²], (3,).
        oRtool: Nominal orientation ⁰_T R, (3, 3).
        angular_velocity: ω_T [rad/s], (3,).
        angular_acceleration: α_T [rad/s²], (3,).
    """

    tick: int
    t: float
    position_tool_in_base: np.ndarray
    velocity_tool_in_base: np.ndarray
    acceleration_tool_in_base: np.ndarray
    oRtool: np.ndarray
    angular_velocity: np.ndarray
    angular_acceleration: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in (
            ("position_tool_in_base", (3,)),
            ("velocity_tool_in_base", (3,)),
            ("acceleration_tool_in_base", (3,)),
            ("oRtool", (3, 3)),
            ("angular_velocity", (3,)),
            ("angular_acceleration", (3,)),
        ):
            object.__setattr__(self, name, _vector(name, getattr(self, name), shape))
        if not _orthonormal_rows(self.oRtool.ravel().tolist()):
            raise ValueError(
                f"oRtool: not a rotation matrix (need R Rᵀ = I within {ROTATION_TOLERANCE:g}"
                " and det R = +1)"
            )

    @classmethod
    def from_checked_values(
        cls, tick: int, t: float, values: tuple[float, ...]
    ) -> CartesianReference:
        """From 24 floats already checked finite (a decoder's): p, v, a, R row-major, ω, α.

        One read-only array holds them all (the fields are views of it); only the rotation's
        orthonormality is checked here. Six times cheaper than the validating constructor.

        Raises:
            ValueError: Not 24 values, or R is not a rotation matrix.
        """
        array = np.array(values, dtype=float)
        if array.shape != (24,):
            raise ValueError(f"reference: expected 24 values, got shape {array.shape}")
        array.flags.writeable = False
        if not _orthonormal_rows(array[9:18].tolist()):
            raise ValueError(
                f"oRtool: not a rotation matrix (need R Rᵀ = I within {ROTATION_TOLERANCE:g}"
                " and det R = +1)"
            )
        rotation = array[9:18].reshape(3, 3)
        ref = object.__new__(cls)
        fields = (
            ("tick", tick),
            ("t", t),
            ("position_tool_in_base", array[0:3]),
            ("velocity_tool_in_base", array[3:6]),
            ("acceleration_tool_in_base", array[6:9]),
            ("oRtool", rotation),
            ("angular_velocity", array[18:21]),
            ("angular_acceleration", array[21:24]),
        )
        for name, value in fields:
            object.__setattr__(ref, name, value)
        object.__setattr__(ref, "_values", array)
        return ref

    def values(self) -> np.ndarray:
        """The 24 values p, v, a, R row-major, ω, α in one read-only array (cached)."""
        array = self.__dict__.get("_values")
        if array is None:
            array = np.concatenate(
                (
                    self.position_tool_in_base,
                    self.velocity_tool_in_base,
                    self.acceleration_tool_in_base,
                    self.oRtool.ravel(),
                    self.angular_velocity,
                    self.angular_acceleration,
                )
            )
            array.flags.writeable = False
            object.__setattr__(self, "_values", array)
        return array


@dataclass(frozen=True)
class JointCommand:
    """Joint-space command for one tick (what the controller receives).

    Attributes:
        tick: Cycle index.
        t: Sim time [s].
        q: Positions [rad], (6,).
        qd: Velocities [rad/s], (6,).
        qdd: Accelerations [rad/s²], (6,).
    """

    tick: int
    t: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def __post_init__(self) -> None:
        for name in ("q", "qd", "qdd"):
            object.__setattr__(self, name, _vector(name, getattr(self, name), (6,)))

    @classmethod
    def from_values(cls, tick: int, t: float, values: object) -> JointCommand:
        """From 18 values q, q̇, q̈ in one read-only array (the fields are views of it).

        The same checks as the constructor (18 finite values), at a quarter of its cost.

        Raises:
            ValueError: Not 18 values, or one is not finite.
        """
        array = np.array(values, dtype=float)
        if array.shape != (18,):
            raise ValueError(f"command: expected 18 values, got shape {array.shape}")
        if not math.isfinite(array.sum()) and not np.isfinite(array).all():
            raise ValueError(f"command: non-finite value in {array.tolist()}")
        return cls.from_checked_values(tick, t, array)

    @classmethod
    def from_checked_values(cls, tick: int, t: float, array: np.ndarray) -> JointCommand:
        """From an (18,) float array already known finite; no copy.

        E.g. a command that passed the controller's checks, which NaN and inf fail. The array
        becomes read-only, the fields views of it.
        """
        array.flags.writeable = False
        command = object.__new__(cls)
        fields = command.__dict__  # the frozen instance's own storage: set once, here
        fields["tick"] = tick
        fields["t"] = t
        fields["q"] = array[0:6]
        fields["qd"] = array[6:12]
        fields["qdd"] = array[12:18]
        return command
