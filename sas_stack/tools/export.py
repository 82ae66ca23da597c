"""``sas-stack export RUN_DIR --mcap FILE``: a run as MCAP with ROS 2 message types.

For Foxglove and ``ros2 bag``: what the robot executed (``trace.csv``: the commands robot_sim
accepted) and the run's alarms (``summary.json``), stamped with the run's sim time t:

- ``/joint_commands`` — ``sensor_msgs/msg/JointState``: q [rad], q̇ [rad/s] of each executed
  command (effort: q̈ [rad/s²], for want of a field; the names say it);
- ``/tool_pose`` — ``geometry_msgs/msg/PoseStamped``: the tool's pose that command gives
  (pinocchio's forward kinematics), in ``base_link``;
- ``/tool_pose_nominal`` — ``geometry_msgs/msg/PoseStamped``: the planner's reference;
- ``/diagnostics`` — ``diagnostic_msgs/msg/DiagnosticArray``: one per alarm of the run, and
  one for a verdict NOT HELD (with its reason).

- ``/joint_states`` — ``sensor_msgs/msg/JointState``: the joints the emulator measured, q
  [rad] and q̇ [rad/s] of each STATE robot_sim published while the robot moved
  (``measured.csv`` of a ``sas-stack run``; ``simulate`` has no emulator, so no such topic).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sas_base.trace import read_trace

_TIME = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
JOINT_STATE = (
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    "float64[] effort\n" + _TIME
)
POSE_STAMPED = (
    "std_msgs/Header header\ngeometry_msgs/Pose pose\n"
    + _TIME
    + """================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
"""
)
DIAGNOSTIC_ARRAY = (
    "std_msgs/Header header\ndiagnostic_msgs/DiagnosticStatus[] status\n"
    + _TIME
    + """================================================================================
MSG: diagnostic_msgs/DiagnosticStatus
byte OK=0
byte WARN=1
byte ERROR=2
byte STALE=3
byte level
string name
string message
string hardware_id
diagnostic_msgs/KeyValue[] values
================================================================================
MSG: diagnostic_msgs/KeyValue
string key
string value
"""
)
JOINTS = [f"joint_{j}" for j in range(1, 7)]
WARNINGS = {"bound_warning", "lp_relaxed", "monitor_behind", "foreign_session"}


class ExportError(Exception):
    """A run folder that cannot be exported (one line)."""


def _header(t: float, frame: str = "base_link") -> dict:
    sec = int(np.floor(t))
    return {"stamp": {"sec": sec, "nanosec": int(round((t - sec) * 1e9))}, "frame_id": frame}


def _pose(t: float, p, quaternion_xyzw) -> dict:
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    return {
        "header": _header(t),
        "pose": {
            "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            "orientation": {"x": x, "y": y, "z": z, "w": w},
        },
    }


def _measured(path: Path) -> list[dict]:
    """The rows of a run's ``measured.csv`` (none if it has no such file)."""
    if not path.is_file():
        return []
    try:
        table = read_trace(path)
        names = [f"{c}{j}" for c in ("q", "qd") for j in range(1, 7)]
        missing = [c for c in ("t", *names) if c not in table]
        if missing:
            raise ExportError(f"export {path}: no column {missing[0]!r}")
        q = np.stack([table[f"q{j}"] for j in range(1, 7)], axis=1)
        qd = np.stack([table[f"qd{j}"] for j in range(1, 7)], axis=1)
    except (OSError, ValueError, IndexError, TypeError) as exc:
        raise ExportError(f"export {path}: {exc}") from None
    times = table["t"]
    return [
        {"t": float(times[i]), "q": q[i].tolist(), "qd": qd[i].tolist()} for i in range(len(times))
    ]


def export_mcap(run_dir: Path, out: Path) -> dict[str, int]:
    """Write ``run_dir`` as MCAP to ``out``; the messages written per topic."""
    from mcap_ros2.writer import Writer

    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel

    trace, summary = _read_run(run_dir)
    measured = _measured(run_dir / "measured.csv")  # read before anything is written
    model = RobotModel(urdf_path())
    t = trace["t"]
    counts = {"/joint_commands": 0, "/tool_pose": 0, "/tool_pose_nominal": 0, "/diagnostics": 0}
    with open(out, "wb") as stream:
        writer = Writer(stream)
        schemas = {
            "joint": writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE),
            "pose": writer.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED),
            "diagnostics": writer.register_msgdef(
                "diagnostic_msgs/msg/DiagnosticArray", DIAGNOSTIC_ARRAY
            ),
        }
        _write_commands(writer, schemas, trace, model, counts)
        _write_measured(writer, schemas["joint"], measured, counts)
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.002
        _write_alarms(writer, schemas["diagnostics"], summary, dt, t, counts)
        writer.finish()
    return counts


def _read_run(run_dir: Path) -> tuple[dict, dict]:
    """The run's trace (every column the export needs) and its summary ({} if none)."""
    trace_path = run_dir / "trace.csv"
    if not trace_path.is_file():
        raise ExportError(f"export {run_dir}: no trace.csv there (a run folder?)")
    try:
        trace = read_trace(trace_path)
        columns = ["tick", "t", *(f"{c}{j}" for c in ("q", "qd", "qdd") for j in range(1, 7))]
        columns += ["px", "py", "pz", "ref_qw", "ref_qx", "ref_qy", "ref_qz"]
        missing = [c for c in columns if c not in trace]
        if missing:
            raise ExportError(f"export {trace_path}: no column {missing[0]!r}")
    except (OSError, ValueError, IndexError) as exc:
        raise ExportError(f"export {trace_path}: {exc}") from None
    summary: dict = {}
    if (run_dir / "summary.json").is_file():
        try:
            summary = json.loads((run_dir / "summary.json").read_text())
        except ValueError as exc:
            raise ExportError(f"export {run_dir / 'summary.json'}: {exc}") from None
    return trace, summary


def _write_commands(writer, schemas: dict, trace: dict, model, counts: dict[str, int]) -> None:
    """Per tick: the executed command, the tool's pose at it (FK), the nominal pose."""
    import pinocchio as pin

    q = np.stack([trace[f"q{j}"] for j in range(1, 7)], axis=1)
    qd = np.stack([trace[f"qd{j}"] for j in range(1, 7)], axis=1)
    qdd = np.stack([trace[f"qdd{j}"] for j in range(1, 7)], axis=1)
    t = trace["t"]
    joint_schema, pose_schema = schemas["joint"], schemas["pose"]
    for i in range(len(t)):
        stamp = int(round(float(t[i]) * 1e9))
        writer.write_message(
            "/joint_commands",
            joint_schema,
            {
                "header": _header(float(t[i])),
                "name": JOINTS,
                "position": q[i].tolist(),
                "velocity": qd[i].tolist(),
                "effort": qdd[i].tolist(),  # q̈ [rad/s²]: JointState has no such field
            },
            log_time=stamp,
            publish_time=stamp,
        )
        p, o_r_t = model.forward(q[i])
        xyzw = pin.Quaternion(o_r_t).coeffs()  # x, y, z, w
        writer.write_message("/tool_pose", pose_schema, _pose(float(t[i]), p, xyzw), stamp)
        ref = (trace["px"][i], trace["py"][i], trace["pz"][i])
        ref_q = (trace["ref_qx"][i], trace["ref_qy"][i], trace["ref_qz"][i], trace["ref_qw"][i])
        writer.write_message(
            "/tool_pose_nominal", pose_schema, _pose(float(t[i]), ref, ref_q), stamp
        )
        counts["/joint_commands"] += 1
        counts["/tool_pose"] += 1
        counts["/tool_pose_nominal"] += 1


def _write_measured(writer, joint_schema, measured: list[dict], counts: dict[str, int]) -> None:
    """The joints the emulator measured (``measured.csv``), as ``/joint_states``."""
    for row in measured:
        stamp = int(round(row["t"] * 1e9))
        writer.write_message(
            "/joint_states",
            joint_schema,
            {
                "header": _header(row["t"]),
                "name": JOINTS,
                "position": row["q"],
                "velocity": row["qd"],
                "effort": [],
            },
            log_time=stamp,
            publish_time=stamp,
        )
        counts["/joint_states"] = counts.get("/joint_states", 0) + 1


def _write_alarms(
    writer, diag_schema, summary: dict, dt: float, t: np.ndarray, counts: dict[str, int]
) -> None:
    """The run's alarms and a failed verdict as ``/diagnostics``, at their ticks (else the end)."""
    alarms = list(summary.get("alarms") or [])
    verdict = summary.get("verdict") or {}
    if isinstance(verdict, dict) and verdict.get("held") is False:
        alarms.append({"node": "verdict", "kind": str(verdict.get("kind")), **verdict})
    for alarm in alarms:
        if not isinstance(alarm, dict):
            continue
        tick = alarm.get("tick")
        at = float(tick) * dt if isinstance(tick, int) and tick >= 0 else float(t[-1])
        kind = str(alarm.get("kind", "alarm"))
        status = {
            "level": 1 if kind in WARNINGS else 2,
            "name": f"sas_stack/{alarm.get('node', '?')}/{kind}",
            "message": str(alarm.get("message", ""))[:1000],
            "hardware_id": "comau_smart_six",
            "values": [
                {"key": str(k), "value": str(v)[:200]}
                for k, v in alarm.items()
                if k not in ("message", "version")
            ],
        }
        stamp = int(round(at * 1e9))
        writer.write_message(
            "/diagnostics", diag_schema, {"header": _header(at), "status": [status]}, stamp
        )
        counts["/diagnostics"] += 1
