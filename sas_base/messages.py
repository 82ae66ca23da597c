"""Typed, immutable messages exchanged between the blocks (and, later, the processes).

Every message carries its ``tick`` (index of the 2 ms cycle) and ``t`` (sim time [s], equal to
``tick * dt``); wall clock never appears in a message.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _vector(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    array = np.array(value, dtype=float)  # a private, read-only copy
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name}: non-finite value in {array.tolist()}")
    array.flags.writeable = False
    return array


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
        if abs(self.oRtool @ self.oRtool.T - np.eye(3)).max() > 1e-6:
            raise ValueError("oRtool: not a rotation matrix")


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
