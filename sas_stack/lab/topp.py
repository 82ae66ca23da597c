"""The strongest baseline for time scaling alone: TOPP-RA on the nominal path (issue 22).

The same geometric path with the nominal orientation (no deviation), on the scenario's IK
branch, parameterised time-optimally by TOPP-RA (Pham and Pham, "A New Approach to
Time-Optimal Path Parameterization based on Reachability Analysis", IEEE T-RO 2018; the
``toppra`` package) under the run's joint velocity and acceleration bounds, with the tool's
speed and acceleration capped at the time law's (a seventh "joint", the arc length). It may
slow down anywhere along the path but never change the orientation: the competitor of an
orientation change wherever the speed may vary. Computed offline, then checked: the
trajectory is sampled at the controller's dt and judged by backward differences of q.

Layer: application.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sas_base.kinematics import Branch, RobotModel
from sas_stack.config import Scenario

GRID_POINTS = 3000  # the measurement: TOPP-RA on 3,000 grid points of the IK path
# a law sampled at dt that breaks a bound by more than this share is "not feasible at 2 ms":
# below it, the rounding of TOPP-RA's grid (0.1-0.8 % measured on the scan's lines)
FEASIBLE_RATIO = 1.01


@dataclass(frozen=True)
class ToppResult:
    """The time-optimal law of one path.

    Attributes:
        status: ``"ok"``, ``"ik_failed"`` (a pose of the path has no solution on the branch)
            or ``"infeasible"`` (TOPP-RA found no parameterisation).
        duration: Motion time of the time-optimal law [s] (None unless ok).
        nominal_duration: Motion time of the scenario's own time law [s].
        time_lost: ``duration - nominal_duration`` [s] (None unless ok).
        max_qd_ratio: Largest |q̇| / bound of the law sampled at dt, by backward differences.
        max_qdd_ratio: The same for q̈.
        message: Why not ok, in one line.
    """

    status: str
    duration: float | None
    nominal_duration: float
    time_lost: float | None
    max_qd_ratio: float = math.nan
    max_qdd_ratio: float = math.nan
    message: str = ""

    @property
    def feasible_at_dt(self) -> bool:
        """Whether the law, sampled at the controller's dt, keeps every bound.

        Within :data:`FEASIBLE_RATIO`, the grid's rounding.
        """
        worst = max(self.max_qd_ratio, self.max_qdd_ratio)
        return self.status == "ok" and worst <= FEASIBLE_RATIO


def ik_path(
    model: RobotModel,
    scenario: Scenario,
    q_start: np.ndarray,
    grid: int = GRID_POINTS,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Arc lengths (grid,) [m] and joints (grid, 6) [rad] of the path, nominal orientation.

    None if a pose has no solution on the branch of ``q_start`` (joint ranges not applied).
    """
    spec = scenario.planner
    path = spec.path
    arcs = np.linspace(0.0, path.length, grid)
    starts = np.concatenate([[0.0], np.cumsum(path.segment_lengths)])
    branch: Branch = model.branch_of(q_start)
    rotation = spec.oRstart
    q = np.asarray(q_start, dtype=float)
    joints = np.empty((grid, 6))
    for i, s in enumerate(arcs):
        k = min(int(np.searchsorted(starts, s, side="right")) - 1, len(path.segment_lengths) - 1)
        point = path.points[k] + (s - starts[k]) * path.segment_direction(k)
        solved = model.inverse_on_branch(point, rotation, q, branch, check_ranges=False)
        if not solved.ok:
            return None
        q = solved.q
        joints[i] = q
    return arcs, joints


def time_optimal(
    model: RobotModel, scenario: Scenario, q_start: np.ndarray, grid: int = GRID_POINTS
) -> ToppResult:
    """TOPP-RA on the scenario's path with its nominal orientation, from rest to rest."""
    import toppra
    from toppra import algorithm, constraint

    from planner.planner import CartesianPlanner

    nominal = CartesianPlanner(scenario.planner).motion_duration
    if not np.allclose(scenario.planner.oRstart, scenario.planner.oRend):
        raise ValueError("time_optimal: only paths with a constant orientation")
    sampled = ik_path(model, scenario, q_start, grid)
    if sampled is None:
        return ToppResult("ik_failed", None, nominal, None, message="a pose has no IK solution")
    arcs, joints = sampled
    waypoints = np.column_stack([joints, arcs])  # the arc length as a seventh coordinate
    bounds = scenario.params.joint_bounds
    limits = scenario.planner.limits
    v_lim = np.column_stack(
        [np.append(bounds.qd_lower, -limits.speed), np.append(bounds.qd_upper, limits.speed)]
    )
    a_max = limits.acceleration
    a_lim = np.column_stack(
        [np.append(bounds.qdd_lower, -a_max), np.append(bounds.qdd_upper, a_max)]
    )
    toppra.setup_logging("WARNING")
    path = toppra.SplineInterpolator(arcs, waypoints)
    instance = algorithm.TOPPRA(
        [constraint.JointVelocityConstraint(v_lim), constraint.JointAccelerationConstraint(a_lim)],
        path,
        gridpoints=np.linspace(0.0, arcs[-1], grid),
        parametrizer="ParametrizeConstAccel",
    )
    trajectory = instance.compute_trajectory(0.0, 0.0)
    if trajectory is None:
        return ToppResult("infeasible", None, nominal, None, message="TOPP-RA: no parameterisation")
    duration = float(trajectory.duration)
    dt = scenario.params.dt
    times = np.arange(0.0, duration + dt, dt)
    q = trajectory(np.minimum(times, duration))[:, :6]
    qd = np.diff(q, axis=0) / dt
    qdd = np.diff(qd, axis=0) / dt

    def ratio(values: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
        return float(np.max(np.where(values >= 0, values / upper, values / lower), initial=0.0))

    return ToppResult(
        "ok",
        duration,
        nominal,
        duration - nominal,
        ratio(qd, bounds.qd_lower, bounds.qd_upper),
        ratio(qdd, bounds.qdd_lower, bounds.qdd_upper),
    )
