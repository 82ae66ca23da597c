"""A CSAS-like baseline: the paper's commercial comparison, as modelled here.

The paper (Section VI) describes the Comau Singularity Avoidance System (CSAS) only in words:
when the user marks a trajectory as critical, it "plans three feasible point-to-point joint
trajectories for the wrist axes such that initial and final orientations of the tool-frame
coincide with those assigned, but intermediate orientations are left free. Then, the
trajectories of the first three axes are planned such as to guarantee the accurate path
tracking and the fulfillment of the time-law". Its Table I reports 15.61° (vertical line) and
17.33° (horizontal line) of orientation change at 0.4 m/s.

This module's model of it, for a line the user marks critical as a whole:

1. The wrist joints (4, 5, 6) go from the start configuration's wrist to the end pose's
   wrist *nearest* to it: among every IK solution of the last reference on the start's arm
   branch (shoulder, elbow), with q5 of either sign and every turn of q4 and q6 within
   range, the one with the smallest largest wrist-joint move. Passing q5 = 0 on the way is
   harmless: the wrist is interpolated in joint space, not solved from an orientation.
2. Each wrist joint follows q_w(t) = q_w,start + (q_w,end − q_w,start) σ(t), where σ is the
   path's own normalised arc length at tick t: the wrist starts and ends at rest with the
   path, and its point-to-point motion is as smooth as the time law.
3. Joints 1-3 keep the tool on the path: Newton's method on the tool position, with the
   wrist held, from the previous tick's arm (pinocchio's Jacobian, position rows, arm
   columns), to 1e-10 m.
4. The commanded q̇ and q̈ are the backward differences of the commanded q (what the
   controller checks anyway); the orientation change is Φ = RPY(⁰_TRᵀ ⁰_T̃R) of the achieved
   tool frame against the nominal one, reported as max |α, β, γ| as in Table I.

Every command then goes through the same recorder and controller checks as a SAS run
(:class:`sas_stack.run.simulate.RunRecorder`). What is left out: the CSAS's own choice of the
wrist's time law (not published), and its feasibility planning of the wrist motion (here the
wrist's rates follow from the path's time law; the controller's checks judge the result).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference, JointCommand
from sas_base.rotations import matrix_to_rpy
from sas_base.wire import Telemetry
from sas_stack.config import Scenario
from sas_stack.run.simulate import RunRecorder, RunResult, references_of, run_preflight

NEWTON_TOLERANCE = 1e-10  # [m] of tool position
NEWTON_ITERATIONS = 20


@dataclass(frozen=True)
class CsasTrajectory:
    """The CSAS-like joint trajectory of a path.

    Attributes:
        q: Commanded joints [rad], (n, 6), one row per reference.
        phi: Orientation change Φ [rad] (RPY of nominalᵀ · achieved), (n, 3).
        position_error: |FK(q) − p_ref| [m], (n,).
        q_end: The end configuration chosen for the wrist [rad], (6,).
    """

    q: np.ndarray
    phi: np.ndarray
    position_error: np.ndarray
    q_end: np.ndarray


def path_progress(references: Sequence[CartesianReference]) -> np.ndarray:
    """σ: the normalised arc length along the references' positions, 0 to 1, (n,)."""
    positions = np.array([r.position_tool_in_base for r in references])
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    return arc / arc[-1] if arc[-1] > 0.0 else np.zeros(len(references))


def backward_differences(
    x: np.ndarray, x_rest: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """First and second backward differences of the samples ``x`` (n, k), from rest at ``x_rest``.

    What the controller checks: (x_k − x_{k−1})/dt and (x_k − 2x_{k−1} + x_{k−2})/dt², dt [s].
    """
    padded = np.vstack([x_rest, x_rest, x])
    return np.diff(padded, axis=0)[1:] / dt, np.diff(padded, n=2, axis=0) / (dt * dt)


def nearest_end_wrist(
    model: RobotModel, ref_end: CartesianReference, q_start: np.ndarray
) -> np.ndarray | None:
    """The end pose's IK solution on ``q_start``'s arm branch whose wrist is nearest its own.

    None if the end pose has no solution on that arm branch within the ranges.
    """
    start_branch = model.branch_of(q_start)
    best, best_move = None, np.inf
    two_pi = 2.0 * np.pi
    for q in model.configurations(ref_end.position_tool_in_base, ref_end.oRtool, q_start):
        branch = model.branch_of(q)
        if (branch.shoulder, branch.elbow) != (start_branch.shoulder, start_branch.elbow):
            continue
        for k6 in (-1, 0, 1):  # joint 6 on every turn in range, not only the seed's
            candidate = q.copy()
            candidate[5] = q[5] + k6 * two_pi
            if not model.lower[5] <= candidate[5] <= model.upper[5]:
                continue
            move = float(np.max(np.abs(candidate[3:] - q_start[3:])))
            if move < best_move:
                best, best_move = candidate, move
    return best


def continuous_end(
    model: RobotModel, references: Sequence[CartesianReference], q_start: np.ndarray
) -> np.ndarray | None:
    """Where the nominal IK ends when followed tick by tick on ``q_start``'s branch.

    It is the end configuration of the SAS-off run (q4 and q6 swung by about π near the
    singular point); None if it leaves the joint ranges on the way.
    """
    branch, q = model.branch_of(q_start), np.array(q_start, dtype=float)
    for ref in references:
        result = model.inverse_on_branch(ref.position_tool_in_base, ref.oRtool, q, branch)
        if not result.ok:
            return None
        q = result.q
    return q


END_CHOICES = ("nearest", "continuous")  # the wrist's end configuration (module docstring)


def _arm_newton(model: RobotModel, q: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, float]:
    """Joints 1-3 of ``q`` moved so the tool reaches ``position`` [m]; (q, residual [m])."""
    q = q.copy()
    error = np.inf
    for _ in range(NEWTON_ITERATIONS):
        p, _ = model.forward(q)
        residual = position - p
        error = float(np.linalg.norm(residual))
        if error <= NEWTON_TOLERANCE:
            break
        arm = model.jacobian(q)[:3, :3]
        q[:3] += np.linalg.solve(arm, residual)
    return q, error


def csas_trajectory(
    model: RobotModel,
    references: Sequence[CartesianReference],
    q_start: np.ndarray,
    end: str = "nearest",
) -> CsasTrajectory | None:
    """The CSAS-like joints for ``references`` from ``q_start`` (module docstring).

    ``end`` chooses the wrist's end configuration: "nearest" (the smallest wrist move, the
    model's default) or "continuous" (where the nominal IK ends, :func:`continuous_end`).
    None if there is no such end configuration.

    Raises:
        ValueError: ``end`` is not one of :data:`END_CHOICES` (programmer error).
    """
    if end not in END_CHOICES:
        raise ValueError(f"end: one of {END_CHOICES}, got {end!r}")
    if end == "nearest":
        q_end = nearest_end_wrist(model, references[-1], q_start)
    else:
        q_end = continuous_end(model, references, q_start)
    if q_end is None:
        return None
    sigma = path_progress(references)
    wrist_start, wrist_move = q_start[3:], q_end[3:] - q_start[3:]
    q = np.array(q_start, dtype=float)
    previous = q.copy()
    rows, phis, errors = [], [], []
    for ref, s in zip(references, sigma, strict=True):
        guess = 2.0 * q - previous  # the arm extrapolated one tick: Newton then takes ~1 step
        previous = q
        guess[3:] = wrist_start + wrist_move * s
        q, error = _arm_newton(model, guess, ref.position_tool_in_base)
        _, rotation = model.forward(q)
        rows.append(q.copy())
        phis.append(matrix_to_rpy(ref.oRtool.T @ rotation))
        errors.append(error)
    return CsasTrajectory(np.array(rows), np.array(phis), np.array(errors), q_end)


def simulate_csas(
    scenario: Scenario,
    model: RobotModel,
    observers: Sequence = (),
    stop_on_violation: bool = True,
    end: str = "nearest",
) -> RunResult:
    """Run the CSAS-like baseline on ``scenario``'s line, judged like a SAS run.

    Starts from the pre-flight's start configuration; ``observers`` are called with
    (reference, command, Φ [rad]) for every executed command; ``end`` as in
    :func:`csas_trajectory`.

    Raises:
        StartPoseError: The start pose has no IK solution.
    """
    references = references_of(scenario)
    check = run_preflight(model, scenario, references)
    q_start = (check.chosen or check.configured).q_start
    recorder = RunRecorder(scenario, model, "csas", q_start, None, stop_on_violation)
    recorder.preflight = check.as_dict()
    trajectory = csas_trajectory(model, references, q_start, end)
    completed, stop_reason = trajectory is not None, None
    if trajectory is None:
        stop_reason = f"no {end} end configuration on the start's arm branch"
    else:
        dt = scenario.params.dt
        qd, qdd = backward_differences(trajectory.q, q_start, dt)
        for k, ref in enumerate(references):
            cmd = JointCommand(tick=ref.tick, t=ref.t, q=trajectory.q[k], qd=qd[k], qdd=qdd[k])
            reason = recorder.record(ref, cmd, _telemetry(cmd, trajectory.phi[k]))
            if reason is not None and stop_on_violation:
                completed, stop_reason = False, f"controller stop: {reason.message}"
                break
            for observer in observers:
                observer(ref, cmd, trajectory.phi[k])
    recorder.close()
    summary = recorder.summary(completed, stop_reason)
    verdict = recorder.verdict(completed, stop_reason)
    return RunResult(completed, verdict, summary, [], [], check)


def _telemetry(cmd: JointCommand, phi: np.ndarray) -> Telemetry:
    zero = np.zeros(3)
    return Telemetry(
        tick=cmd.tick,
        t=cmd.t,
        sd_alarm=False,
        sas_status="ok",
        lp_status="off",
        lp_case="off",
        lp_iterations=0,
        compute_ns=0,
        phi_hat=zero,
        phi=phi,
        phi_dot=zero,
        phi_ddot=zero,
        bounds=np.zeros(12),
        q5_nominal=float("nan"),
        lp_objective=float("nan"),
    )
