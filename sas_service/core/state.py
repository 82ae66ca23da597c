"""What the SAS cycle takes and gives: its parameters, the state it carries, its output.

:class:`SasParams` (Section VI of the paper by default), :class:`SasState` (passed from one
cycle to the next by the caller), :class:`SasOutput` (the command and its telemetry, with a
typed :class:`SasStatus`) and :class:`EbeOutcome` (the EBE's results, built when read).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from sas_base.alarm_sources import SAS_STOP_KINDS
from sas_base.checks import StopReason
from sas_base.kinematics import Branch
from sas_base.messages import JointCommand
from sas_service.core.bounds import (
    BoundTerms,
    EbeResult,
    EbeStatus,
    EquivalentBounds,
    JointBounds,
    Objective,
    ebe_result,
)
from sas_service.core.chain import ebe_parts, velocity_parts
from sas_service.core.detector import DetectorParams
from sas_service.core.errors import ParameterError
from sas_service.core.filters import FilterState
from sas_service.core.lp import LpStatus, WarmStartCase
from sas_service.core.modifier import ModifierParams
from sas_service.core.time_scaling import TimeScalingParams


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
