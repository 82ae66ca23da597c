"""Offline replay: rebuild a Rerun recording from a run folder or a trace CSV.

The same :class:`~monitor.recording.recorder.MonitorRecorder` and
:class:`~monitor.recording.alarms.AlarmTracker`
as the live monitor, fed from the trace; the robot is animated from the commanded joints (the
trace has no measured ones), the nodes' alarms come from the run's ``summary.json``, and the
link statistics (``link/*``) exist only live.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import rerun as rr

from monitor.recording.alarms import AlarmTracker
from monitor.recording.recorder import MonitorRecorder
from monitor.recording.robot_visual import RobotVisual
from sas_base.config import ConfigError, load_bounds, urdf_path
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference, JointCommand
from sas_base.trace import COLUMNS, read_trace
from sas_base.wire import Telemetry


class ReplayError(Exception):
    """The run folder or trace cannot be replayed (one-line message)."""


def load_run(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """Trace columns and summary (empty if none) of a run folder or a trace CSV."""
    if path.is_dir():
        trace, summary_path = path / "trace.csv", path / "summary.json"
    else:
        trace, summary_path = path, path.with_name("summary.json")
    if not trace.is_file():
        raise ReplayError(f"{trace}: no such trace file")
    try:
        columns = read_trace(trace)
    except (OSError, UnicodeDecodeError, IndexError) as exc:
        raise ReplayError(f"{trace}: not a trace CSV ({exc})") from None
    missing = [c for c in COLUMNS if c not in columns]
    if missing:
        raise ReplayError(f"{trace}: not a trace CSV (missing columns {missing[:4]})")
    if len(columns["tick"]) == 0:
        raise ReplayError(f"{trace}: no rows")
    summary = {}
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text())
        except json.JSONDecodeError as exc:
            raise ReplayError(f"{summary_path}: invalid JSON ({exc})") from None
    return columns, summary


def _v(columns, names, i):
    return np.array([columns[n][i] for n in names], dtype=float)


def replay(path: Path, out: Path) -> int:
    """Write the recording of ``path`` to ``out``; returns the number of ticks."""
    columns, summary = load_run(path)
    try:
        bounds = load_bounds(summary.get("bounds", "paper"))
    except ConfigError:
        bounds = load_bounds("paper")
    ticks = columns["tick"].astype(int)
    default_dt = columns["t"][1] - columns["t"][0] if len(ticks) > 1 else 0.002
    dt = float(summary.get("dt") or default_dt)
    rec = rr.RecordingStream("sas_stack")
    rec.save(str(out))
    model = RobotModel(urdf_path())
    recorder = MonitorRecorder(rec, RobotVisual(model), bounds, dt)
    tracker = AlarmTracker(bounds, model.lower, model.upper)
    zero = np.zeros(3)
    axes = ("alpha", "beta", "gamma")
    bound_names = [
        f"{p}{a}_{m}"
        for p, m in (("d", "min"), ("d", "max"), ("dd", "min"), ("dd", "max"))
        for a in axes
    ]
    for i, tick in enumerate(ticks):
        t = float(columns["t"][i])
        quat = _v(columns, ["ref_qx", "ref_qy", "ref_qz", "ref_qw"], i)
        rotation = pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).toRotationMatrix()
        ref = CartesianReference(
            int(tick), t, _v(columns, ["px", "py", "pz"], i), zero, zero, rotation, zero, zero
        )
        q = _v(columns, [f"q{j}" for j in range(1, 7)], i)
        cmd = JointCommand(
            int(tick),
            t,
            q,
            _v(columns, [f"qd{j}" for j in range(1, 7)], i),
            _v(columns, [f"qdd{j}" for j in range(1, 7)], i),
        )
        tel = Telemetry(
            int(tick),
            t,
            bool(columns["sd_alarm"][i]),
            str(columns["sas_status"][i]),
            str(columns["lp_status"][i]),
            str(columns["lp_case"][i]),
            int(columns["lp_iterations"][i]),
            0,
            _v(columns, [f"{a}_hat" for a in axes], i),
            _v(columns, list(axes), i),
            _v(columns, [f"d{a}" for a in axes], i),
            _v(columns, [f"dd{a}" for a in axes], i),
            _v(columns, bound_names, i),
            float(columns["q5_nominal"][i]),
            0.0,
            float(columns["s"][i]) if "s" in columns else t,
            float(columns["rate"][i]) if "rate" in columns else 1.0,
        )
        recorder.add_reference(ref)
        recorder.add_command(cmd)
        recorder.add_telemetry(tel)
        recorder.note_q5(np.array([int(tick)]), np.array([tel.q5_nominal]), q)
        recorder.add_joints(int(tick), q)
        for alarm in tracker.on_command(int(tick), cmd.qd, cmd.qdd, tel.sas_status != "ok"):
            recorder.show_alarm(alarm)
        if i % 200 == 199:
            recorder.flush()
    verdict = summary.get("verdict") or {}
    if verdict.get("kind") == "violation":  # the rejected command is not in the trace
        recorder.log_alarm(
            int(verdict.get("tick", 0)),
            f"bound_violation: {verdict.get('message', '')} (command rejected)",
            "alarm",
        )
    for node_alarm in summary.get("alarms", []):
        for alarm in tracker.on_node_alarm(node_alarm):
            recorder.show_alarm(alarm)
    recorder.finish()
    return len(ticks)
