"""Trace CSV of a run: one row per tick (columns in :data:`COLUMNS`).

Layer: base (the format the application writes and the monitor replays).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TextIO

import numpy as np
import pinocchio as pin

from sas_base.messages import CartesianReference, JointCommand
from sas_base.wire import Telemetry

_AXES = ("alpha", "beta", "gamma")
COLUMNS = (
    ["tick", "t"]
    + [f"q{i}" for i in range(1, 7)]
    + [f"qd{i}" for i in range(1, 7)]
    + [f"qdd{i}" for i in range(1, 7)]
    + ["px", "py", "pz", "ref_qw", "ref_qx", "ref_qy", "ref_qz"]
    + list(_AXES)
    + [f"d{a}" for a in _AXES]
    + [f"dd{a}" for a in _AXES]
    + [f"{a}_hat" for a in _AXES]
    + [f"d{a}_min" for a in _AXES]
    + [f"d{a}_max" for a in _AXES]
    + [f"dd{a}_min" for a in _AXES]
    + [f"dd{a}_max" for a in _AXES]
    + ["q5_nominal", "sd_alarm", "sas_status", "lp_status", "lp_case", "lp_iterations"]
    + ["s", "rate"]  # the hybrid's path clock: path time [s] and ṡ (t and 1 without it)
)


def _f(x: float) -> str:
    return repr(float(x))  # shortest exact round-trip representation


class TraceWriter:
    """Writes trace rows to ``path`` (commanded columns are exact float round-trips)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._stream: TextIO = open(self.path, "w", newline="")  # noqa: SIM115
        self._writer = csv.writer(self._stream)
        self._writer.writerow(COLUMNS)

    def write(self, ref: CartesianReference, cmd: JointCommand, tel: Telemetry) -> None:
        """Append the row of one tick."""
        quat = pin.Quaternion(ref.oRtool)
        row = [str(ref.tick), _f(ref.t)]
        for values in (
            cmd.q,
            cmd.qd,
            cmd.qdd,
            ref.position_tool_in_base,
            (quat.w, quat.x, quat.y, quat.z),
            tel.phi,
            tel.phi_dot,
            tel.phi_ddot,
            tel.phi_hat,
            tel.bounds,
        ):
            row.extend(_f(v) for v in values)
        row += [
            _f(tel.q5_nominal),
            str(int(tel.sd_alarm)),
            tel.sas_status,
            tel.lp_status,
            tel.lp_case,
            str(tel.lp_iterations),
            _f(tel.s),
            _f(tel.rate),
        ]
        self._writer.writerow(row)

    def close(self) -> None:
        """Flush and close the file."""
        self._stream.close()


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """Read a trace CSV back: numeric columns as float arrays, the others as str arrays."""
    with open(path, newline="") as stream:
        rows = list(csv.reader(stream))
    header, body = rows[0], rows[1:]
    columns: dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        values = [r[i] for r in body]
        try:
            columns[name] = np.array([float(v) for v in values])
        except ValueError:
            columns[name] = np.array(values)
    return columns
