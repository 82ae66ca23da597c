"""One 2 ms cycle of the Singularity Avoidance System (Fig. 1 of the paper).

``SasCycle.step(state, reference) -> (SasOutput, SasState)``; the caller holds the state.

Per cycle, with the nominal reference (p_T, v_T, a_T, ⁰_TR, ω_T, α_T) of tick k:

1. nominal IK → q_T; SD (eq. 5) on q5 and its backward difference;
2. OM (eqs. 6-8) when the SD alarm is up, else Φ̂ = 0;
3. IK of the modified pose ⁰_TR · R(Φ_k) → q̃, Jacobian, (17)-(22) at (Φ_k, Φ̇_k);
4. EBE: the LP (28)-(32), warm-started from the previous optimal basis;
5. NFS: Φ̈_k within the equivalent bounds, next (Φ, Φ̇);
6. OS (eqs. 11-14) → ω_T̃, α_T̃, and the joint command
   q̇ = J⁻¹ v̄_T̃ (15), q̈ = J⁻¹ (ā_T̃ - J̇ q̇) (20).

With ``enabled=False`` the same chain runs with Φ ≡ 0 (steps 2, 4, 5 skipped): the plain
inverse kinematics of the nominal trajectory.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np

from sas_service.bounds import (
    BoundTerms,
    EbeStatus,
    EquivalentBounds,
    JointBounds,
    Objective,
    bound_terms,
    evaluate_bounds,
    joint_velocity_terms,
)
from sas_service.detector import DetectorParams, singularity_alarm
from sas_service.errors import ParameterError
from sas_service.filters import FilterState, filter_step
from sas_service.kinematics import RobotModel
from sas_service.lp import LpStatus, WarmStartCase
from sas_service.modifier import ModifierParams, OrientationModifier
from sas_service.rotations import rpy_to_matrix
from sas_service.synthesizer import synthesize
from sas_stack.messages import CartesianReference, JointCommand


class SasStatus(enum.Enum):
    """Outcome of one cycle. Anything but OK raises the SAS alarm flag."""

    OK = "ok"
    LP_RELAXED = "lp_relaxed"  # the nominal motion alone breaks a bound (LP infeasible)
    LP_FAILED = "lp_failed"  # the solver failed; the deviation's derivatives were frozen
    IK_FAILED = "ik_failed"  # no IK solution: the previous position is held, at rest


@dataclass(frozen=True)
class SasParams:
    """All parameters of the SAS (Section VI of the paper by default).

    Attributes:
        detector: SD thresholds.
        modifier: OM parameters.
        k: Weight of velocity against acceleration bounds in the LP [1/s].
        objective: LP objective.
        dt: Sample time [s].
        joint_bounds: Bounds (1)-(2).
    """

    detector: DetectorParams = field(default_factory=DetectorParams)
    modifier: ModifierParams = field(default_factory=ModifierParams)
    k: float = 10.0
    objective: Objective = Objective.HALF_WIDTHS
    dt: float = 0.002
    joint_bounds: JointBounds = field(default_factory=lambda: JointBounds.symmetric(10, 100))

    def __post_init__(self) -> None:
        if not 0.0 < self.dt <= 0.1:
            raise ParameterError(f"cycle.dt: must be in (0, 0.1] s, got {self.dt}")
        if not self.k > 0.0:
            raise ParameterError(f"bounds_evaluator.k: must be > 0, got {self.k}")


@dataclass(frozen=True)
class SasState:
    """What the SAS carries from one cycle to the next.

    Attributes:
        filter: NFS state (Φ, Φ̇) at the coming tick.
        q_nominal: IK of the previous nominal pose [rad], (6,).
        q_command: Previous commanded joints [rad], (6,).
        basis: Previous optimal LP basis.
        first: Whether no cycle ran yet (no backward difference for q̇5).
    """

    filter: FilterState
    q_nominal: np.ndarray
    q_command: np.ndarray
    basis: np.ndarray | None = None
    first: bool = True

    @classmethod
    def initial(cls, q: np.ndarray) -> SasState:
        """State before the first cycle, IK branches seeded by ``q`` [rad]."""
        q = np.asarray(q, dtype=float)
        return cls(FilterState.at_rest(), q.copy(), q.copy())


@dataclass(frozen=True)
class SasOutput:
    """Everything one cycle produces: the command and its telemetry.

    Attributes:
        status: Outcome; ``alarm`` is True unless OK.
        command: Joint command for the tick.
        sd_alarm: SD output, eq. (5).
        q5_nominal: q5 of the nominal pose [rad].
        phi_hat: OM output Φ̂ [rad], (3,).
        phi: Applied deviation Φ [rad], (3,).
        phi_dot: Φ̇ [rad/s], (3,).
        phi_ddot: Φ̈ [rad/s²], (3,).
        bounds: Equivalent bounds used by the NFS.
        lp_status: LP solver status (None when the SAS is off).
        lp_case: Warm-start case (None when the SAS is off).
        lp_iterations: Simplex pivots.
        lp_ns: LP build and solve time [ns] (a duration, for telemetry only).
        lp_objective: Optimal λ of the LP (NaN when not solved).
        terms: The terms of (17)-(22) the LP was built from (None when the SAS is off).
        oRtool: Orientation of the modified tool frame T̃, (3, 3).
    """

    status: SasStatus
    command: JointCommand
    sd_alarm: bool
    q5_nominal: float
    phi_hat: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    phi_ddot: np.ndarray
    bounds: EquivalentBounds
    lp_status: LpStatus | None
    lp_case: WarmStartCase | None
    lp_iterations: int
    lp_ns: int
    lp_objective: float
    terms: BoundTerms | None
    oRtool: np.ndarray

    @property
    def alarm(self) -> bool:
        """The SAS alarm flag the rest of the stack sees."""
        return self.status is not SasStatus.OK


_ZERO3 = np.zeros(3)


class SasCycle:
    """The SAS chain for one robot model and one parameter set.

    Args:
        model: Robot model.
        params: Parameters.
        enabled: Whether the SAS modifies the orientation (False: plain IK). It may be changed
            between cycles; when switched off with a deviation applied, the deviation is first
            brought back to zero by the NFS, within the equivalent bounds.
    """

    def __init__(self, model: RobotModel, params: SasParams, enabled: bool = True) -> None:
        self.model = model
        self.params = params
        self.enabled = enabled
        self.modifier = OrientationModifier(model, params.modifier)

    def step(self, state: SasState, ref: CartesianReference) -> tuple[SasOutput, SasState]:
        """Run one cycle for the reference of tick ``ref.tick``."""
        model, params = self.model, self.params
        p, o_r_t = ref.position_tool_in_base, ref.oRtool
        nominal = model.inverse(p, o_r_t, state.q_nominal)
        q_nom = nominal.q
        q5_dot = 0.0 if state.first else (q_nom[4] - state.q_nominal[4]) / params.dt
        filt = state.filter
        # switched off with a deviation still applied: keep the chain running with Φ̂ = 0,
        # so the NFS brings Φ back to 0 within the bounds instead of jumping
        active = self.enabled or bool(filt.position.any() or filt.velocity.any())
        phi, phi_dot = filt.position, filt.velocity
        sd = phi_hat = None
        if self.enabled and nominal.ok:
            sd = singularity_alarm(q_nom[4], q5_dot, params.detector)
            if sd:
                speed = math.hypot(*ref.velocity_tool_in_base.tolist())
                phi_hat = self.modifier(p, o_r_t, q_nom, speed).phi_hat
        if phi_hat is None:
            phi_hat = _ZERO3

        # modified pose and its IK (step 3)
        if phi.any():
            o_r_mod = o_r_t @ rpy_to_matrix(phi)
            modified = model.inverse(p, o_r_mod, state.q_command)
        else:
            o_r_mod, modified = o_r_t, nominal
        if not (nominal.ok and modified.ok):
            return self._hold(state, ref, q_nom, phi_hat, bool(sd))
        q = modified.q
        j_inv = np.linalg.inv(model.jacobian(q))
        a_matrix, qd_nominal, qd = joint_velocity_terms(
            j_inv, o_r_t, ref.velocity_tool_in_base, ref.angular_velocity, phi, phi_dot
        )
        j_dot_qd = model.jacobian_dot_qd(q, qd)

        status = SasStatus.OK
        lp_status = lp_case = None
        lp_iterations = lp_ns = 0
        basis = state.basis
        bounds = EquivalentBounds.zero()
        terms = None
        lp_objective = float("nan")
        if active:
            terms = bound_terms(
                j_inv,
                j_dot_qd,
                o_r_t,
                ref.acceleration_tool_in_base,
                ref.angular_velocity,
                ref.angular_acceleration,
                phi,
                phi_dot,
                a_matrix,
                qd_nominal,
                qd,
                params.joint_bounds,
            )
            start = time.perf_counter_ns()
            ebe = evaluate_bounds(terms, params.k, params.objective, state.basis)
            lp_ns = time.perf_counter_ns() - start
            bounds = ebe.bounds
            lp_status, lp_case, lp_iterations = ebe.lp.status, ebe.lp.case, ebe.lp.iterations
            lp_objective = ebe.lp.objective
            basis = ebe.lp.basis if ebe.lp.basis is not None else state.basis
            if ebe.status is EbeStatus.RELAXED:
                status = SasStatus.LP_RELAXED
            elif ebe.status is EbeStatus.FAILED:
                status = SasStatus.LP_FAILED
            next_filter = filter_step(filt, phi_hat, bounds, params.dt)
        else:
            next_filter = FilterState.at_rest()  # inactive: Φ, Φ̇ and Φ̈ are all zero
        phi_ddot = next_filter.acceleration

        # OS and joint accelerations (step 6)
        mod = synthesize(
            o_r_t, ref.angular_velocity, ref.angular_acceleration, phi, phi_dot, phi_ddot
        )
        acc = np.concatenate([ref.acceleration_tool_in_base, mod.angular_acceleration])
        qdd = j_inv @ (acc - j_dot_qd)
        command = JointCommand(tick=ref.tick, t=ref.t, q=q, qd=qd, qdd=qdd)
        output = SasOutput(
            status=status,
            command=command,
            sd_alarm=bool(sd),
            q5_nominal=float(q_nom[4]),
            phi_hat=phi_hat,
            phi=phi,
            phi_dot=phi_dot,
            phi_ddot=phi_ddot,
            bounds=bounds,
            lp_status=lp_status,
            lp_case=lp_case,
            lp_iterations=lp_iterations,
            lp_ns=lp_ns,
            lp_objective=lp_objective,
            terms=terms,
            oRtool=o_r_mod,
        )
        return output, SasState(next_filter, q_nom, q, basis, False)

    def _hold(self, state, ref, q_nom, phi_hat, sd):
        """IK failed: hold the previous position at rest and freeze the deviation."""
        zeros = np.zeros(6)
        command = JointCommand(tick=ref.tick, t=ref.t, q=state.q_command, qd=zeros, qdd=zeros)
        filt = state.filter
        frozen = FilterState(filt.position, np.zeros(3), np.zeros(3))
        output = SasOutput(
            status=SasStatus.IK_FAILED,
            command=command,
            sd_alarm=sd,
            q5_nominal=float(q_nom[4]),
            phi_hat=phi_hat,
            phi=filt.position,
            phi_dot=filt.velocity,
            phi_ddot=np.zeros(3),
            bounds=EquivalentBounds.zero(),
            lp_status=None,
            lp_case=None,
            lp_iterations=0,
            lp_ns=0,
            lp_objective=float("nan"),
            terms=None,
            oRtool=ref.oRtool @ rpy_to_matrix(filt.position),
        )
        return output, SasState(frozen, state.q_nominal, state.q_command, state.basis, False)
