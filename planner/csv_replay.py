"""Replay of Cartesian references from a CSV file, one row per tick.

Columns (header required): ``t, px, py, pz, vx, vy, vz, ax, ay, az, qw, qx, qy, qz, wx, wy,
wz, alx, aly, alz`` — time [s], position [m], velocity [m/s], acceleration [m/s²], orientation
quaternion (w first), angular velocity [rad/s] and acceleration [rad/s²], base frame. Row i is
tick i; its time must be i · dt.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from sas_base.messages import CartesianReference

COLUMNS = [
    "t",
    "px",
    "py",
    "pz",
    "vx",
    "vy",
    "vz",
    "ax",
    "ay",
    "az",
    "qw",
    "qx",
    "qy",
    "qz",
    "wx",
    "wy",
    "wz",
    "alx",
    "aly",
    "alz",
]


class ReplayError(ValueError):
    """The CSV file is not a valid reference file (one-line message with file and line)."""


class CsvReplay:
    """References read from a CSV file, served by tick like :class:`CartesianPlanner`."""

    def __init__(self, path: Path, dt: float = 0.002) -> None:
        self.refs = load_references(path, dt)
        self.n_ticks = len(self.refs)

    def reference(self, tick: int) -> CartesianReference:
        """The reference of ``tick``."""
        return self.refs[tick]


def load_references(path: Path, dt: float = 0.002) -> list[CartesianReference]:
    """Read and validate a reference CSV."""
    try:
        with open(path, newline="") as stream:
            rows = list(csv.reader(stream))
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read ({exc.strerror})") from None
    if not rows or [c.strip() for c in rows[0]] != COLUMNS:
        raise ReplayError(f"{path}:1: header must be {','.join(COLUMNS)}")
    if len(rows) < 2:
        raise ReplayError(f"{path}: no reference rows")
    refs = []
    for i, row in enumerate(rows[1:]):
        line = i + 2
        if len(row) != len(COLUMNS):
            raise ReplayError(f"{path}:{line}: {len(row)} values, expected {len(COLUMNS)}")
        try:
            v = [float(x) for x in row]
        except ValueError:
            raise ReplayError(f"{path}:{line}: not a number in {row}") from None
        if not all(math.isfinite(x) for x in v):
            raise ReplayError(f"{path}:{line}: non-finite value")
        if abs(v[0] - i * dt) > 1e-6:
            raise ReplayError(f"{path}:{line}: t = {v[0]} s, expected {i * dt:.6f} (tick {i})")
        quat = np.array(v[10:14])
        if abs(np.linalg.norm(quat) - 1.0) > 1e-6:
            raise ReplayError(f"{path}:{line}: quaternion norm {np.linalg.norm(quat):.6f} != 1")
        rotation = pin.Quaternion(quat[0], quat[1], quat[2], quat[3]).toRotationMatrix()
        refs.append(
            CartesianReference(
                tick=i,
                t=i * dt,
                position_tool_in_base=v[1:4],
                velocity_tool_in_base=v[4:7],
                acceleration_tool_in_base=v[7:10],
                oRtool=rotation,
                angular_velocity=v[14:17],
                angular_acceleration=v[17:20],
            )
        )
    return refs


def write_references(path: Path, refs: list[CartesianReference]) -> None:
    """Write references in the replay format (exact float round trip)."""
    with open(path, "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(COLUMNS)
        for ref in refs:
            q = pin.Quaternion(ref.oRtool)
            values = [
                ref.t,
                *ref.position_tool_in_base,
                *ref.velocity_tool_in_base,
                *ref.acceleration_tool_in_base,
                q.w,
                q.x,
                q.y,
                q.z,
                *ref.angular_velocity,
                *ref.angular_acceleration,
            ]
            writer.writerow([repr(float(x)) for x in values])
