"""Rerun logging of the stack, batched: one ``send_columns`` per signal per batch of ticks.

The entities and the blueprint are :mod:`monitor.recording.layout`'s, the robot's shapes
:mod:`monitor.recording.robot_visual`'s, the singular point
:mod:`monitor.recording.singular_point`'s, alarms and marks :mod:`monitor.recording.marks`'.
"""

from __future__ import annotations

import logging

import numpy as np
import rerun as rr

from monitor.recording.held import HeldTelemetry
from monitor.recording.layout import (
    ACCELERATION,
    DEVIATION,
    PEAKS_KEPT,
    SERIES,
    SERIES_COLORS,
    VELOCITY,
    blueprint,
    time_columns,
)
from monitor.recording.marks import Marks
from monitor.recording.robot_visual import RobotVisual, quaternions_xyzw
from monitor.recording.singular_point import SingularPoint
from sas_base.joint_bounds import JointBounds
from sas_base.messages import CartesianReference, JointCommand
from sas_base.style import rgb
from sas_base.wire import LP_CASE_CODES, SAS_STATUS_CODES, Telemetry

log = logging.getLogger("monitor.recording.recorder")
DURABLE_FLUSH_TIMEOUT = 0.5  # [s] to wait for the recording's sinks at each flush


def _with_bounds(values: np.ndarray, lower: float, upper: float) -> np.ndarray:
    """(n, 3): each value beside its lower and upper bound."""
    return np.column_stack([values, np.full(len(values), lower), np.full(len(values), upper)])


class MonitorRecorder:
    """Buffers per-tick samples and sends them to Rerun in columns.

    Args:
        rec: The recording stream (its sinks: file, viewer, web).
        visual: Robot shapes.
        bounds: Joint bounds (drawn as lines).
        dt: Tick [s].
        hold_telemetry: Live: each telemetry sample waits until the robot executed its tick.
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
        # live, telemetry waits until the robot executed its tick (monitor.recording.held)
        self._hold = hold_telemetry
        self._held = HeldTelemetry()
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
        self.marks = Marks(rec, self._bound_rows, dt, self._named)  # alarms, where they happened
        self.nominal_path: list[np.ndarray] = []
        self.actual_path: list[np.ndarray] = []
        self.ticks_logged = 0
        rec.send_blueprint(blueprint(dt=dt))
        visual.log_shapes(rec)
        self.robot = visual.robot
        self.singular = SingularPoint(self.robot)  # the wrist singularity nearest the path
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

    @property
    def singular_point(self) -> np.ndarray | None:
        """The wrist singularity drawn [m], (3,), once known."""
        return self.singular.point

    def note_nominal(self, ticks: np.ndarray, positions: np.ndarray, rotations: np.ndarray) -> None:
        """Keep the nominal poses (p (n, 3) [m], ⁰_TR row-major (n, 9)) for the singular point."""
        self.singular.note_nominal(ticks, positions, rotations)

    def note_q5(self, ticks: np.ndarray, q5_nominal: np.ndarray, q_near: np.ndarray) -> None:
        """The nominal |q5| of these ticks (:meth:`SingularPoint.note_q5`)."""
        self.singular.note_q5(ticks, q5_nominal, q_near)

    def show_alarm(self, alarm) -> None:
        """An alarm in the alarm log, marked where it happened (:meth:`Marks.show_alarm`)."""
        self.marks.show_alarm(alarm)

    def log_alarm(self, tick: int, text: str, level: str) -> None:
        """One line of the alarm log, at its tick."""
        self.marks.log_alarm(tick, text, level)

    def _log_singular_point(self) -> None:
        """Draw the singular point if it moved since it was drawn (once a flush at most)."""
        label = self.singular.take_label()
        if label is None:
            return
        self.rec.log(
            "world/singular_point",
            rr.Points3D(
                [self.singular.point],
                radii=[0.012],
                colors=[rgb("violation")],
                labels=[label],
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
        self._telemetry += self._held.add(ticks, rows)

    def release_executed(self, tick: int) -> None:
        """The robot executed every tick up to ``tick``: draw the telemetry held up to there."""
        self._telemetry += self._held.release(tick)

    def drop_held(self) -> None:
        """Forget the telemetry of ticks not executed (a new motion starts, or the run ended)."""
        self._held.drop()

    def add_joints(self, tick: int, q: np.ndarray) -> None:
        """Joint positions that animate the robot (measured live, commanded on replay)."""
        self.add_joint_rows(np.array([tick]), np.asarray(q, dtype=float)[None, :])

    def add_joint_rows(self, ticks: np.ndarray, q: np.ndarray) -> None:
        """Joint positions: ticks (n,), q (n, 6) [rad]."""
        self._joints.append((ticks, q))

    def _signal_columns(self) -> list[tuple[str, list[int], np.ndarray]]:
        """The buffered commands, telemetry and references as (entity, ticks, values (n, w))."""
        out: list[tuple[str, list[int], np.ndarray]] = []
        if self._commands:
            ticks = np.concatenate([c[0] for c in self._commands]).tolist()
            qd = np.concatenate([c[1] for c in self._commands])
            qdd = np.concatenate([c[2] for c in self._commands])
            for j, (lo, hi, lo2, hi2) in enumerate(self._bound_rows):
                out.append((VELOCITY[j], ticks, _with_bounds(qd[:, j], lo, hi)))
                out.append((ACCELERATION[j], ticks, _with_bounds(qdd[:, j], lo2, hi2)))
        if self._telemetry:
            ticks = np.concatenate([c[0] for c in self._telemetry]).tolist()
            tel = np.concatenate([c[1] for c in self._telemetry])
            phi, phi_hat, phi_dot, phi_ddot = (tel[:, 3 * i : 3 * i + 3] for i in range(4))
            bounds = tel[:, 12:24]
            deg = np.degrees  # the deviation is read in degrees (sas_base.style)
            for i, (angle, rate, acc) in enumerate(DEVIATION):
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
        indexes = time_columns(ticks, self.dt)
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
                    policy = "MinMax" if suffix in PEAKS_KEPT else None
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
            indexes = time_columns(ticks, self.dt)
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
