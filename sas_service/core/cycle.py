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

Beyond the paper (docs/sas.md, "Guarantees"):

- the IK stays on the branch (shoulder, elbow, wrist) of the start configuration, every joint
  unwrapped continuously; a branch that leaves a joint range, a pose out of reach or a
  solution that jumps is a typed status, never a silent switch to another branch;
- the equivalent bounds include the joint ranges (velocity bounds tightened so that every
  joint can still stop inside its range, in discrete time) and a margin for the backward
  differences the controller checks;
- with the SAS on, each command is checked with the controller's own checks
  (:func:`sas_base.checks.check_command`) before it leaves;
- a command after which a joint could no longer stop inside its range is not sent;
- any of these faults starts a controlled stop: from the last command, every joint brakes
  with its acceleration bound to rest, then holds. The run's verdict names the cause
  (``SasOutput.halt``).
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sas_base.alarm_sources import SAS_STOP_KINDS
from sas_base.checks import CommandLimits, StopReason, check_command, position_stop
from sas_base.kinematics import Branch, IkResult, IkStatus, RobotModel
from sas_base.messages import CartesianReference, JointCommand
from sas_base.rotations import rpy_to_matrix
from sas_service.core.bounds import (
    UNIT_WEIGHTS,
    BoundTerms,
    EbeResult,
    EbeStatus,
    EquivalentBounds,
    JointBounds,
    Objective,
    ebe_result,
    first_unstoppable,
    next_basis,
    objective_rows,
    room_weights,
)
from sas_service.core.chain import (
    COMMAND,
    FILTER,
    QD,
    ebe_kernel,
    ebe_parts,
    pack_constants,
    velocity_kernel,
    velocity_parts,
)
from sas_service.core.detector import DetectorParams, singularity_alarm
from sas_service.core.errors import ParameterError
from sas_service.core.filters import FilterState
from sas_service.core.front import (
    FAULT,
    FOUND,
    N_FRONT,
    NOMINAL_CODE,
    PHI_HAT,
    Q_NOM,
    R_MOD,
    SD,
    Q,
    front_kernel,
)
from sas_service.core.ik import BranchIk
from sas_service.core.linalg import compile_kernels
from sas_service.core.look_ahead import LookAhead
from sas_service.core.lp import (
    LP_OPTIMAL,
    MAX_ITERATIONS,
    NO_BASIS,
    LpStatus,
    WarmStartCase,
)
from sas_service.core.modifier import ModifierParams, OrientationModifier, horizon_bends
from sas_service.core.time_scaling import TimeScalingParams

BUDGET_SHARE = 0.95  # the hybrid's look-ahead asks for at most 95 % of the deviation budget
CONTINUITY_FACTOR = 10.0  # a step beyond 10x the velocity bound over one tick is a jump
BRAKING_FRACTION = 0.98  # the controlled stop brakes at 98 % of the acceleration bounds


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


class SasStatus(enum.Enum):
    """Outcome of one cycle. Anything but OK raises the SAS alarm flag.

    The last ten start or continue a controlled stop (:attr:`stops`).
    """

    OK = "ok"
    LP_RELAXED = "lp_relaxed"  # the nominal motion alone breaks a bound (LP infeasible)
    LP_FAILED = "lp_failed"  # the solver failed; the deviation's derivatives were frozen
    IK_FAILED = "ik_failed"  # no IK solution (out of reach): controlled stop
    BRANCH_LOST = "branch_lost"  # the branch's solution leaves a joint range: controlled stop
    IK_DISCONTINUOUS = "ik_discontinuous"  # the solution jumps: controlled stop
    BOUND_STOP = "bound_stop"  # the command would fail the controller's checks: stop
    RANGE_STOP = "range_stop"  # past this tick a joint could no longer stop in its range
    REFERENCE_INVALID = "reference_invalid"  # a reference failed its checks: controlled stop
    REFERENCE_MISSING = "reference_missing"  # a reference will not come: controlled stop
    SINGULAR = "singular"  # the tool Jacobian of the pose is singular: controlled stop
    STOPPING = "stopping"  # braking after one of the above
    STOPPED = "stopped"  # at rest after a controlled stop, holding

    @property
    def stops(self) -> bool:
        """Whether the cycle is part of a controlled stop."""
        return self in _STOP_STATUSES


# the statuses that start a controlled stop are the wire's stop kinds (sas_base); then braking
_STOP_STATUSES = frozenset(
    {status for status in SasStatus if status.value in SAS_STOP_KINDS}
    | {SasStatus.STOPPING, SasStatus.STOPPED}
)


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
        margin: Fraction of each bound the EBE keeps in reserve for the backward differences
            the controller checks (docs/sas.md, "Discrete time"); in [0, 0.5).
        time_scaling: The hybrid's parameters (disabled by default; docs/sas.md, "Hybrid").
    """

    detector: DetectorParams = field(default_factory=DetectorParams)
    modifier: ModifierParams = field(default_factory=ModifierParams)
    k: float = 10.0
    objective: Objective = Objective.HALF_WIDTHS
    dt: float = 0.002
    joint_bounds: JointBounds = field(default_factory=lambda: JointBounds.symmetric(10, 100))
    margin: float = 0.02
    time_scaling: TimeScalingParams = field(default_factory=TimeScalingParams)

    def __post_init__(self) -> None:
        if not 0.0 < self.dt <= 0.1:
            raise ParameterError(f"cycle.dt: must be in (0, 0.1] s, got {self.dt}")
        if not self.k > 0.0:
            raise ParameterError(f"bounds_evaluator.k: must be > 0, got {self.k}")
        if not 0.0 <= self.margin < 0.5:
            raise ParameterError(f"bounds_evaluator.margin: must be in [0, 0.5), got {self.margin}")

    @property
    def ebe_bounds(self) -> JointBounds:
        """The bounds the EBE keeps: ``joint_bounds`` shrunk by ``margin``."""
        b, keep = self.joint_bounds, 1.0 - self.margin
        return JointBounds(
            b.qd_lower * keep, b.qd_upper * keep, b.qdd_lower * keep, b.qdd_upper * keep
        )


class SasState(NamedTuple):
    """What the SAS carries from one cycle to the next.

    Attributes:
        filter: NFS state (Φ, Φ̇) at the coming tick.
        q_nominal: IK of the previous nominal pose [rad], (6,).
        q_command: Previous commanded joints [rad], (6,).
        basis: Previous optimal LP basis.
        first: Whether no cycle ran yet (no backward difference for q̇5).
        q_command_before: Commanded joints two ticks back [rad], (6,) (backward differences).
        branch: IK branch the motion keeps (None: the branch of ``q_command``, set by the
            first cycle).
        halt: Why a controlled stop started, once it has (None while running).
        phi_hat: The look-ahead's last Φ̂ [rad], (3,) (None: none yet), which a continuous
            look-ahead holds while its new one is the same but up to
            :data:`sas_service.core.front.HOLD_BAND` smaller.
    """

    filter: FilterState
    q_nominal: np.ndarray
    q_command: np.ndarray
    basis: np.ndarray | None = None
    first: bool = True
    q_command_before: np.ndarray | None = None
    branch: Branch | None = None
    halt: StopReason | None = None
    phi_hat: np.ndarray | None = None

    @property
    def q_before(self) -> np.ndarray:
        """Commanded joints two ticks back [rad] (the last ones if not recorded)."""
        return self.q_command if self.q_command_before is None else self.q_command_before

    @classmethod
    def initial(cls, q: np.ndarray, branch: Branch | None = None) -> SasState:
        """State before the first cycle, at rest at ``q`` [rad], which also sets the branch."""
        q = np.asarray(q, dtype=float)
        return cls(
            FilterState.at_rest(), q.copy(), q.copy(), q_command_before=q.copy(), branch=branch
        )


class SasOutput(NamedTuple):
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
        oRtool: Orientation of the modified tool frame T̃, (3, 3).
        lp_ns: Time of the compiled EBE call [ns]: the terms, the LP, the NFS step, q̈ and the
            checks (a duration, for telemetry only; the LP is most of it).
        ebe: The EBE's outputs (None when the LP did not run), read through ``bounds``,
            ``ebe_status``, ``lp_status``, ``lp_case``, ``lp_iterations``, ``lp_objective``
            and ``terms``.
        halt: Why the controlled stop started, on that tick and every later one (else None).
    """

    status: SasStatus
    command: JointCommand
    sd_alarm: bool
    q5_nominal: float
    phi_hat: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    phi_ddot: np.ndarray
    oRtool: np.ndarray
    lp_ns: int = 0
    ebe: EbeOutcome | None = None
    halt: StopReason | None = None

    @property
    def alarm(self) -> bool:
        """The SAS alarm flag the rest of the stack sees."""
        return self.status is not SasStatus.OK

    @property
    def bounds(self) -> EquivalentBounds:
        """Equivalent bounds used by the NFS (zero when the LP did not run or failed)."""
        return EquivalentBounds.zero() if self.ebe is None else self.ebe.result.bounds

    @property
    def ebe_status(self) -> EbeStatus | None:
        """EBE outcome (None when the LP did not run)."""
        return None if self.ebe is None else self.ebe.result.status

    @property
    def lp_status(self) -> LpStatus | None:
        """LP solver status (None when the LP did not run)."""
        return None if self.ebe is None else self.ebe.result.lp.status

    @property
    def lp_case(self) -> WarmStartCase | None:
        """Warm-start case (None when the LP did not run)."""
        return None if self.ebe is None else self.ebe.result.lp.case

    @property
    def lp_iterations(self) -> int:
        """Simplex pivots (0 when the LP did not run)."""
        return 0 if self.ebe is None else self.ebe.result.lp.iterations

    @property
    def lp_objective(self) -> float:
        """Optimal λ of the LP (NaN when not solved)."""
        return math.nan if self.ebe is None else self.ebe.result.lp.objective

    @property
    def terms(self) -> BoundTerms | None:
        """The terms of (17)-(22) the LP was built from (None when the LP did not run)."""
        return None if self.ebe is None else self.ebe.terms


class EbeOutcome:
    """The EBE's compiled outputs of one cycle, made result objects when first read.

    The cycle needs only the command, the next state and two status flags from the EBE; the
    rest (:class:`EbeResult`, :class:`BoundTerms`) is telemetry, built here on first access,
    after the command has left, not inside the cycle.

    Args:
        basis: The basis the LP was warm-started from (None: none).
        raw: :func:`sas_service.core.chain.ebe_kernel`'s result.
        chain: :func:`sas_service.core.chain.velocity_kernel`'s packed array (A and q̇).
    """

    __slots__ = ("_basis", "_chain", "_raw", "_result")

    def __init__(self, basis: np.ndarray | None, raw: tuple, chain: np.ndarray) -> None:
        self._basis, self._raw, self._chain = basis, raw, chain
        self._result: EbeResult | None = None

    @property
    def result(self) -> EbeResult:
        """The EBE's result (built once)."""
        if self._result is None:
            _, lp, box, _, _, _ = ebe_parts(self._raw)
            self._result = ebe_result(self._basis, *lp, box)
        return self._result

    @property
    def terms(self) -> BoundTerms:
        """The terms of (17)-(22)."""
        (bias, qd_lower, qd_upper, qdd_lower, qdd_upper), *_ = ebe_parts(self._raw)
        _, a_matrix, _, qd = velocity_parts(self._chain)
        return BoundTerms(a_matrix, qd_lower, qd_upper, qdd_lower, qdd_upper, qd, bias)


_ZERO3 = np.zeros(3)
_WARMED: list[bool] = []  # non-empty once a cycle has warmed the kernels up in this process


def _nonzero(vector: np.ndarray) -> bool:
    """Whether a 3-vector has a nonzero entry (``ndarray.any`` costs ~10x more on three)."""
    return vector[0] != 0.0 or vector[1] != 0.0 or vector[2] != 0.0


class SasCycle:
    """The SAS chain for one robot model and one parameter set.

    Args:
        model: Robot model.
        params: Parameters.
        enabled: Whether the SAS modifies the orientation (False: plain IK). It may be changed
            between cycles; when switched off with a deviation applied, the deviation is first
            brought back to zero by the NFS, within the equivalent bounds.

    Attributes:
        yield_point: Called (no arguments) between the cycle's stages: after steps 1-3 (the
            front kernel: the IKs and the look-ahead) and after the EBE's LP. A
            single-threaded node answers its link there (the sync link's SAS service answers
            the robot's states), so that a reply never waits for a whole cycle; it must not
            touch the cycle. None: nothing.
        yielded_ns: The time spent in ``yield_point`` so far [ns], for a caller that times
            the cycle to leave out.
    """

    def __init__(self, model: RobotModel, params: SasParams, enabled: bool = True) -> None:
        self.yield_point: Callable[[], None] | None = None
        self.yielded_ns = 0  # [ns] spent in yield_point so far (not the cycle's own time)
        self.model = model
        self.ik = BranchIk(model)  # the model's inverse_on_branch, compiled
        self.params = params
        self.enabled = enabled
        self.modifier = OrientationModifier(model, params.modifier)
        self.limits = CommandLimits.of(model.lower, model.upper, params.joint_bounds, params.dt)
        self._ebe_bounds = params.ebe_bounds
        jb = params.joint_bounds
        self._qdd_min = float(min(np.min(-jb.qdd_lower), np.min(jb.qdd_upper)))  # [rad/s²]
        b = params.joint_bounds
        speed = np.maximum(-b.qd_lower, b.qd_upper)
        self._max_step = CONTINUITY_FACTOR * speed * params.dt  # [rad] per tick
        self._braking = (-BRAKING_FRACTION * b.qdd_lower, BRAKING_FRACTION * b.qdd_upper)
        # the same as plain floats, for the per-joint checks of the cycle
        self._ranges = (model.lower.tolist(), model.upper.tolist())
        self._steps = self._max_step.tolist()
        front = np.concatenate((self._max_step, *self._braking)).astype(float)
        assert front.shape == (N_FRONT,)
        front.setflags(write=False)
        self._front_consts = front  # continuity steps, braking up and down (front_kernel)
        self._one_tick = np.zeros(1)  # the ticks of a one-row horizon (unused by the kernel)
        self._chain_consts = pack_constants(model.lower, model.upper, self._ebe_bounds, self.limits)
        self._template = objective_rows(params.objective, float(params.k))
        hybrid = params.time_scaling
        self._look_ahead = LookAhead(
            model,
            params.detector,
            params.modifier,
            self._qdd_min,
            params.dt,
            BUDGET_SHARE * hybrid.max_deviation if hybrid.enabled else None,
        )
        if not _WARMED:
            self.warm_up()

    def warm_up(self) -> None:
        """Compile (or load from numba's disk cache) every kernel the cycle calls, now.

        Then runs a few cycles, SAS on and off, on a still reference at a pose clear of the
        singularity and of the joint ranges (first calls are slow). The constructor calls it
        once per process; it takes about a second from the cache, and about a minute the first
        time after an install or a change to a kernel's source.
        """
        compile_kernels()
        model = self.model
        q = 0.5 * (model.lower + model.upper)
        q[4] = 0.6  # [rad]: clear of the wrist singularity
        position, rotation = model.forward(q)
        zeros = [0.0] * 3
        values = (*position.tolist(), *zeros, *zeros, *rotation.ravel().tolist(), *zeros, *zeros)
        enabled = self.enabled
        try:
            for self.enabled in (True, False):
                state = SasState.initial(q)
                for tick in range(4):
                    ref = CartesianReference.from_checked_values(
                        tick, tick * self.params.dt, values
                    )
                    later = CartesianReference.from_checked_values(
                        tick + 1, (tick + 1) * self.params.dt, values
                    )
                    _, state = self.step(state, ref, (later,))
        finally:
            self.enabled = enabled
        _WARMED.append(True)

    def step(
        self,
        state: SasState,
        ref: CartesianReference,
        preview: Sequence[CartesianReference] = (),
        s_tick: float | None = None,
        horizon: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[SasOutput, SasState]:
        """Run one cycle for the reference of tick ``ref.tick``.

        ``preview``, later references of the same path, lets the SD and the OM act on the
        whole horizon (:meth:`look_ahead_reference`, compiled in
        :mod:`sas_service.core.look_ahead`): the deviation starts earlier and is chosen to
        keep |q5| up until the tool is past the singular point, not only now. ``s_tick`` is
        where ``ref`` is on the path's own time line [ticks] when the hybrid plays it slower
        (default: ``ref.tick``); the preview's ticks count on that line. ``horizon``, instead
        of ``preview``: the same already packed, (rows (m, 24): ``ref``'s values then the later
        references', their path ticks (m,), all after ``s_tick``) as
        :meth:`sas_service.core.time_scaling.Playback.tick` keeps them.
        """
        model, params = self.model, self.params
        if state.halt is not None:
            return self._brake(state, ref, None, state.halt)
        branch = state.branch or model.branch_of(state.q_command)
        ref_values = ref.values()
        s_now = float(ref.tick) if s_tick is None else s_tick
        rows, ticks_array = ref_values.reshape(1, 24), self._one_tick  # the reference alone
        if self.enabled and horizon is not None:
            rows, ticks_array = horizon
        elif self.enabled and preview:
            later = [r for r in preview if r.tick > s_now]
            if later:
                rows = np.concatenate([ref_values, *[r.values() for r in later]])
                rows = rows.reshape(len(later) + 1, 24)
                ticks_array = np.array([s_now, *[r.tick for r in later]], dtype=float)
        filt = state.filter
        phi, phi_dot = filt.position, filt.velocity
        look = self._look_ahead
        code, front = front_kernel(
            rows,
            ticks_array,
            s_now,
            state.q_nominal,
            state.q_command,
            phi,
            _ZERO3 if state.phi_hat is None else state.phi_hat,
            state.first,
            self.enabled,
            look.packed(branch),
            look.consts,
            self._front_consts,
            look.directions,
            look.flags,
        )
        self._yield()
        q_nom = front[Q_NOM]
        sd = bool(code & SD) if self.enabled and not code & NOMINAL_CODE else None
        phi_hat = None
        if code & FOUND:
            phi_hat = front[PHI_HAT]
        elif sd and rows.shape[0] == 1:  # no later reference: the paper's OM on this pose
            speed = math.hypot(*ref.velocity_tool_in_base.tolist())
            phi_hat = self.modifier(ref.position_tool_in_base, ref.oRtool, q_nom, speed).phi_hat
        if phi_hat is None:
            phi_hat = _ZERO3
        # switched off with a deviation still applied: keep the chain running with Φ̂ = 0,
        # so the NFS brings Φ back to 0 within the bounds instead of jumping
        active = self.enabled or _nonzero(phi) or _nonzero(phi_dot)
        o_r_t = ref.oRtool
        if code & FAULT:
            fault, q, o_r_mod = self._modified_fault(state, ref, branch)
            if fault is not None:
                return self._brake(state, ref, phi_hat, fault, q_nom, bool(sd), branch)
        else:
            q = front[Q]
            o_r_mod = front[R_MOD].reshape(3, 3) if _nonzero(phi) else o_r_t
        ok, chain = velocity_kernel(model.jacobian(q), o_r_t, ref_values, phi, phi_dot)
        if not ok:  # no joint velocity gives the tool's: stop before any command uses it
            fault = singular_stop(ref.tick, q)
            return self._brake(state, ref, phi_hat, fault, q_nom, bool(sd), branch)
        qd = chain[QD]
        j_dot_qd = model.jacobian_dot_qd(q, qd)

        status = SasStatus.OK
        lp_ns = 0
        basis = state.basis
        ebe = None
        weights = UNIT_WEIGHTS
        if active and params.objective is Objective.DIRECTED:
            weights = room_weights(phi_hat, phi, phi_dot)
        start = time.perf_counter_ns()
        result = ebe_kernel(
            chain,
            j_dot_qd,
            o_r_t,
            ref_values,
            phi,
            phi_dot,
            phi_hat,
            q,
            state.q_command,
            state.q_before,
            self._chain_consts,
            self._template,
            self._template.shape[0] - 24,
            weights,
            NO_BASIS if state.basis is None else state.basis,
            MAX_ITERATIONS,
            active,
        )
        lp_code, case, _, relaxed, passes, new_basis, packed = result
        values = packed[COMMAND]
        if active:
            lp_ns = time.perf_counter_ns() - start
            self._yield()
            ebe = EbeOutcome(state.basis, result, chain)
            if lp_code != LP_OPTIMAL:
                status = SasStatus.LP_FAILED  # the basis stays the previous one
            elif relaxed:
                status = SasStatus.LP_RELAXED
            basis = next_basis(state.basis, lp_code, new_basis, case)
            nfs = packed[FILTER]
            phi_ddot = nfs[6:9]
            next_filter = FilterState(nfs[0:3], nfs[3:6], phi_ddot)
        else:
            next_filter = FilterState.at_rest()  # inactive: Φ, Φ̇ and Φ̈ are all zero
            phi_ddot = next_filter.acceleration
        if active and not passes:  # the controller's own checks, before the command leaves
            before, qdd = state.q_before, values[12:18]
            reason = check_command(self.limits, ref.tick, q, qd, qdd, state.q_command, before)
            if reason is not None:
                fault = StopReason(
                    kind=SasStatus.BOUND_STOP.value,
                    tick=ref.tick,
                    joint=reason.joint,
                    quantity=reason.quantity,
                    value=reason.value,
                    bound=reason.bound,
                    message=(
                        f"SAS controlled stop at tick {ref.tick}: joint {reason.joint}"
                        f" {reason.quantity} {reason.value:+.4f} would break its bound"
                        f" {reason.bound:+.4f} (command not sent)"
                    ),
                )
                return self._brake(state, ref, phi_hat, fault, q_nom, bool(sd), branch)
        if active and passes:  # the checks passed: 18 finite values
            command = JointCommand.from_checked_values(ref.tick, ref.t, values)
        else:
            command = JointCommand.from_values(ref.tick, ref.t, values)
        output = SasOutput(
            status=status,
            command=command,
            sd_alarm=bool(sd),
            q5_nominal=float(q_nom[4]),
            phi_hat=phi_hat,
            phi=phi,
            phi_dot=phi_dot,
            phi_ddot=phi_ddot,
            oRtool=o_r_mod,
            lp_ns=lp_ns,
            ebe=ebe,
        )
        held = phi_hat if phi_hat is not _ZERO3 else None
        return output, SasState(
            next_filter, q_nom, q, basis, False, state.q_command, branch, phi_hat=held
        )

    def _yield(self) -> None:
        if self.yield_point is not None:
            start = time.perf_counter_ns()
            self.yield_point()
            self.yielded_ns += time.perf_counter_ns() - start

    def halt(
        self, state: SasState, ref: CartesianReference, fault: StopReason
    ) -> tuple[SasOutput, SasState]:
        """Start (or go on with) a controlled stop for a reason found outside the cycle.

        For a reference that failed its checks where it entered (``sas_base.reference_checks``):
        the cycle brakes from the last command as for its own faults; ``ref`` gives only the
        tick, t and the nominal orientation reported with the command.
        """
        return self._brake(state, ref, None, state.halt or fault)

    def look_ahead_reference(
        self,
        ref: CartesianReference,
        later: Sequence[CartesianReference],
        q_nom: np.ndarray,
        branch: Branch,
        sd: bool,
        s_now: float,
    ) -> np.ndarray | None:
        """The look-ahead's Φ̂ for the horizon ``ref`` + ``later``, or None if the SD is quiet.

        With the hybrid on, a Φ̂ beyond its deviation budget is scaled down to it.

        The SD runs on every pose of the horizon (|q5| from the vectorised wrist bend, q̇5 as
        the difference to the current nominal q5). If it alarms anywhere, the gain is the
        paper's largest c(q) over the alarmed poses; the candidates are the 26 directions of
        eq. (6) at ``levels`` fractions of it. For each fraction, smallest first, the directions
        are tried in the order of their *worst* |q5| over the horizon, largest first (ties in
        a stable order); the first that improves on the nominal worst and keeps the tool on
        the same side of the singular point is kept (joint 4 within π/2 of
        its nominal value where the nominal passes closest, so joint 4 does not swing the
        other way round, towards its range); the first fraction whose worst |q5| reaches the
        need is Φ̂, else the largest one kept. The need is ``q5_margin`` · w / sqrt(q̈_max),
        q̈_max the smallest acceleration bound, w the horizon's top speed ‖v_T‖ (``need =
        "speed"``) or the fastest rate of the nominal |q5| over it [rad/s] (``"sweep"``: how
        fast the forearm axis sweeps past the flange axis). With ``continuous`` the magnitude
        is interpolated, in that direction, between the level below and that one, to where the
        worst |q5| just meets the need (zero if the nominal already meets it; docs/sas.md,
        "SAS modes").
        """
        model, params = self.model, self.params
        mod = params.modifier
        poses = [ref, *later]
        positions = np.array([r.position_tool_in_base for r in poses])
        rotations = np.array([r.oRtool for r in poses])
        speeds = [math.hypot(*r.velocity_tool_in_base.tolist()) for r in poses]
        nominal = horizon_bends(model, positions, rotations, q_nom, 0.0, 0).nominal
        q5 = branch.wrist * nominal
        gains = [mod.gain(speeds[0], q_nom[4])] if sd else []
        for k, r in enumerate(later, start=1):
            q5_dot = (q5[k] - q_nom[4]) / ((r.tick - s_now) * params.dt)
            if singularity_alarm(float(q5[k]), q5_dot, params.detector):
                gains.append(mod.gain(speeds[k], float(q5[k])))
        if not gains:
            return None
        hybrid = params.time_scaling
        bends = horizon_bends(model, positions, rotations, q_nom, max(gains), mod.levels)
        critical = int(np.argmin(bends.nominal))
        q_critical = q_nom
        if critical > 0:
            solved = self.ik(
                positions[critical], rotations[critical], q_nom, branch, check_ranges=False
            )
            if not solved.ok:
                return None
            q_critical = solved.q
        base = float(bends.nominal.min())
        target = self._need(ref, later, bends.nominal, speeds, s_now)
        same_side: dict[int, bool] = {}  # per direction, checked at the largest magnitude

        def keeps_side(direction: int) -> bool:
            if direction not in same_side:
                side = self.ik(
                    positions[critical],
                    rotations[critical] @ rpy_to_matrix(bends.candidate(mod.levels - 1, direction)),
                    q_critical,
                    branch,
                    check_ranges=False,
                )
                kept = bool(side.ok and abs(side.q[3] - q_critical[3]) < 0.5 * math.pi)
                if kept and mod.continuous:
                    # where the wrist passes closest, joint 4 has made about half of its swing:
                    # the whole swing must end inside joint 4's range (on a line through p̄
                    # the nominal's joint 4 there tells neither way round apart)
                    end = q_nom[3] + 2.0 * (side.q[3] - q_nom[3])
                    kept = bool(model.lower[3] <= end <= model.upper[3])
                same_side[direction] = kept
            return same_side[direction]

        chosen = None
        for level in range(mod.levels):
            worst = bends.worst[level]
            picked = direction = -1
            for direction in np.argsort(-worst, kind="stable").tolist():
                if worst[direction] <= base:
                    break
                if keeps_side(direction):
                    picked = direction
                    chosen = bends.candidate(level, direction)
                    break
            if picked < 0:  # none kept here: the last level's stands if its test passes
                if not mod.continuous and chosen is not None and worst[direction] >= target:
                    break
                continue
            if worst[picked] >= target:
                short = float(bends.worst[level - 1, picked]) if level else base
                if mod.continuous and worst[picked] > short:
                    # the magnitude where the worst |q5| reaches the target, linear between
                    # the level below (or none) and this one, in this direction
                    share = max(target - short, 0.0) / (worst[picked] - short)
                    chosen = bends.candidate(level - 1 + share, picked)
                break
        if hybrid.enabled and chosen is not None:
            # within the budget, less a reserve: the NFS may overshoot a Φ̂ that turns a little
            largest = float(np.abs(chosen).max())
            if largest > BUDGET_SHARE * hybrid.max_deviation:
                chosen = chosen * (BUDGET_SHARE * hybrid.max_deviation / largest)
        return chosen

    def _need(
        self,
        ref: CartesianReference,
        later: Sequence[CartesianReference],
        nominal: np.ndarray,
        speeds: Sequence[float],
        s_now: float,
    ) -> float:
        """The |q5| [rad] the look-ahead keeps over the horizon (``ModifierParams.need``).

        Joint 4's acceleration near the singular point grows like (w / sin|q5|)²: keep
        |q5| >= q5_margin w / sqrt(q̈_max) (docs/sas.md, "SAS modes"), w the horizon's top
        speed ‖v_T‖ or the fastest rate of the nominal |q5| over it (the forearm axis's sweep).
        """
        mod = self.params.modifier
        if mod.need == "sweep":
            ticks = np.array([s_now] + [r.tick for r in later], dtype=float)
            rates = np.abs(np.diff(nominal)) / (np.diff(ticks) * self.params.dt)
            return mod.q5_margin * float(rates.max()) / math.sqrt(self._qdd_min)
        return mod.q5_margin * max(speeds) / math.sqrt(self._qdd_min)

    def _modified_fault(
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
            fault = self._range_fault(modified.q, state.q_command, branch, ref.tick)
        return fault, modified.q, o_r_mod

    def _nominal_as_command(
        self, nominal: IkResult, p: np.ndarray, o_r_t: np.ndarray, q_near: np.ndarray, branch
    ) -> IkResult:
        """With Φ = 0 the command is the nominal solution, if it is in range and continuous."""
        if nominal.ok:
            q = nominal.q.tolist()
            in_range = all(lo <= qj <= hi for qj, lo, hi in zip(q, *self._ranges, strict=True))
            if in_range and self._jump(q, q_near.tolist()) is None:
                return nominal
        return self.ik(p, o_r_t, q_near, branch)

    def _jump(self, q: list[float], q_near: list[float]) -> int | None:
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
        j = self._jump(modified.q.tolist(), q_near.tolist())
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

    def _range_fault(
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

    def _brake(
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
        controller's checks, backward differences included, and (by :meth:`_range_fault`)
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
