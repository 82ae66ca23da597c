"""The SAS cycle's faults, named, and its controlled stop.

The compiled front (:mod:`sas_service.core.front`) only flags a fault; :meth:`Stops.modified_fault`
runs the same IK and tests in Python to name the joint, the value and the bound. Any fault
starts a controlled stop (:meth:`Stops.brake`): from the last command every joint brakes at
:data:`BRAKING_FRACTION` of its acceleration bound to rest, then holds.
"""

from __future__ import annotations

import numpy as np

from sas_base.checks import StopReason, position_stop
from sas_base.kinematics import Branch, IkResult, IkStatus, RobotModel
from sas_base.messages import CartesianReference, JointCommand
from sas_base.rotations import rpy_to_matrix
from sas_service.core.bounds import first_unstoppable
from sas_service.core.filters import FilterState
from sas_service.core.ik import BranchIk
from sas_service.core.state import SasOutput, SasParams, SasState, SasStatus

CONTINUITY_FACTOR = 10.0  # a step beyond 10x the velocity bound over one tick is a jump
BRAKING_FRACTION = 0.98  # the controlled stop brakes at 98 % of the acceleration bounds
_ZERO3 = np.zeros(3)


def _nonzero(vector: np.ndarray) -> bool:
    """Whether a 3-vector has a nonzero entry (``ndarray.any`` costs ~10x more on three)."""
    return vector[0] != 0.0 or vector[1] != 0.0 or vector[2] != 0.0


def singular_stop(tick: int, q: np.ndarray) -> StopReason:
    """The controlled stop of a pose whose tool Jacobian is singular (no velocity IK)."""
    return StopReason(
        kind=SasStatus.SINGULAR.value,
        tick=tick,
        value=float(q[4]),
        message=(
            f"SAS controlled stop at tick {tick}: the tool Jacobian is singular at"
            f" q5 = {float(q[4]):+.6f} rad (no joint velocity follows the path there)"
        ),
    )


def bound_stop(tick: int, reason: StopReason) -> StopReason:
    """The controlled stop of a command that would fail the controller's checks (not sent)."""
    return StopReason(
        kind=SasStatus.BOUND_STOP.value,
        tick=tick,
        joint=reason.joint,
        quantity=reason.quantity,
        value=reason.value,
        bound=reason.bound,
        message=(
            f"SAS controlled stop at tick {tick}: joint {reason.joint}"
            f" {reason.quantity} {reason.value:+.4f} would break its bound"
            f" {reason.bound:+.4f} (command not sent)"
        ),
    )


class Stops:
    """The faults of one robot model and parameter set, and the controlled stop.

    Args:
        model: Robot model.
        ik: Its compiled IK on a branch.
        params: The SAS parameters (``joint_bounds``, ``dt``).
    """

    def __init__(self, model: RobotModel, ik: BranchIk, params: SasParams) -> None:
        self.model, self.ik, self.params = model, ik, params
        b = params.joint_bounds
        speed = np.maximum(-b.qd_lower, b.qd_upper)
        self._max_step = CONTINUITY_FACTOR * speed * params.dt  # [rad] per tick
        self._braking = (-BRAKING_FRACTION * b.qdd_lower, BRAKING_FRACTION * b.qdd_upper)
        # the same as plain floats, for the per-joint checks of the cycle
        self._ranges = (model.lower.tolist(), model.upper.tolist())
        self._steps = self._max_step.tolist()

    @property
    def front_constants(self) -> np.ndarray:
        """The front kernel's constants: continuity steps, braking up and down, (18,)."""
        return np.concatenate((self._max_step, *self._braking)).astype(float)

    def modified_fault(
        self, state: SasState, ref: CartesianReference, branch: Branch
    ) -> tuple[StopReason | None, np.ndarray, np.ndarray]:
        """Step 3 in Python when the front kernel found a fault: (the fault, q̃, ⁰R_T̃).

        The same compiled IK and the same tests, with the reasons named; the fault is None only
        if this path finds none (then the cycle goes on with its q̃).
        """
        p, o_r_t, phi = ref.position_tool_in_base, ref.oRtool, state.filter.position
        nominal = self.ik(p, o_r_t, state.q_nominal, branch, check_ranges=False)
        if _nonzero(phi):
            modified, o_r_mod = self.ik.deviated(p, o_r_t, phi, state.q_command, branch)
        else:
            o_r_mod = o_r_t
            modified = self._nominal_as_command(nominal, p, o_r_t, state.q_command, branch)
        fault = (
            None
            if modified is nominal
            else self._ik_fault(modified, nominal, state.q_command, branch, ref.tick)
        )
        if fault is None:
            fault = self.range_fault(modified.q, state.q_command, branch, ref.tick)
        return fault, modified.q, o_r_mod

    def _nominal_as_command(
        self, nominal: IkResult, p: np.ndarray, o_r_t: np.ndarray, q_near: np.ndarray, branch
    ) -> IkResult:
        """With Φ = 0 the command is the nominal solution, if it is in range and continuous."""
        if nominal.ok:
            q = nominal.q.tolist()
            in_range = all(lo <= qj <= hi for qj, lo, hi in zip(q, *self._ranges, strict=True))
            if in_range and self.jump(q, q_near.tolist()) is None:
                return nominal
        return self.ik(p, o_r_t, q_near, branch)

    def jump(self, q: list[float], q_near: list[float]) -> int | None:
        """The first joint (0-based) that moves more than its continuity step, or None."""
        for j, (qj, nj, step) in enumerate(zip(q, q_near, self._steps, strict=True)):
            if abs(qj - nj) > step:
                return j
        return None

    def _ik_fault(
        self, modified: IkResult, nominal: IkResult, q_near: np.ndarray, branch, tick: int
    ) -> StopReason | None:
        """The reason to stop when the commanded pose has no continuous solution on the branch."""
        model = self.model
        if modified.status is IkStatus.UNREACHABLE or nominal.status is IkStatus.UNREACHABLE:
            return StopReason(
                kind=SasStatus.IK_FAILED.value,
                tick=tick,
                message=f"no inverse-kinematics solution at tick {tick}: the wrist centre is"
                " out of the arm's reach",
            )
        if modified.status is IkStatus.JOINT_LIMIT:
            joint = modified.joint
            value = float(modified.q[joint - 1])
            bound = model.limit_beyond(joint, value)
            return position_stop(
                SasStatus.BRANCH_LOST.value,
                tick,
                joint,
                value,
                bound,
                f"IK branch {branch} lost at tick {tick}: joint {joint} would be at"
                f" {value:+.4f} rad, beyond its range limit {bound:+.4f} rad",
            )
        j = self.jump(modified.q.tolist(), q_near.tolist())
        if j is not None:
            jump = float(modified.q[j] - q_near[j])
            return position_stop(
                SasStatus.IK_DISCONTINUOUS.value,
                tick,
                j + 1,
                jump,
                float(self._max_step[j]),
                f"IK solution not continuous at tick {tick}: joint {j + 1} would jump"
                f" by {jump:+.4f} rad in one tick on branch {branch}",
            )
        return None

    def range_fault(
        self, q: np.ndarray, q_prev: np.ndarray, branch, tick: int
    ) -> StopReason | None:
        """The reason to stop now if, after commanding ``q``, a joint could not stop in range.

        With v = (q - q_prev)/dt, braking at :data:`BRAKING_FRACTION` of the acceleration bound
        from ``q_prev`` must end inside the range (``sas_service.core.bounds.stopping_speed``); the
        previous tick passed the same test, so stopping from it instead always can.
        """
        dt = self.params.dt
        j, upper = first_unstoppable(
            q, q_prev, self.model.lower, self.model.upper, *self._braking, self.params.dt
        )
        if j >= 0:
            qj, v = float(q[j]), float((q[j] - q_prev[j]) / dt)
            limit = float(self.model.upper[j] if upper else self.model.lower[j])
            return position_stop(
                SasStatus.RANGE_STOP.value,
                tick,
                j + 1,
                qj,
                limit,
                f"SAS controlled stop at tick {tick}: joint {j + 1} moving at"
                f" {v:+.3f} rad/s at {qj:+.4f} rad could no longer stop before its range"
                f" limit {limit:+.4f} rad on branch {branch}",
            )
        return None

    def brake(
        self,
        state: SasState,
        ref: CartesianReference,
        phi_hat: np.ndarray | None,
        fault: StopReason,
        q_nom: np.ndarray | None = None,
        sd: bool = False,
        branch: Branch | None = None,
    ) -> tuple[SasOutput, SasState]:
        """One tick of the controlled stop: every joint brakes at its bound, then holds.

        From the backward-difference velocity v of the last two commands, each joint's next
        velocity is v reduced by at most :data:`BRAKING_FRACTION` of its acceleration bound
        times dt, down to zero; the position moves by it. The command therefore passes the
        controller's checks, backward differences included, and (by :meth:`range_fault`)
        every joint stops inside its range.
        """
        dt = self.params.dt
        q_prev = state.q_command
        before = state.q_before
        v_prev = (q_prev - before) / dt
        moving = v_prev != 0.0
        decel = np.where(v_prev > 0.0, self._braking[0], self._braking[1]) * dt
        v_next = np.sign(v_prev) * np.maximum(np.abs(v_prev) - decel, 0.0)
        q = q_prev + v_next * dt
        qdd = (v_next - v_prev) / dt
        if state.halt is None:
            status = SasStatus(fault.kind)
        else:
            status = SasStatus.STOPPING if moving.any() else SasStatus.STOPPED
        command = JointCommand(tick=ref.tick, t=ref.t, q=q, qd=v_next, qdd=qdd)
        filt = state.filter
        output = SasOutput(
            status=status,
            command=command,
            sd_alarm=sd,
            q5_nominal=float(state.q_nominal[4] if q_nom is None else q_nom[4]),
            phi_hat=_ZERO3 if phi_hat is None else phi_hat,
            phi=filt.position,
            phi_dot=np.zeros(3),
            phi_ddot=np.zeros(3),
            oRtool=ref.oRtool @ rpy_to_matrix(filt.position),
            halt=fault,
        )
        frozen = FilterState(filt.position, np.zeros(3), np.zeros(3))
        next_state = SasState(
            frozen,
            state.q_nominal,
            q,
            state.basis,
            False,
            q_prev,
            branch or state.branch,
            fault,
        )
        return output, next_state
