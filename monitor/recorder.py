"""Rerun logging of the stack, batched: one ``send_columns`` per signal per batch of ticks.

Timelines: ``tick`` (sequence) and ``sim_time`` (duration, seconds). Entities:

- ``robot/<link>``: the URDF's visual shapes (static) moved by per-tick transforms;
- ``world/singular_point``, ``world/tool/nominal``, ``world/tool/actual``, ``world/tool/frame``;
- ``joints/j<n>/{qd, qd_min, qd_max, qdd, qdd_min, qdd_max}`` (commanded, with bounds);
- ``sas/<alpha|beta|gamma>/{value, hat, rate, rate_min, rate_max, acc, acc_min, acc_max}``
  (the paper's Figs. 4-6), ``sas/{sd_alarm, lp_case, lp_iterations, compute_us, status}``;
- ``link/{latency_us, deadline_misses}`` (as seen by the monitor, live runs only);
- ``alarms``: text log.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pinocchio as pin
import rerun as rr
import rerun.blueprint as rrb

from sas_service.bounds import JointBounds
from sas_stack.messages import CartesianReference, JointCommand
from sas_stack.wire import LP_CASE_CODES, SAS_STATUS_CODES, Telemetry

SINGULAR_POINT = [0.0, 0.83, 1.077]  # the paper's wrist singularity [m]
AXES = ("alpha", "beta", "gamma")


def blueprint() -> rrb.Blueprint:
    """The layout: the robot in 3D, Figs. 3-6 of the paper, SAS and link status, alarms."""

    def series(origin: str, names: list[str], title: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, contents=[f"$origin/{n}" for n in names],
                                  name=title)

    figure3 = rrb.Grid(
        series("joints/j4", ["qd", "qd_min", "qd_max"], "Fig. 3a: joint 4 velocity [rad/s]"),
        series("joints/j4", ["qdd", "qdd_min", "qdd_max"], "Fig. 3b: joint 4 acceleration"),
        series("joints/j6", ["qd", "qd_min", "qd_max"], "joint 6 velocity [rad/s]"),
        series("joints/j6", ["qdd", "qdd_min", "qdd_max"], "joint 6 acceleration [rad/s²]"),
        name="Fig. 3: joints 4 and 6",
    )
    deviation = [
        rrb.Vertical(
            series(f"sas/{a}", ["value", "hat"], f"{a} and {a}̂ (OM) [rad]"),
            series(f"sas/{a}", ["rate", "rate_min", "rate_max"], f"d{a}/dt with bounds"),
            series(f"sas/{a}", ["acc", "acc_min", "acc_max"], f"d²{a}/dt² with bounds"),
            name=f"Fig. {4 + i}: {a}",
        )
        for i, a in enumerate(AXES)
    ]
    joints = rrb.Grid(
        *[series(f"joints/j{j}", ["qd", "qd_min", "qd_max"], f"joint {j} velocity")
          for j in range(1, 7)],
        name="All joints",
    )
    status = rrb.Vertical(
        series("sas", ["sd_alarm", "status"], "SD alarm and SAS status"),
        series("sas", ["lp_case", "lp_iterations"], "LP case and pivots"),
        series("sas", ["compute_us"], "SAS compute time [µs]"),
        series("link", ["latency_us", "deadline_misses"], "command latency and misses"),
        name="SAS and link",
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/", contents=["robot/**", "world/**"], name="Robot"),
                rrb.TextLogView(origin="alarms", name="Alarms"),
                row_shares=[3, 1],
            ),
            rrb.Tabs(figure3, *deviation, joints, status),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


class RobotVisual:
    """Visual shapes of the URDF (via pinocchio) and their poses at given joints."""

    def __init__(self, urdf_path: Path) -> None:
        self.model = pin.buildModelFromUrdf(str(urdf_path))
        self.geometry = pin.buildGeomFromUrdf(self.model, str(urdf_path), pin.GeometryType.VISUAL)
        self.data = self.model.createData()
        self.geometry_data = self.geometry.createData()
        self.names = [obj.name for obj in self.geometry.geometryObjects]
        self.tool_frame = self.model.getFrameId("tool")

    def log_shapes(self, rec: rr.RecordingStream) -> None:
        """Static shapes, each in its link's frame."""
        for obj in self.geometry.geometryObjects:
            shape = obj.geometry
            color = [150, 155, 165] if "tool" not in obj.name else [230, 120, 40]
            if hasattr(shape, "halfSide"):
                archetype = rr.Boxes3D(half_sizes=[list(shape.halfSide)], colors=[color])
            else:
                archetype = rr.Cylinders3D(lengths=[2 * shape.halfLength], radii=[shape.radius],
                                           colors=[color])
            rec.log(f"robot/{obj.name}", archetype, static=True)

    def poses(self, q_batch: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Poses at each configuration of ``q_batch`` (n, 6).

        Returns shape translations (n, g, 3), shape quaternions xyzw (n, g, 4), tool position
        (n, 3) and tool rotation (n, 3, 3).
        """
        n, g = len(q_batch), len(self.names)
        translations = np.empty((n, g, 3))
        quaternions = np.empty((n, g, 4))
        tool_p = np.empty((n, 3))
        tool_r = np.empty((n, 3, 3))
        for i, q in enumerate(q_batch):
            pin.forwardKinematics(self.model, self.data, q)
            pin.updateGeometryPlacements(self.model, self.data, self.geometry, self.geometry_data)
            for k, placement in enumerate(self.geometry_data.oMg):
                translations[i, k] = placement.translation
                quaternions[i, k] = pin.Quaternion(placement.rotation).coeffs()  # x y z w
            tool = pin.updateFramePlacement(self.model, self.data, self.tool_frame)
            tool_p[i], tool_r[i] = tool.translation, tool.rotation
        return translations, quaternions, tool_p, tool_r


class MonitorRecorder:
    """Buffers per-tick samples and sends them to Rerun in columns.

    Args:
        rec: The recording stream (its sinks: file, viewer, web).
        visual: Robot shapes.
        bounds: Joint bounds (drawn as lines).
        dt: Tick [s].
    """

    def __init__(self, rec: rr.RecordingStream, visual: RobotVisual, bounds: JointBounds,
                 dt: float) -> None:
        self.rec, self.visual, self.bounds, self.dt = rec, visual, bounds, dt
        self._columns: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
        self._joints: dict[str, list] = defaultdict(list)  # ticks and q for the robot pose
        self.nominal_path: list[np.ndarray] = []
        self.actual_path: list[np.ndarray] = []
        self.ticks_logged = 0
        rec.send_blueprint(blueprint())
        visual.log_shapes(rec)
        rec.log("world/singular_point", rr.Points3D([SINGULAR_POINT], radii=[0.012],
                                                    colors=[[220, 40, 40]],
                                                    labels=["wrist singularity"]), static=True)
        rec.log("world/tool/frame", rr.Arrows3D(vectors=np.eye(3) * 0.1,
                                                colors=[[255, 0, 0], [0, 255, 0], [0, 0, 255]]),
                static=True)

    def _add(self, group: str, tick: int, **values: float) -> None:
        column = self._columns[group]
        column["__tick"].append(tick)
        for name, value in values.items():
            column[name].append(value)

    def add_reference(self, ref: CartesianReference) -> None:
        """A nominal reference."""
        self._add("world/tool/nominal", ref.tick, position=ref.position_tool_in_base)
        self.nominal_path.append(ref.position_tool_in_base)

    def add_command(self, cmd: JointCommand) -> None:
        """A joint command (signals against their bounds)."""
        b = self.bounds
        for j in range(6):
            self._add(f"joints/j{j + 1}", cmd.tick, qd=cmd.qd[j], qd_min=b.qd_lower[j],
                      qd_max=b.qd_upper[j], qdd=cmd.qdd[j], qdd_min=b.qdd_lower[j],
                      qdd_max=b.qdd_upper[j])

    def add_telemetry(self, tel: Telemetry) -> None:
        """A SAS telemetry sample (Figs. 4-6 and status)."""
        bounds = tel.bounds
        for i, a in enumerate(AXES):
            self._add(f"sas/{a}", tel.tick, value=tel.phi[i], hat=tel.phi_hat[i],
                      rate=tel.phi_dot[i], rate_min=bounds[i], rate_max=bounds[3 + i],
                      acc=tel.phi_ddot[i], acc_min=bounds[6 + i], acc_max=bounds[9 + i])
        self._add("sas", tel.tick, sd_alarm=float(tel.sd_alarm),
                  status=float(SAS_STATUS_CODES.index(tel.sas_status)),
                  lp_case=float(LP_CASE_CODES.index(tel.lp_case)),
                  lp_iterations=float(tel.lp_iterations), compute_us=tel.compute_ns / 1e3)

    def add_link(self, tick: int, latency_us: float, misses: int) -> None:
        """Command latency and deadline misses as the monitor sees them."""
        self._add("link", tick, latency_us=latency_us, deadline_misses=float(misses))

    def add_joints(self, tick: int, q: np.ndarray) -> None:
        """Joint positions that animate the robot (measured live, commanded on replay)."""
        self._joints["tick"].append(tick)
        self._joints["q"].append(np.asarray(q, dtype=float))

    def log_alarm(self, tick: int, text: str, level: str) -> None:
        """One line of the alarm log, at its tick."""
        self.rec.set_time("tick", sequence=max(tick, 0))
        self.rec.set_time("sim_time", duration=max(tick, 0) * self.dt)
        self.rec.log("alarms", rr.TextLog(text, level="WARN" if level == "warning" else "ERROR"))

    def _indexes(self, ticks: list[int]) -> list[rr.TimeColumn]:
        array = np.asarray(ticks, dtype=np.int64)
        return [rr.TimeColumn("tick", sequence=array),
                rr.TimeColumn("sim_time", duration=array * self.dt)]

    def flush(self) -> None:
        """Send everything buffered."""
        rec = self.rec
        for group, column in self._columns.items():
            ticks = column.pop("__tick")
            if not ticks:
                continue
            indexes = self._indexes(ticks)
            if group.startswith("world/"):
                rec.send_columns(group, indexes=indexes,
                                 columns=rr.Points3D.columns(positions=np.array(column["position"])))
            else:
                for name, values in column.items():
                    rec.send_columns(f"{group}/{name}", indexes=indexes,
                                     columns=rr.Scalars.columns(scalars=np.asarray(values)))
            self.ticks_logged = max(self.ticks_logged, max(ticks) + 1)
        self._columns.clear()
        if self._joints["tick"]:
            ticks, q = self._joints["tick"], np.array(self._joints["q"])
            self._joints.clear()
            translations, quaternions, tool_p, tool_r = self.visual.poses(q)
            indexes = self._indexes(ticks)
            for k, name in enumerate(self.visual.names):
                rec.send_columns(f"robot/{name}", indexes=indexes, columns=rr.Transform3D.columns(
                    translation=translations[:, k], quaternion=quaternions[:, k]))
            rec.send_columns("world/tool/frame", indexes=indexes, columns=rr.Transform3D.columns(
                translation=tool_p, mat3x3=tool_r))
            rec.send_columns("world/tool/actual", indexes=indexes,
                             columns=rr.Points3D.columns(positions=tool_p))
            self.actual_path.extend(tool_p)

    def finish(self) -> None:
        """Flush, draw the whole nominal and actual paths, and close the stream."""
        self.flush()
        for name, path, color in (("nominal_path", self.nominal_path, [60, 120, 255]),
                                  ("actual_path", self.actual_path, [40, 200, 90])):
            if len(path) > 1:
                self.rec.log(f"world/{name}", rr.LineStrips3D([np.array(path)], colors=[color]),
                             static=True)
        self.rec.flush()
