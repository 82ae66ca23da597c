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

import math
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

from sas_base.checks import CommandLimits, StopReason, check_command
from sas_base.kinematics import Branch, RobotModel
from sas_base.messages import CartesianReference, JointCommand
from sas_service.core.bounds import (
    UNIT_WEIGHTS,
    Objective,
    next_basis,
    objective_rows,
    room_weights,
)
from sas_service.core.chain import (
    COMMAND,
    FILTER,
    QD,
    ebe_kernel,
    pack_constants,
    velocity_kernel,
)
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
from sas_service.core.look_ahead_reference import BUDGET_SHARE
from sas_service.core.lp import LP_OPTIMAL, MAX_ITERATIONS, NO_BASIS
from sas_service.core.modifier import OrientationModifier
from sas_service.core.state import (  # noqa: F401  (re-exported: the cycle's public types)
    EbeOutcome,
    SasOutput,
    SasParams,
    SasState,
    SasStatus,
)
from sas_service.core.stops import _ZERO3, Stops, _nonzero, bound_stop, singular_stop

_WARMED: list[bool] = []  # non-empty once a cycle has warmed the kernels up in this process
# the stages' results are built from a tuple in one C call: a NamedTuple's generated __new__
# costs 0.43 µs against 0.17 µs (measured), and the cycle builds two
_new = tuple.__new__


class _Front(NamedTuple):
    """Steps 1-3 of one cycle: SD, OM and the IK of the modified pose."""

    q_nominal: np.ndarray  # IK of the nominal pose [rad], (6,)
    sd: bool  # the SD's alarm (eq. 5)
    phi_hat: np.ndarray  # the OM's Φ̂ [rad], (3,)
    q: np.ndarray | None  # q̃, the IK of the modified pose [rad] (None: a fault)
    oRtool: np.ndarray | None  # ⁰R_T̃, the modified tool orientation, (3, 3)
    fault: StopReason | None  # why the cycle stops here (None: it goes on)


class _Ebe(NamedTuple):
    """Steps 4-6 of one cycle: the EBE's LP, the NFS step and the joint command."""

    status: SasStatus  # OK, LP_RELAXED or LP_FAILED
    values: np.ndarray  # the command's q, q̇, q̈, (18,)
    passes: bool  # the compiled checks passed (the command needs no Python check)
    basis: np.ndarray | None  # the next cycle's warm-start basis
    next_filter: FilterState  # the NFS state (Φ, Φ̇) of the coming tick
    phi_ddot: np.ndarray  # Φ̈ [rad/s²], (3,)
    lp_ns: int  # [ns] the compiled EBE call (0: it did not run)
    ebe: EbeOutcome | None  # its results for telemetry (None: it did not run)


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
        stops: Its faults, named, and the controlled stop (:class:`Stops`).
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
        self.stops = Stops(model, self.ik, params)
        jb = params.joint_bounds
        qdd_min = float(min(np.min(-jb.qdd_lower), np.min(jb.qdd_upper)))  # [rad/s²]
        front = self.stops.front_constants
        assert front.shape == (N_FRONT,)
        front.setflags(write=False)
        self._front_consts = front  # continuity steps, braking up and down (front_kernel)
        self._one_tick = np.zeros(1)  # the ticks of a one-row horizon (unused by the kernel)
        self._chain_consts = pack_constants(
            model.lower, model.upper, params.ebe_bounds, self.limits
        )
        self._template = objective_rows(params.objective, float(params.k))
        hybrid = params.time_scaling
        self._look_ahead = LookAhead(
            model,
            params.detector,
            params.modifier,
            qdd_min,
            params.dt,
            BUDGET_SHARE * hybrid.max_deviation if hybrid.enabled else None,
        )
        if not _WARMED:
            warm_up(self)

    def step(
        self,
        state: SasState,
        ref: CartesianReference,
        preview: Sequence[CartesianReference] = (),
        s_tick: float | None = None,
        horizon: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[SasOutput, SasState]:
        """Run one cycle for the reference of tick ``ref.tick``: the paper's pipeline.

        ``preview``, later references of the same path, lets the SD and the OM act on the
        whole horizon (the look-ahead, compiled in :mod:`sas_service.core.look_ahead`;
        :mod:`sas_service.core.look_ahead_reference` is the same search in Python): the
        deviation starts earlier and is chosen to keep |q5| up until the tool is past the
        singular point, not only now. ``s_tick`` is where ``ref`` is on the path's own time
        line [ticks] when the hybrid plays it slower (default: ``ref.tick``); the preview's
        ticks count on that line. ``horizon``, instead of ``preview``: the same already packed,
        (rows (m, 24): ``ref``'s values then the later references', their path ticks (m,), all
        after ``s_tick``) as :meth:`sas_service.core.time_scaling.Playback.tick` keeps them.
        """
        if state.halt is not None:  # a controlled stop under way: brake on
            return self.stops.brake(state, ref, None, state.halt)
        branch = state.branch or self.model.branch_of(state.q_command)
        ref_values = ref.values()
        s_now = float(ref.tick) if s_tick is None else s_tick
        rows, ticks = self._horizon(ref, ref_values, preview, s_now, horizon)
        # 1-3. SD (eq. 5), OM (eqs. 6-10, the look-ahead) and the IK of ⁰R_T R(Φ_k)
        front = self._detect_and_modify(state, ref, rows, ticks, s_now, branch)
        if front.fault is not None:
            return self._stop(state, ref, front, front.fault, branch)
        # OS, eqs. (11)-(12) and (15): ω_T̃ and q̇ = J⁻¹ v̄_T̃ at (Φ_k, Φ̇_k)
        o_r_t, filt = ref.oRtool, state.filter
        ok, chain = velocity_kernel(
            self.model.jacobian(front.q), o_r_t, ref_values, filt.position, filt.velocity
        )
        if not ok:  # no joint velocity gives the tool's: stop before any command uses it
            return self._stop(state, ref, front, singular_stop(ref.tick, front.q), branch)
        j_dot_qd = self.model.jacobian_dot_qd(front.q, chain[QD])
        # 4-6. EBE (eqs. 17-22) and its LP (28-32), NFS (Φ̈_k), OS (13)-(14) and q̈ (20)
        ebe = self._bound_and_filter(state, front, chain, j_dot_qd, o_r_t, ref_values)
        # the controller's own checks, before the command leaves
        fault = self._checked(state, ref, front.q, chain[QD], ebe)
        if fault is not None:
            return self._stop(state, ref, front, fault, branch)
        return self._output(state, ref, front, ebe, branch)

    def _horizon(
        self,
        ref: CartesianReference,
        ref_values: np.ndarray,
        preview: Sequence[CartesianReference],
        s_now: float,
        horizon: tuple[np.ndarray, np.ndarray] | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The poses the SD and the OM look at: (rows (m, 24), their path ticks (m,))."""
        if self.enabled and horizon is not None:
            return horizon
        if self.enabled and preview:
            later = [r for r in preview if r.tick > s_now]
            if later:
                rows = np.concatenate([ref_values, *[r.values() for r in later]])
                ticks = np.array([s_now, *[r.tick for r in later]], dtype=float)
                return rows.reshape(len(later) + 1, 24), ticks
        return ref_values.reshape(1, 24), self._one_tick  # the reference alone

    def _detect_and_modify(
        self,
        state: SasState,
        ref: CartesianReference,
        rows: np.ndarray,
        ticks: np.ndarray,
        s_now: float,
        branch: Branch,
    ) -> _Front:
        """Steps 1-3 in one compiled call: nominal IK, SD, OM (Φ̂), IK of the modified pose.

        On a fault flagged by the kernel the same IK and tests run in Python to name it
        (:meth:`Stops.modified_fault`); the fault is None if that path finds none.
        """
        filt = state.filter
        phi = filt.position
        look = self._look_ahead
        code, front = front_kernel(
            rows,
            ticks,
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
        fault = None
        if code & FAULT:
            fault, q, o_r_mod = self.stops.modified_fault(state, ref, branch)
        else:
            q = front[Q]
            o_r_mod = front[R_MOD].reshape(3, 3) if _nonzero(phi) else ref.oRtool
        return _new(_Front, (q_nom, bool(sd), phi_hat, q, o_r_mod, fault))

    def _bound_and_filter(
        self,
        state: SasState,
        front: _Front,
        chain: np.ndarray,
        j_dot_qd: np.ndarray,
        o_r_t: np.ndarray,
        ref_values: np.ndarray,
    ) -> _Ebe:
        """Steps 4-6 in one compiled call: EBE terms, the LP, the NFS step, OS, q̈.

        Switched off with a deviation still applied, the chain keeps running with Φ̂ = 0, so
        that the NFS brings Φ back to 0 within the bounds instead of jumping; with the SAS off
        and Φ = 0 (inactive) it gives the plain IK's command and no LP runs.
        """
        phi, phi_dot = state.filter.position, state.filter.velocity
        active = self.enabled or _nonzero(phi) or _nonzero(phi_dot)
        params = self.params
        weights = UNIT_WEIGHTS
        if active and params.objective is Objective.DIRECTED:
            weights = room_weights(front.phi_hat, phi, phi_dot)
        start = time.perf_counter_ns()
        result = ebe_kernel(
            chain,
            j_dot_qd,
            o_r_t,
            ref_values,
            phi,
            phi_dot,
            front.phi_hat,
            front.q,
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
        if not active:  # Φ, Φ̇ and Φ̈ are all zero
            rest = FilterState.at_rest()
            inactive = (SasStatus.OK, values, False, state.basis, rest, rest.acceleration, 0, None)
            return _new(_Ebe, inactive)
        lp_ns = time.perf_counter_ns() - start
        self._yield()
        status = SasStatus.OK
        if lp_code != LP_OPTIMAL:
            status = SasStatus.LP_FAILED  # the basis stays the previous one
        elif relaxed:
            status = SasStatus.LP_RELAXED
        basis = next_basis(state.basis, lp_code, new_basis, case)
        nfs = packed[FILTER]
        phi_ddot = nfs[6:9]
        next_filter = FilterState(nfs[0:3], nfs[3:6], phi_ddot)
        outcome = EbeOutcome(state.basis, result, chain)
        return _new(_Ebe, (status, values, passes, basis, next_filter, phi_ddot, lp_ns, outcome))

    def _checked(
        self, state: SasState, ref: CartesianReference, q: np.ndarray, qd: np.ndarray, ebe: _Ebe
    ) -> StopReason | None:
        """The controller's checks of the command, where the compiled ones did not pass it."""
        if ebe.ebe is None or ebe.passes:  # inactive (plain IK), or passed in the kernel
            return None
        before, qdd = state.q_before, ebe.values[12:18]
        reason = check_command(self.limits, ref.tick, q, qd, qdd, state.q_command, before)
        return None if reason is None else bound_stop(ref.tick, reason)

    def _output(
        self, state: SasState, ref: CartesianReference, front: _Front, ebe: _Ebe, branch: Branch
    ) -> tuple[SasOutput, SasState]:
        """The command and its telemetry, and the state the next cycle starts from."""
        values = ebe.values
        if ebe.ebe is not None and ebe.passes:  # the checks passed: 18 finite values
            command = JointCommand.from_checked_values(ref.tick, ref.t, values)
        else:
            command = JointCommand.from_values(ref.tick, ref.t, values)
        filt = state.filter
        output = SasOutput(
            status=ebe.status,
            command=command,
            sd_alarm=front.sd,
            q5_nominal=float(front.q_nominal[4]),
            phi_hat=front.phi_hat,
            phi=filt.position,
            phi_dot=filt.velocity,
            phi_ddot=ebe.phi_ddot,
            oRtool=front.oRtool,
            lp_ns=ebe.lp_ns,
            ebe=ebe.ebe,
        )
        held = front.phi_hat if front.phi_hat is not _ZERO3 else None
        return output, SasState(
            ebe.next_filter,
            front.q_nominal,
            front.q,
            ebe.basis,
            False,
            state.q_command,
            branch,
            phi_hat=held,
        )

    def _stop(
        self,
        state: SasState,
        ref: CartesianReference,
        front: _Front,
        fault: StopReason,
        branch: Branch,
    ) -> tuple[SasOutput, SasState]:
        """Start the controlled stop for ``fault``, found in this cycle."""
        return self.stops.brake(state, ref, front.phi_hat, fault, front.q_nominal, front.sd, branch)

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
        return self.stops.brake(state, ref, None, state.halt or fault)


def warm_up(cycle: SasCycle) -> None:
    """Compile (or load from numba's disk cache) every kernel the cycle calls, now.

    Then runs a few cycles, SAS on and off, on a still reference at a pose clear of the
    singularity and of the joint ranges (first calls are slow). The constructor calls it
    once per process; it takes about a second from the cache, and about a minute the first
    time after an install or a change to a kernel's source.
    """
    compile_kernels()
    model = cycle.model
    q = 0.5 * (model.lower + model.upper)
    q[4] = 0.6  # [rad]: clear of the wrist singularity
    position, rotation = model.forward(q)
    zeros = [0.0] * 3
    values = (*position.tolist(), *zeros, *zeros, *rotation.ravel().tolist(), *zeros, *zeros)
    enabled = cycle.enabled
    try:
        for cycle.enabled in (True, False):
            state = SasState.initial(q)
            for tick in range(4):
                ref = CartesianReference.from_checked_values(tick, tick * cycle.params.dt, values)
                later = CartesianReference.from_checked_values(
                    tick + 1, (tick + 1) * cycle.params.dt, values
                )
                _, state = cycle.step(state, ref, (later,))
    finally:
        cycle.enabled = enabled
    _WARMED.append(True)
