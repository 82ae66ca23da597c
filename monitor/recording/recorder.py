"""Rerun logging of the stack, batched: one ``send_columns`` per signal per batch of ticks.

Timelines: ``tick`` (sequence) and ``sim_time`` (duration, seconds). Entities:

- ``robot/<link>``: the URDF's visual shapes (static) moved by per-tick transforms;
- ``world/singular_point``, ``world/tool/nominal``, ``world/tool/actual``, ``world/tool/frame``;
- ``joints/j<n>/velocity`` and ``joints/j<n>/acceleration``: three series each, the commanded
  value and its lower and upper bounds;
- ``sas/<alpha|beta|gamma>/angle`` (value and the OM's candidate), ``.../rate`` and ``.../acc``
  (value and equivalent bounds): the paper's Figs. 4-6;
- ``sas/flags`` (SD alarm, SAS status code, LP case code), ``sas/lp_iterations``,
  ``sas/compute_us``;
- ``alarms``: text log.
"""

from __future__ import annotations

import logging

import numpy as np
import pinocchio as pin
import rerun as rr
import rerun.blueprint as rrb

from sas_base.joint_bounds import JointBounds
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference, JointCommand
from sas_base.style import rgb
from sas_base.wire import LP_CASE_CODES, SAS_STATUS_CODES, Telemetry

log = logging.getLogger("monitor.recording.recorder")
DURABLE_FLUSH_TIMEOUT = 0.5  # [s] to wait for the recording's sinks at each flush
ROBOT_HEIGHT = 1.5  # [m] about the Smart SiX's reach above its base, for the 3D framing
NOMINAL_KEPT = 20_000  # nominal poses kept for the singular point (40 s at 500 Hz)
SINGULAR_ITERATIONS = 8  # Newton steps onto the singular surface (3-4 are enough here)
SINGULAR_STEP = 1e-4  # [m] for q5's gradient by central differences
TELEMETRY_HELD = 5_000  # telemetry rows held for the robot to execute (10 s at 500 Hz)
MARKS_KEPT = 20  # ticks marked by a vertical line in the joint panels (violations, stops)
MARK_REACH = 1.25  # a mark runs from 1.25 x the lower bound to 1.25 x the upper one
MARKED_KINDS = {  # alarm kinds marked by a vertical line, and the line's label
    "bound_violation": "violation",
    "controller_stop": "controller stop",
    "communication_loss": "controller stop (link)",
}
AXES = ("alpha", "beta", "gamma")
GREEK = {"alpha": "α", "beta": "β", "gamma": "γ"}
_VELOCITY = [f"joints/j{j}/velocity" for j in range(1, 7)]
_ACCELERATION = [f"joints/j{j}/acceleration" for j in range(1, 7)]
_DEVIATION = [(f"sas/{a}/angle", f"sas/{a}/rate", f"sas/{a}/acc") for a in AXES]


SERIES = {  # entity suffix -> names of its series, in order
    "velocity": ["q̇", "lower bound", "upper bound"],
    "acceleration": ["q̈", "lower bound", "upper bound"],
    "angle": ["value", "OM candidate"],
    "rate": ["first derivative", "lower bound", "upper bound"],
    "acc": ["second derivative", "lower bound", "upper bound"],
    "flags": ["SD alarm", "SAS status", "LP case"],
    "path_clock": ["ṡ (path speed / nominal)", "time lost [s]"],
}
_BOUNDED = ["signal", "bound", "bound"]
SERIES_COLORS = {  # entity suffix -> the palette's colour of each series (sas_base.style)
    "velocity": _BOUNDED,
    "acceleration": _BOUNDED,
    "angle": ["signal", "om_candidate"],
    "rate": _BOUNDED,
    "acc": _BOUNDED,
    "flags": ["violation", "sas", "nominal"],
    "path_clock": ["signal", "violation"],
}


_PEAKS_KEPT = {"velocity", "acceleration", "rate", "acc"}  # series drawn with their extremes


def _with_bounds(values: np.ndarray, lower: float, upper: float) -> np.ndarray:
    """(n, 3): each value beside its lower and upper bound."""
    return np.column_stack([values, np.full(len(values), lower), np.full(len(values), upper)])


def framing(points: np.ndarray) -> rrb.archetypes.EyeControls3D:
    """A 3D eye that shows the robot and the path: ``points`` (n, 3) [m], the base included.

    It looks at the middle of their bounding box (and of the arm's height) from the front
    right, above, from far enough for the whole box to fit in the view.
    """
    box = np.vstack([points, [[0.0, 0.0, 0.0], [0.0, 0.0, ROBOT_HEIGHT]]])
    low, high = box.min(axis=0), box.max(axis=0)
    target = (low + high) / 2.0
    size = float(np.linalg.norm(high - low))
    direction = np.array([1.0, -1.3, 0.7]) / np.linalg.norm([1.0, -1.3, 0.7])
    return rrb.archetypes.EyeControls3D(
        position=(target + direction * (1.4 * size + 0.5)).tolist(),
        look_target=target.tolist(),
        eye_up=[0.0, 0.0, 1.0],
    )


def blueprint(
    points: np.ndarray | None = None, whole_run: bool = False, dt: float = 0.002
) -> rrb.Blueprint:
    """The layout: the robot in 3D, Figs. 3-6 of the paper, SAS and link status, alarms.

    ``points``: where the path goes [m] (n, 3), to frame the 3D view on it and the robot.
    ``whole_run``: the run has ended; every plot shows all of it, from the first tick to the
    last (while it runs the plots follow the latest ticks).
    ``dt``: the tick [s]; the viewer plays a run back at the robot's own rate (1/dt ticks per
    second), not at 30 ticks per second.
    """
    everything = rrb.TimeRange(
        start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
    )
    axis = rrb.TimeAxis(view_range=everything) if whole_run else None

    def series(origin: str, title: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=title, axis_x=axis)

    figure3 = rrb.Grid(
        series("joints/j4/velocity", "Fig. 3a: joint 4 velocity [rad/s]"),
        series("joints/j4/acceleration", "Fig. 3b: joint 4 acceleration [rad/s²]"),
        series("joints/j6/velocity", "joint 6 velocity [rad/s]"),
        series("joints/j6/acceleration", "joint 6 acceleration [rad/s²]"),
        name="Fig. 3: joints 4 and 6",
    )
    deviation = [
        rrb.Vertical(
            series(f"sas/{a}/angle", f"{GREEK[a]} and the OM's {GREEK[a]}̂ [deg]"),
            series(f"sas/{a}/rate", f"{GREEK[a]}̇ and its equivalent bounds [deg/s]"),
            series(f"sas/{a}/acc", f"{GREEK[a]}̈ and its equivalent bounds [deg/s²]"),
            name=f"Fig. {4 + i}: {a}",
        )
        for i, a in enumerate(AXES)
    ]
    joints = rrb.Grid(
        *[series(f"joints/j{j}/velocity", f"joint {j} velocity") for j in range(1, 7)],
        name="All joints",
    )
    status = rrb.Vertical(
        series("sas/flags", "SD alarm, SAS status, LP case"),
        series("sas/lp_iterations", "LP pivots"),
        series("sas/compute_us", "SAS compute time [µs]"),
        series("sas/path_clock", "hybrid: path speed ṡ and time lost [s]"),
        name="SAS and link",
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="/",
                    contents=["robot/**", "world/**"],
                    name="Robot",
                    eye_controls=framing(np.zeros((1, 3)) if points is None else points),
                ),
                rrb.TextLogView(origin="alarms", name="Alarms"),
                row_shares=[3, 1],
            ),
            rrb.Tabs(figure3, *deviation, joints, status),
            column_shares=[2, 3],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # the plots' time is the tick (the SDK's own log_time would show nothing: every
        # sample is logged on ``tick`` and ``sim_time``); the bar stays to scrub the run
        rrb.TimePanel(state="collapsed", timeline="tick", fps=1.0 / dt),
    )


def quaternions_xyzw(rotations: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4), x y z w, of rotation matrices (..., 3, 3), vectorised.

    Pinocchio converts one matrix at a time; the monitor converts thousands per second, so
    this is Shepperd's method on whole arrays (the largest of the four candidate components is
    computed first, for accuracy). Tested against pinocchio.
    """
    r = rotations.reshape(-1, 3, 3)
    trace = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    candidates = np.stack(
        [trace, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1
    )  # 4w² - 1 + ..., 4x² ..., picks the best-conditioned pivot
    pivot = np.argmax(candidates, axis=1)
    q = np.empty((len(r), 4))
    for case in range(4):
        m = pivot == case
        if not m.any():
            continue
        rm = r[m]
        if case == 0:
            s = np.sqrt(1.0 + trace[m]) * 2.0
            q[m] = np.stack(
                [
                    (rm[:, 2, 1] - rm[:, 1, 2]) / s,
                    (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                    (rm[:, 1, 0] - rm[:, 0, 1]) / s,
                    0.25 * s,
                ],
                axis=1,
            )
        elif case == 1:
            s = np.sqrt(1.0 + rm[:, 0, 0] - rm[:, 1, 1] - rm[:, 2, 2]) * 2.0
            q[m] = np.stack(
                [
                    0.25 * s,
                    (rm[:, 0, 1] + rm[:, 1, 0]) / s,
                    (rm[:, 0, 2] + rm[:, 2, 0]) / s,
                    (rm[:, 2, 1] - rm[:, 1, 2]) / s,
                ],
                axis=1,
            )
        elif case == 2:
            s = np.sqrt(1.0 + rm[:, 1, 1] - rm[:, 0, 0] - rm[:, 2, 2]) * 2.0
            q[m] = np.stack(
                [
                    (rm[:, 0, 1] + rm[:, 1, 0]) / s,
                    0.25 * s,
                    (rm[:, 1, 2] + rm[:, 2, 1]) / s,
                    (rm[:, 0, 2] - rm[:, 2, 0]) / s,
                ],
                axis=1,
            )
        else:
            s = np.sqrt(1.0 + rm[:, 2, 2] - rm[:, 0, 0] - rm[:, 1, 1]) * 2.0
            q[m] = np.stack(
                [
                    (rm[:, 0, 2] + rm[:, 2, 0]) / s,
                    (rm[:, 1, 2] + rm[:, 2, 1]) / s,
                    0.25 * s,
                    (rm[:, 1, 0] - rm[:, 0, 1]) / s,
                ],
                axis=1,
            )
    return q.reshape(*rotations.shape[:-2], 4)


class RobotVisual:
    """Visual shapes of the robot's URDF (via pinocchio) and their poses at given joints.

    Args:
        robot: The loaded robot model; its pinocchio model is shared, with a Data of our own.
    """

    def __init__(self, robot: RobotModel) -> None:
        self.robot = robot
        self.model = robot.model
        self.geometry = pin.buildGeomFromUrdf(
            self.model, str(robot.urdf_path), pin.GeometryType.VISUAL
        )
        self.data = self.model.createData()
        self.geometry_data = self.geometry.createData()
        self.names = [obj.name for obj in self.geometry.geometryObjects]
        self.tool_frame = robot.tool_frame_id

    def log_shapes(self, rec: rr.RecordingStream) -> None:
        """Static shapes, each in its link's frame."""
        for obj in self.geometry.geometryObjects:
            shape = obj.geometry
            color = [150, 155, 165] if "tool" not in obj.name else rgb("om_candidate")
            if hasattr(shape, "halfSide"):
                archetype = rr.Boxes3D(half_sizes=[list(shape.halfSide)], colors=[color])
            else:
                archetype = rr.Cylinders3D(
                    lengths=[2 * shape.halfLength], radii=[shape.radius], colors=[color]
                )
            rec.log(f"robot/{obj.name}", archetype, static=True)

    def poses(self, q_batch: np.ndarray) -> tuple[np.ndarray, ...]:
        """Poses at each configuration of ``q_batch`` (n, 6).

        Returns shape translations (n, g, 3), shape rotations (n, g, 3, 3), tool position
        (n, 3) and tool rotation (n, 3, 3).
        """
        n, g = len(q_batch), len(self.names)
        model, data, frame = self.model, self.data, self.tool_frame
        geometry, geometry_data = self.geometry, self.geometry_data
        homogeneous = np.empty((n, g + 1, 4, 4))  # the shapes', then the tool's
        for i, q in enumerate(q_batch):
            pin.updateGeometryPlacements(model, data, geometry, geometry_data, q)  # FK included
            row = homogeneous[i]
            for k, placement in enumerate(geometry_data.oMg):
                row[k] = placement.homogeneous
            row[g] = pin.updateFramePlacement(model, data, frame).homogeneous
        return (
            homogeneous[:, :g, :3, 3],
            homogeneous[:, :g, :3, :3],
            homogeneous[:, g, :3, 3],
            homogeneous[:, g, :3, :3],
        )


class MonitorRecorder:
    """Buffers per-tick samples and sends them to Rerun in columns.

    Args:
        rec: The recording stream (its sinks: file, viewer, web).
        visual: Robot shapes.
        bounds: Joint bounds (drawn as lines).
        dt: Tick [s].
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        visual: RobotVisual,
        bounds: JointBounds,
        dt: float,
        hold_telemetry: bool = False,
    ) -> None:
        self.rec, self.visual, self.bounds, self.dt = rec, visual, bounds, dt
        # live, the SAS's telemetry runs ahead of the robot (the lead link): each sample waits
        # until the robot executed its tick (release_executed), and a sample of a tick the
        # robot never executed (after a stop) is never drawn
        self._hold = hold_telemetry
        self._held: list[tuple[np.ndarray, np.ndarray]] = []
        self._held_rows = 0
        self._executed_through = -1  # the last tick the robot executed (this motion)
        # per joint: q̇ and q̈ bounds as plain floats, drawn beside every command
        self._bound_rows = list(
            zip(
                bounds.qd_lower.tolist(),
                bounds.qd_upper.tolist(),
                bounds.qdd_lower.tolist(),
                bounds.qdd_upper.tolist(),
                strict=True,
            )
        )
        # per-tick samples in chunks of rows (a batch from the live monitor, or one row from a
        # replay), turned into one array per stream at each flush
        self._commands: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # ticks, q̇, q̈
        # ticks, (n, 31): Φ, Φ̂, Φ̇, Φ̈, bounds, SD alarm, SAS status, LP case, pivots, µs, ṡ,
        # time lost [s]
        self._telemetry: list[tuple[np.ndarray, np.ndarray]] = []
        self._references: list[tuple[np.ndarray, np.ndarray]] = []  # ticks, p_T (n, 3)
        self._joints: list[tuple[np.ndarray, np.ndarray]] = []  # ticks, q (n, 6): the pose
        self._named: set[str] = set()
        self._marked: set[int] = set()  # ticks with a vertical line (mark_tick)
        self.nominal_path: list[np.ndarray] = []
        self.actual_path: list[np.ndarray] = []
        self.ticks_logged = 0
        rec.send_blueprint(blueprint(dt=dt))
        visual.log_shapes(rec)
        self.robot = visual.robot
        self._nominal: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # tick → p, ⁰_TR (recent)
        self._closest_q5 = np.inf  # [rad] the smallest |q5| of the nominal pose so far
        self.singular_point: np.ndarray | None = None  # where it was drawn, once known
        self._singular_label: str | None = None  # set when it moved: drawn at the next flush
        rec.log(
            "world/tool/frame",
            rr.Arrows3D(vectors=np.eye(3) * 0.1, colors=[[255, 0, 0], [0, 255, 0], [0, 0, 255]]),
            static=True,
        )

    def add_reference(self, ref: CartesianReference) -> None:
        """A nominal reference."""
        self.add_references(np.array([ref.tick]), ref.position_tool_in_base[None, :])
        self.note_nominal(
            np.array([ref.tick]), ref.position_tool_in_base[None, :], ref.oRtool.reshape(1, 9)
        )

    def note_nominal(self, ticks: np.ndarray, positions: np.ndarray, rotations: np.ndarray) -> None:
        """Keep the nominal poses (p (n, 3) [m], ⁰_TR row-major (n, 9)) for the singular point."""
        for tick, p, r in zip(ticks.tolist(), positions, rotations, strict=True):
            self._nominal[tick] = (np.array(p, dtype=float), np.array(r, dtype=float).reshape(3, 3))
        if len(self._nominal) > NOMINAL_KEPT:
            for old in sorted(self._nominal)[: len(self._nominal) - NOMINAL_KEPT]:
                del self._nominal[old]

    def note_q5(self, ticks: np.ndarray, q5_nominal: np.ndarray, q_near: np.ndarray) -> None:
        """Draw the wrist singularity nearest the path, from the robot model.

        Where the nominal pose's |q5| is smallest so far (the SAS's telemetry), the nearest
        tool position with q5 = 0 at that orientation (:meth:`_singular_near`, from the IK
        near ``q_near`` [rad]) is the marker: the paper's p̄ for its test 1, not a constant.
        """
        if not len(ticks):
            return
        i = int(np.argmin(np.abs(q5_nominal)))
        tick, q5 = int(ticks[i]), float(q5_nominal[i])
        if not abs(q5) < self._closest_q5 or tick not in self._nominal:
            return
        p, o_r_t = self._nominal[tick]
        point = self._singular_near(p, o_r_t, q_near)
        if point is None:
            return
        self._closest_q5 = abs(q5)
        self.singular_point = point
        self._singular_label = f"nearest wrist singularity (path |q5| ≥ {np.degrees(abs(q5)):.1f}°)"

    def _singular_near(
        self, p: np.ndarray, o_r_t: np.ndarray, q_near: np.ndarray
    ) -> np.ndarray | None:
        """The tool position nearest ``p`` where q5 = 0 with the orientation ``o_r_t`` [m].

        Newton's method on q5(p), the IK's wrist bend as a function of the tool position (its
        gradient by central differences): the point of the singular surface the path passes.
        """
        point = np.array(p, dtype=float)
        for _ in range(SINGULAR_ITERATIONS):
            result = self.robot.inverse(point, o_r_t, q_near)
            if not result.ok:
                return None
            q_near, q5 = result.q, float(result.q[4])
            if abs(q5) < 1e-9:
                break
            grad = np.zeros(3)
            for axis in range(3):
                step = np.zeros(3)
                step[axis] = SINGULAR_STEP
                ahead = self.robot.inverse(point + step, o_r_t, q_near)
                behind = self.robot.inverse(point - step, o_r_t, q_near)
                if not (ahead.ok and behind.ok):
                    return None
                grad[axis] = (ahead.q[4] - behind.q[4]) / (2 * SINGULAR_STEP)
            norm2 = float(grad @ grad)
            if norm2 == 0.0:
                return None
            point = point - q5 * grad / norm2
        return point

    def _log_singular_point(self) -> None:
        """Draw the singular point if it moved since it was drawn (once a flush at most)."""
        if self.singular_point is None or self._singular_label is None:
            return
        self.rec.log(
            "world/singular_point",
            rr.Points3D(
                [self.singular_point],
                radii=[0.012],
                colors=[rgb("violation")],
                labels=[self._singular_label],
            ),
            static=True,
        )
        self._singular_label = None

    def add_references(self, ticks: np.ndarray, positions: np.ndarray) -> None:
        """Nominal references: ticks (n,), p_T (n, 3) [m]."""
        self._references.append((ticks, positions))
        first = not self.nominal_path
        self.nominal_path.extend(positions)
        if first and len(positions):  # the path's first window: frame the 3D view on it
            self.rec.send_blueprint(blueprint(np.array(positions), dt=self.dt))

    def add_command(self, cmd: JointCommand) -> None:
        """A joint command (signals against their bounds)."""
        self.add_commands(np.array([cmd.tick]), cmd.qd[None, :], cmd.qdd[None, :])

    def add_commands(self, ticks: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        """Joint commands: ticks (n,), q̇ and q̈ (n, 6)."""
        self._commands.append((ticks, qd, qdd))

    def add_telemetry(self, tel: Telemetry) -> None:
        """A SAS telemetry sample (Figs. 4-6 and status)."""
        self.add_telemetry_columns(
            np.array([tel.tick]),
            tel.phi[None, :],
            tel.phi_hat[None, :],
            tel.phi_dot[None, :],
            tel.phi_ddot[None, :],
            tel.bounds[None, :],
            np.array([tel.sd_alarm]),
            np.array([SAS_STATUS_CODES.index(tel.sas_status)]),
            np.array([LP_CASE_CODES.index(tel.lp_case)]),
            np.array([tel.lp_iterations]),
            np.array([tel.compute_ns]),
            np.array([tel.rate]),
            np.array([tel.t - tel.s]),
        )

    def add_telemetry_columns(
        self,
        ticks: np.ndarray,
        phi: np.ndarray,
        phi_hat: np.ndarray,
        phi_dot: np.ndarray,
        phi_ddot: np.ndarray,
        bounds: np.ndarray,
        sd_alarm: np.ndarray,
        sas_status: np.ndarray,
        lp_case: np.ndarray,
        lp_iterations: np.ndarray,
        compute_ns: np.ndarray,
        rate: np.ndarray | None = None,
        time_lost: np.ndarray | None = None,
    ) -> None:
        """SAS telemetry samples as columns, n rows each.

        Args:
            ticks: (n,).
            phi: Φ [rad], (n, 3).
            phi_hat: The OM's candidate Φ̂ [rad], (n, 3).
            phi_dot: Φ̇ [rad/s], (n, 3).
            phi_ddot: Φ̈ [rad/s²], (n, 3).
            bounds: The equivalent bounds Φ̇⁻, Φ̇⁺, Φ̈⁻, Φ̈⁺, (n, 12).
            sd_alarm: The SD alarm, (n,).
            sas_status: Index in ``SAS_STATUS_CODES``, (n,).
            lp_case: Index in ``LP_CASE_CODES``, (n,).
            lp_iterations: LP pivots, (n,).
            compute_ns: SAS compute time [ns], (n,).
            rate: The hybrid's path speed ṡ, (n,) (default 1).
            time_lost: t - s [s], what the hybrid's slow-downs have cost so far, (n,)
                (default 0).
        """
        n = len(ticks)
        rate = np.ones(n) if rate is None else rate
        time_lost = np.zeros(n) if time_lost is None else time_lost
        scalars = [sd_alarm != 0, sas_status, lp_case, lp_iterations, compute_ns / 1e3]
        scalars += [rate, time_lost]
        rows = np.column_stack([phi, phi_hat, phi_dot, phi_ddot, bounds, *scalars]).astype(float)
        if not self._hold:
            self._telemetry.append((ticks, rows))
            return
        self._held.append((np.asarray(ticks), rows))
        self.release_executed(self._executed_through)  # what came after its tick's state
        self._held_rows += n
        while self._held_rows > TELEMETRY_HELD and len(self._held) > 1:  # the oldest go
            self._held_rows -= len(self._held.pop(0)[0])

    def release_executed(self, tick: int) -> None:
        """The robot executed every tick up to ``tick``: draw the telemetry held up to there."""
        self._executed_through = max(self._executed_through, tick)
        kept: list[tuple[np.ndarray, np.ndarray]] = []
        for ticks, rows in self._held:
            done = ticks <= tick
            if done.any():
                self._telemetry.append((ticks[done], rows[done]))
            if not done.all():
                kept.append((ticks[~done], rows[~done]))
        self._held = kept
        self._held_rows = sum(len(t) for t, _ in kept)

    def drop_held(self) -> None:
        """Forget the telemetry of ticks not executed (a new motion starts, or the run ended)."""
        self._held, self._held_rows, self._executed_through = [], 0, -1

    def add_joints(self, tick: int, q: np.ndarray) -> None:
        """Joint positions that animate the robot (measured live, commanded on replay)."""
        self.add_joint_rows(np.array([tick]), np.asarray(q, dtype=float)[None, :])

    def add_joint_rows(self, ticks: np.ndarray, q: np.ndarray) -> None:
        """Joint positions: ticks (n,), q (n, 6) [rad]."""
        self._joints.append((ticks, q))

    def log_alarm(self, tick: int, text: str, level: str) -> None:
        """One line of the alarm log, at its tick."""
        self.rec.set_time("tick", sequence=max(tick, 0))
        self.rec.set_time("sim_time", duration=max(tick, 0) * self.dt)
        self.rec.log("alarms", rr.TextLog(text, level="WARN" if level == "warning" else "ERROR"))

    def show_alarm(self, alarm) -> None:
        """An alarm (:class:`monitor.recording.alarms.Alarm`) in the alarm log.

        A bound violation is also a labelled point where it happened (:meth:`mark_violation`).
        """
        self.log_alarm(alarm.tick, f"{alarm.kind}: {alarm.message}", alarm.severity)
        if alarm.kind in MARKED_KINDS:
            self.mark_tick(alarm.tick, MARKED_KINDS[alarm.kind])
        details = alarm.details
        joint, value = details.get("joint"), details.get("value")
        kind_ok = alarm.kind == "bound_violation" and isinstance(joint, int)
        if kind_ok and isinstance(value, int | float):
            self.mark_violation(alarm.tick, joint, str(details.get("quantity")), float(value))

    def mark_violation(self, tick: int, joint: int, quantity: str, value: float) -> None:
        """A labelled point where a bound broke, in that joint's panel.

        ``quantity`` is ``velocity`` or ``acceleration``, ``value`` in its unit.
        """
        if quantity not in ("velocity", "acceleration") or not 1 <= joint <= 6 or tick < 0:
            return
        entity = f"joints/j{joint}/{quantity}/violation"
        if entity not in self._named:
            label = f"violation (joint {joint} {quantity})"
            points = rr.SeriesPoints(
                names=[label], colors=[rgb("violation")], markers=["cross"], marker_sizes=[6.0]
            )
            self.rec.log(entity, points, static=True)
            self._named.add(entity)
        self.rec.set_time("tick", sequence=tick)
        self.rec.set_time("sim_time", duration=tick * self.dt)
        self.rec.log(entity, rr.Scalars([value]))

    def mark_tick(self, tick: int, what: str) -> None:
        """A vertical line at ``tick`` in every joint panel: a bound broke or the robot stopped.

        Each mark is its own series (two samples at one tick, from below the lower bound to
        above the upper one), so marks at different ticks are never joined. At most
        :data:`MARKS_KEPT` ticks are marked; a run that stops has one or two.
        """
        if tick < 0 or tick in self._marked or len(self._marked) >= MARKS_KEPT:
            return
        self._marked.add(tick)
        indexes = self._indexes([tick, tick])
        label = f"{what} (tick {tick})"
        for j, (lo, hi, lo2, hi2) in enumerate(self._bound_rows):
            for entity, low, high in ((_VELOCITY[j], lo, hi), (_ACCELERATION[j], lo2, hi2)):
                mark = f"{entity}/mark_{tick}"
                line = rr.SeriesLines(
                    names=[label],
                    colors=[rgb("violation")],
                    widths=[1.5],
                    aggregation_policy="Off",  # averaged, the two samples would be one point
                )
                self.rec.log(mark, line, static=True)
                span = MARK_REACH * np.array([low, high])
                self.rec.send_columns(
                    mark, indexes=indexes, columns=rr.Scalars.columns(scalars=span)
                )

    def _indexes(self, ticks: list[int]) -> list[rr.TimeColumn]:
        array = np.asarray(ticks, dtype=np.int64)
        return [
            rr.TimeColumn("tick", sequence=array),
            rr.TimeColumn("sim_time", duration=array * self.dt),
        ]

    def _signal_columns(self) -> list[tuple[str, list[int], np.ndarray]]:
        """The buffered commands, telemetry and references as (entity, ticks, values (n, w))."""
        out: list[tuple[str, list[int], np.ndarray]] = []
        if self._commands:
            ticks = np.concatenate([c[0] for c in self._commands]).tolist()
            qd = np.concatenate([c[1] for c in self._commands])
            qdd = np.concatenate([c[2] for c in self._commands])
            for j, (lo, hi, lo2, hi2) in enumerate(self._bound_rows):
                out.append((_VELOCITY[j], ticks, _with_bounds(qd[:, j], lo, hi)))
                out.append((_ACCELERATION[j], ticks, _with_bounds(qdd[:, j], lo2, hi2)))
        if self._telemetry:
            ticks = np.concatenate([c[0] for c in self._telemetry]).tolist()
            tel = np.concatenate([c[1] for c in self._telemetry])
            phi, phi_hat, phi_dot, phi_ddot = (tel[:, 3 * i : 3 * i + 3] for i in range(4))
            bounds = tel[:, 12:24]
            deg = np.degrees  # the deviation is read in degrees (sas_base.style)
            for i, (angle, rate, acc) in enumerate(_DEVIATION):
                out.append((angle, ticks, deg(np.column_stack([phi[:, i], phi_hat[:, i]]))))
                rate_bounds = [phi_dot[:, i], bounds[:, i], bounds[:, 3 + i]]
                out.append((rate, ticks, deg(np.column_stack(rate_bounds))))
                acc_bounds = [phi_ddot[:, i], bounds[:, 6 + i], bounds[:, 9 + i]]
                out.append((acc, ticks, deg(np.column_stack(acc_bounds))))
            out.append(("sas/flags", ticks, tel[:, 24:27]))
            out.append(("sas/lp_iterations", ticks, tel[:, 27:28]))
            out.append(("sas/compute_us", ticks, tel[:, 28:29]))
            out.append(("sas/path_clock", ticks, tel[:, 29:31]))
        if self._references:
            ticks = np.concatenate([c[0] for c in self._references]).tolist()
            positions = np.concatenate([c[1] for c in self._references])
            out.append(("world/tool/nominal", ticks, positions))
        self._commands, self._telemetry, self._references = [], [], []
        return out

    def _send(self, entity: str, ticks: list[int], values: np.ndarray) -> None:
        """One ``send_columns`` of a signal: points for ``world/``, else scalar series."""
        rec = self.rec
        indexes = self._indexes(ticks)
        if entity.startswith("world/"):
            columns = rr.Points3D.columns(positions=values)
        else:
            if entity not in self._named:
                suffix = entity.rsplit("/", 1)[-1]
                names = SERIES.get(suffix)
                if names:
                    colors = [rgb(c) for c in SERIES_COLORS[suffix]]
                    # zoomed out, a pixel column shows its samples' extremes, not their mean:
                    # a one-tick peak at a bound stays in sight
                    policy = "MinMax" if suffix in _PEAKS_KEPT else None
                    lines = rr.SeriesLines(names=names, colors=colors, aggregation_policy=policy)
                    rec.log(entity, lines, static=True)
                self._named.add(entity)
            width = values.shape[1]
            columns = rr.Scalars.columns(scalars=values.ravel()).partition([width] * len(ticks))
        rec.send_columns(entity, indexes=indexes, columns=columns)
        self.ticks_logged = max(self.ticks_logged, max(ticks) + 1)

    def flush(self) -> None:
        """Send everything buffered: one ``send_columns`` per entity."""
        rec = self.rec
        self._log_singular_point()
        for entity, ticks, values in self._signal_columns():
            self._send(entity, ticks, values)
        if self._joints:
            ticks = np.concatenate([c[0] for c in self._joints]).tolist()
            q = np.concatenate([c[1] for c in self._joints])
            self._joints = []
            translations, rotations, tool_p, tool_r = self.visual.poses(q)
            quaternions = quaternions_xyzw(rotations)
            indexes = self._indexes(ticks)
            for k, name in enumerate(self.visual.names):
                rec.send_columns(
                    f"robot/{name}",
                    indexes=indexes,
                    columns=rr.Transform3D.columns(
                        translation=translations[:, k], quaternion=quaternions[:, k]
                    ),
                )
            rec.send_columns(
                "world/tool/frame",
                indexes=indexes,
                columns=rr.Transform3D.columns(
                    translation=tool_p, quaternion=quaternions_xyzw(tool_r)
                ),
            )
            rec.send_columns(
                "world/tool/actual", indexes=indexes, columns=rr.Points3D.columns(positions=tool_p)
            )
            self.actual_path.extend(tool_p)
        # down to the file now: after a SIGKILL the recording still holds everything sent up
        # to here (the monitor flushes every 0.5 s), only its footer is missing
        try:
            rec.flush(timeout_sec=DURABLE_FLUSH_TIMEOUT)
        except Exception as exc:  # noqa: BLE001 - a slow sink must never stop the monitor
            log.warning("recording flush did not complete: %s", exc)

    def finish(self) -> None:
        """Flush, draw the whole nominal and actual paths, and close the stream."""
        self.flush()
        # the run has ended: frame the 3D view on the whole path, and every plot on the run
        path = np.array(self.nominal_path) if self.nominal_path else None
        self.rec.send_blueprint(blueprint(path, whole_run=True, dt=self.dt))
        for name, path, color in (
            ("nominal_path", self.nominal_path, rgb("nominal")),
            ("actual_path", self.actual_path, rgb("signal")),
        ):
            if len(path) > 1:
                self.rec.log(
                    f"world/{name}", rr.LineStrips3D([np.array(path)], colors=[color]), static=True
                )
        self.rec.flush()
        self.rec.disconnect()  # the file sink writes its footer: the recording is complete
