"""Trace CSV of a run: one row per tick (columns in :data:`COLUMNS`).

Layer: base (the format the application writes and the monitor replays).
"""

from __future__ import annotations

import csv
import math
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


_REFERENCE_CELLS = 7  # px, py, pz, ref_qw..ref_qz
_TELEMETRY_CELLS = len(COLUMNS) - 2 - 18 - _REFERENCE_CELLS  # from alpha to rate


def _f(x: float) -> str:
    return repr(float(x))  # shortest exact round-trip representation


class TraceWriter:
    """Writes trace rows to ``path`` (commanded columns are exact float round-trips).

    A write that fails (a full disk) does not stop the caller judging the run: the writer
    keeps the error in :attr:`error`, writes nothing more and counts the rows it could not
    write (:attr:`rows_lost`); the caller reports it.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.error: OSError | None = None
        self.rows = 0  # written (as far as the file system said)
        self.rows_lost = 0
        self._stream: TextIO = open(self.path, "w", newline="")  # noqa: SIM115
        self._writer = csv.writer(self._stream)
        self._put(COLUMNS)

    def _put(self, row) -> None:
        if self.error is not None:
            self.rows_lost += 1
            return
        try:
            self._writer.writerow(row)
            self.rows += 1
        except OSError as exc:
            self.error = exc
            self.rows_lost += 1

    def write(
        self, ref: CartesianReference | None, cmd: JointCommand, tel: Telemetry | None
    ) -> None:
        """Append the row of one executed command.

        A reference or telemetry the run lost (a node killed before its record was fetched)
        leaves its cells empty: the command's own columns (tick, q, qd, qdd) are always
        there, and ``t`` is the reference's, else the command's.
        """
        row = [str(cmd.tick), _f(ref.t if ref is not None else cmd.t)]
        for values in (cmd.q, cmd.qd, cmd.qdd):
            row.extend(_f(v) for v in values)
        if ref is not None:
            quat = pin.Quaternion(ref.oRtool)
            row.extend(_f(v) for v in ref.position_tool_in_base)
            row.extend(_f(v) for v in (quat.w, quat.x, quat.y, quat.z))
        else:
            row += [""] * _REFERENCE_CELLS
        if tel is None:
            self._put(row + [""] * _TELEMETRY_CELLS)
            return
        for values in (tel.phi, tel.phi_dot, tel.phi_ddot, tel.phi_hat, tel.bounds):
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
        self._put(row)

    def close(self) -> None:
        """Flush and close the file (a failure is kept in :attr:`error`)."""
        try:
            self._stream.close()
        except OSError as exc:
            self.error = self.error or exc


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """Read a trace CSV back: numeric columns as float arrays, the others as str arrays.

    An empty cell (a reference or telemetry the run lost) reads as NaN in a numeric column.
    """
    with open(path, newline="") as stream:
        rows = list(csv.reader(stream))
    header, body = rows[0], rows[1:]
    columns: dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        values = [r[i] for r in body]
        try:
            columns[name] = np.array([float(v) if v else math.nan for v in values])
        except ValueError:
            columns[name] = np.array(values)
    return columns
