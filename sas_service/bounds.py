"""Equivalent Bounds Evaluator (EBE): eqs. (15)-(22) and the LP (28)-(32) of the paper.

At the modified frame T̃ (configuration q̃ from the IK of ⁰_T R · R(Φ)), the joint bounds
(1)-(2) become bounds on the deviation's derivatives, with ``A := J̄_ω ⁰_TR T(Φ)``:

    q̇⁻ - J⁻¹v̄_T  <=  A Φ̇  <=  q̇⁺ - J⁻¹v̄_T                                       (17)-(19)
    q̈⁻ - b  <=  A Φ̈  <=  q̈⁺ - b,                                                 (22)
    b := J⁻¹(ā_T - J̇ q̇) + J̄_ω (ω_T × ⁰_TR T Φ̇ + ⁰_TR Ṫ Φ̇),  q̇ = J⁻¹ v̄_T̃.

The LP picks a box [Φ̇⁻, Φ̇⁺] × [Φ̈⁻, Φ̈⁺] (containing 0) whose every point satisfies them.
Its constraints (31)-(32) are the 8 vertices of each box; for joint j the binding vertex is
the one that takes, for each component i, the side matching the sign of A_ji, so the 8·2
vertex rows per joint reduce *exactly* to two rows with non-negative coefficients:

    Σ_i (A⁺_ji Φ̇⁺_i + A⁻_ji (-Φ̇⁻_i)) <= q̇⁺_j - (J⁻¹v̄_T)_j,
    Σ_i (A⁻_ji Φ̇⁺_i + A⁺_ji (-Φ̇⁻_i)) <= (J⁻¹v̄_T)_j - q̇⁻_j,    A⁺ = max(A, 0), A⁻ = max(-A, 0)

(and likewise for Φ̈). ``build_lp(..., vertex_form=True)`` builds the paper's 192 vertex rows
instead; the tests check that both have the same optimum.

Objective. The paper's (28) maximises the smallest *width* k(Φ̇⁺_i - Φ̇⁻_i), Φ̈⁺_i - Φ̈⁻_i; it
leaves the split of each width between its + and - side free, and a solver may return a box
with zero room on exactly the side the OM needs. The default objective maximises the smallest
of the twelve *half-widths* k Φ̇⁺_i, -k Φ̇⁻_i, Φ̈⁺_i, -Φ̈⁻_i. Either way every feasible point
satisfies (31)-(32), so (3)-(4) imply (1)-(2): the objective only chooses among safe boxes.

Infeasibility. If the nominal motion alone breaks a bound at q̃ (a right-hand side is
negative), no box satisfies (31)-(32). The EBE then reports ``RELAXED``: those right-hand sides
are raised to 0, so the returned box never lets the deviation push a violated joint further
the wrong way, and the other joints keep their guarantee.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from sas_base.joint_bounds import JointBounds
from sas_base.rotations import cross3, rpy_rate_matrix, rpy_rate_matrix_dot
from sas_service.errors import ParameterError
from sas_service.lp import LinearProgram, LpResult, LpStatus, solve

N_VARIABLES = 13  # λ, Φ̇⁺ (3), -Φ̇⁻ (3), Φ̈⁺ (3), -Φ̈⁻ (3)


class Objective(enum.Enum):
    """Objective of the LP."""

    HALF_WIDTHS = "half_widths"
    PAPER_WIDTHS = "paper_widths"


@dataclass(frozen=True)
class EquivalentBounds:
    """Bounds (3)-(4) on the deviation Φ.

    Φ̇ in [velocity_lower, velocity_upper] [rad/s], Φ̈ in [acceleration_lower,
    acceleration_upper] [rad/s²], each (3,).
    """

    velocity_lower: np.ndarray
    velocity_upper: np.ndarray
    acceleration_lower: np.ndarray
    acceleration_upper: np.ndarray

    @classmethod
    def zero(cls) -> EquivalentBounds:
        """No room at all (the deviation's derivatives must stay zero)."""
        z = np.zeros(3)
        return cls(z, z, z, z)

    @classmethod
    def from_solution(cls, x: np.ndarray) -> EquivalentBounds:
        """Bounds from the LP variables ``x`` (13,) of :func:`build_lp`."""
        x = np.maximum(x, 0.0)  # remove round-off below zero
        return cls(-x[4:7], x[1:4], -x[10:13], x[7:10])


@dataclass(frozen=True)
class BoundTerms:
    """The known terms of (17) and (22) at one cycle.

    Attributes:
        A: ``J̄_ω ⁰_TR T(Φ)``, (6, 3).
        qd_lower: Left side of (17), q̇⁻ - J⁻¹v̄_T [rad/s], (6,).
        qd_upper: Right side of (17) [rad/s], (6,).
        qdd_lower: Left side of (22), q̈⁻ - b [rad/s²], (6,).
        qdd_upper: Right side of (22) [rad/s²], (6,).
        qd: Joint velocity of the modified trajectory, J⁻¹ v̄_T̃ [rad/s], (6,).
        qdd_bias: ``b``: joint acceleration of the modified trajectory at Φ̈ = 0 [rad/s²], (6,).
    """

    A: np.ndarray
    qd_lower: np.ndarray
    qd_upper: np.ndarray
    qdd_lower: np.ndarray
    qdd_upper: np.ndarray
    qd: np.ndarray
    qdd_bias: np.ndarray

    @property
    def nominal_feasible(self) -> bool:
        """Whether Φ̇ = 0 and Φ̈ = 0 satisfy (17) and (22)."""
        return bool(
            np.all(self.qd_lower <= 0.0)
            and np.all(self.qd_upper >= 0.0)
            and np.all(self.qdd_lower <= 0.0)
            and np.all(self.qdd_upper >= 0.0)
        )


def joint_velocity_terms(
    jacobian_inverse: np.ndarray,
    oRtool: np.ndarray,
    velocity: np.ndarray,
    angular_velocity: np.ndarray,
    phi: np.ndarray,
    phi_dot: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A``, ``J⁻¹ v̄_T`` and ``q̇ = J⁻¹ v̄_T̃`` (eqs. 15-19) at the modified configuration.

    With Φ = 0 (T = I) or Φ̇ = 0 the corresponding products are skipped: the result is the same.
    """
    o_r_t = oRtool @ rpy_rate_matrix(phi) if phi.any() else oRtool
    a_matrix = jacobian_inverse[:, 3:] @ o_r_t
    qd_nominal = jacobian_inverse @ np.concatenate((velocity, angular_velocity))
    qd = qd_nominal + a_matrix @ phi_dot if phi_dot.any() else qd_nominal
    return a_matrix, qd_nominal, qd


def bound_terms(
    jacobian_inverse: np.ndarray,
    jacobian_dot_qd: np.ndarray,
    oRtool: np.ndarray,
    acceleration: np.ndarray,
    angular_velocity: np.ndarray,
    angular_acceleration: np.ndarray,
    phi: np.ndarray,
    phi_dot: np.ndarray,
    a_matrix: np.ndarray,
    qd_nominal: np.ndarray,
    qd: np.ndarray,
    joint_bounds: JointBounds,
    velocity_limits: tuple[np.ndarray, np.ndarray] | None = None,
) -> BoundTerms:
    """Terms of (17)-(22).

    ``oRtool`` and the velocities are the *nominal* frame T's; ``jacobian_dot_qd`` is J̇ q̇ at
    the modified configuration and velocity ``qd``. ``velocity_limits`` (lower, upper) [rad/s]
    replaces the velocity bounds of ``joint_bounds`` when given (e.g. tightened by
    :func:`range_velocity_limits`).
    """
    bias = jacobian_inverse @ (
        np.concatenate((acceleration, angular_acceleration)) - jacobian_dot_qd
    )
    if phi_dot.any():  # the terms in Φ̇ of (22); zero when Φ̇ = 0
        rel_velocity = oRtool @ (rpy_rate_matrix(phi) @ phi_dot)
        bias = bias + jacobian_inverse[:, 3:] @ (
            cross3(angular_velocity, rel_velocity)
            + oRtool @ (rpy_rate_matrix_dot(phi, phi_dot) @ phi_dot)
        )
    qd_lo, qd_hi = (
        (joint_bounds.qd_lower, joint_bounds.qd_upper)
        if velocity_limits is None
        else velocity_limits
    )
    return BoundTerms(
        A=a_matrix,
        qd_lower=qd_lo - qd_nominal,
        qd_upper=qd_hi - qd_nominal,
        qdd_lower=joint_bounds.qdd_lower - bias,
        qdd_upper=joint_bounds.qdd_upper - bias,
        qd=qd,
        qdd_bias=bias,
    )


def stopping_speed(distance: float, deceleration: float, dt: float) -> float:
    """Largest velocity [rad/s] from which a joint stops within ``distance`` [rad], sampled.

    In discrete time, as the controller sees commands: a velocity v held over the next sample,
    then v - a dt, v - 2a dt, ... down to zero (a = ``deceleration`` [rad/s²] > 0), covers
    dt Σ_i max(v - i a dt, 0) <= v²/2a + v dt/2 + a dt²/8. Requiring that upper bound to fit
    in ``distance`` gives

        v_stop = a dt (sqrt(1/4 + 2 (d - a dt²/8) / (a dt²)) - 1/2),

    exact at the sampling grid's breakpoints and conservative between them. With no distance
    left (d <= a dt²/8) it is min(d / dt, 0) - the joint must head back. Plain floats: it runs
    for every joint in every 2 ms cycle.
    """
    a_dt = deceleration * dt
    reach = distance - 0.125 * a_dt * dt
    if reach <= 0.0:
        return min(reach / dt, 0.0)
    return a_dt * (math.sqrt(0.25 + 2.0 * reach / (a_dt * dt)) - 0.5)


def range_velocity_limits(
    q: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    bounds: JointBounds,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity bounds (lower, upper) [rad/s] that keep every joint able to stop in its range.

    A joint at ``q`` [rad] moving toward its upper limit must brake with its lower
    acceleration bound, and toward its lower limit with its upper one; its velocity bound on
    that side is tightened to :func:`stopping_speed` of the distance left. Beyond the
    paper, which has no joint ranges.
    """
    lower, upper = [], []
    for qj, lo, hi, v_lo, v_hi, a_lo, a_hi in zip(
        q.tolist(),
        q_lower.tolist(),
        q_upper.tolist(),
        bounds.qd_lower.tolist(),
        bounds.qd_upper.tolist(),
        bounds.qdd_lower.tolist(),
        bounds.qdd_upper.tolist(),
        strict=True,
    ):
        upper.append(min(v_hi, stopping_speed(hi - qj, -a_lo, dt)))
        lower.append(max(v_lo, -stopping_speed(qj - lo, a_hi, dt)))
    return np.array(lower), np.array(upper)


def build_lp(
    terms: BoundTerms,
    k: float = 10.0,
    objective: Objective = Objective.HALF_WIDTHS,
    vertex_form: bool = False,
) -> LinearProgram:
    """The LP (28)-(32) in the form ``max cᵀx, G x <= h, x >= 0`` (see module docstring).

    Variables: ``x = [λ, Φ̇⁺, -Φ̇⁻, Φ̈⁺, -Φ̈⁻]``.
    """
    if not k > 0:
        raise ParameterError(f"bounds_evaluator.k: must be > 0, got {k}")
    template = _objective_rows(objective, float(k))
    n_obj = template.shape[0] - 24  # the template ends with 24 zero rows for the bounds
    rhs = (terms.qd_upper, -terms.qd_lower, terms.qdd_upper, -terms.qdd_lower)
    if vertex_form:
        blocks, rhs_rows = _vertex_rows(terms.A, list(rhs))
        G = np.vstack([template[:n_obj], blocks])
        h = np.concatenate([np.zeros(n_obj), rhs_rows])
        return LinearProgram(c=_OBJECTIVE_C, G=G, h=h)
    a_pos = np.maximum(terms.A, 0.0)
    a_neg = a_pos - terms.A
    # rows "max over the box <= upper" use [A⁺ A⁻], rows "-min <= -lower" use [A⁻ A⁺]
    split = np.concatenate(
        (np.concatenate((a_pos, a_neg), axis=1), np.concatenate((a_neg, a_pos), axis=1))
    )
    G = template.copy()
    G[n_obj : n_obj + 12, 1:7] = split
    G[n_obj + 12 :, 7:13] = split
    h = np.concatenate((_ZEROS[n_obj], *rhs))
    return LinearProgram(c=_OBJECTIVE_C, G=G, h=h)


_OBJECTIVE_C = np.zeros(N_VARIABLES)
_OBJECTIVE_C[0] = 1.0
_OBJECTIVE_C.setflags(write=False)
_ZEROS = {6: np.zeros(6), 12: np.zeros(12)}
_TEMPLATES: dict[tuple[Objective, float], np.ndarray] = {}


def _objective_rows(objective: Objective, k: float) -> np.ndarray:
    """Rows (28) followed by 24 zero rows for the bounds: the constant part of G (cached)."""
    key = (objective, k)
    if key not in _TEMPLATES:
        if objective is Objective.HALF_WIDTHS:
            rows = np.zeros((12, N_VARIABLES))
            rows[:, 0] = 1.0
            rows[0:6, 1:7] = -k * np.eye(6)
            rows[6:12, 7:13] = -np.eye(6)
        else:
            rows = np.zeros((6, N_VARIABLES))
            rows[:, 0] = 1.0
            for i in range(3):
                rows[i, 1 + i] = rows[i, 4 + i] = -k
                rows[3 + i, 7 + i] = rows[3 + i, 10 + i] = -1.0
        template = np.vstack([rows, np.zeros((24, N_VARIABLES))])
        template.setflags(write=False)
        _TEMPLATES[key] = template
    return _TEMPLATES[key]


def _vertex_rows(a_matrix: np.ndarray, rhs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The paper's (31)-(32): one row per vertex, joint and side (192 rows)."""
    rows, values = [], []
    for level, offset in ((0, 1), (2, 7)):  # velocities use x[1:7], accelerations x[7:13]
        for vertex in range(8):
            upper_side = [(vertex >> (2 - i)) & 1 for i in range(3)]
            for sign, bound in ((1.0, rhs[level]), (-1.0, rhs[level + 1])):
                for j in range(6):
                    row = np.zeros(N_VARIABLES)
                    for i in range(3):
                        if upper_side[i]:
                            row[offset + i] = sign * a_matrix[j, i]
                        else:
                            row[offset + 3 + i] = -sign * a_matrix[j, i]
                    rows.append(row)
                    values.append(bound[j])
    return np.array(rows), np.array(values)


class EbeStatus(enum.Enum):
    """Outcome of :func:`evaluate_bounds`."""

    OK = "ok"
    RELAXED = "relaxed"  # nominal motion alone breaks a bound: alarm, safest box returned
    FAILED = "failed"  # the LP solver failed: zero box returned, alarm


@dataclass(frozen=True)
class EbeResult:
    """Output of :func:`evaluate_bounds`.

    Attributes:
        status: Outcome.
        bounds: Equivalent bounds (3)-(4).
        lp: The LP solver's result.
    """

    status: EbeStatus
    bounds: EquivalentBounds
    lp: LpResult


def evaluate_bounds(
    terms: BoundTerms,
    k: float,
    objective: Objective,
    basis: np.ndarray | None,
) -> EbeResult:
    """Solve the LP for ``terms``, warm-started from ``basis``; never raises."""
    lp = build_lp(terms, k, objective)
    relax = bool(lp.h.min() < 0.0)
    if relax:  # raise the negative right-hand sides to 0 (module docstring)
        lp = LinearProgram(lp.c, lp.G, np.maximum(lp.h, 0.0))
    result = solve(lp, basis)
    if result.status is not LpStatus.OPTIMAL:
        return EbeResult(EbeStatus.FAILED, EquivalentBounds.zero(), result)
    status = EbeStatus.RELAXED if relax else EbeStatus.OK
    return EbeResult(status, EquivalentBounds.from_solution(result.x), result)
