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
from typing import NamedTuple

import numpy as np
from numba import njit

from sas_base.joint_bounds import JointBounds
from sas_service.core.errors import ParameterError
from sas_service.core.linalg import (
    F1,
    F2,
    F8,
    I1,
    I8,
    cross,
    kernel,
    matmul,
    matvec,
    rate_matrix,
    rate_matrix_dot,
)
from sas_service.core.lp import (
    CASE_OPTIMAL,
    LP_OPTIMAL,
    MAX_ITERATIONS,
    NO_BASIS,
    LinearProgram,
    LpResult,
    LpStatus,
    lp_result,
    solve_dual,
)

N_VARIABLES = 13  # λ, Φ̇⁺ (3), -Φ̇⁻ (3), Φ̈⁺ (3), -Φ̈⁻ (3)
UNIT_WEIGHTS = np.ones(3)  # the plain half-widths: equal room for α, β, γ
UNIT_WEIGHTS.setflags(write=False)


class Objective(enum.Enum):
    """Objective of the LP."""

    HALF_WIDTHS = "half_widths"
    PAPER_WIDTHS = "paper_widths"
    DIRECTED = "directed"  # half-widths weighted towards where the OM moves (room_weights)


ROOM_FLOOR = 0.02  # the least weight a component keeps in the directed objective
ROOM_HORIZON = 0.1  # [s]: how far ahead Φ̇ counts as a displacement in the weights


def room_weights(
    phi_hat: np.ndarray,
    phi: np.ndarray,
    phi_dot: np.ndarray,
    floor: float = ROOM_FLOOR,
    horizon: float = ROOM_HORIZON,
) -> np.ndarray:
    """Weights (3,) in [floor, 1] of the directed objective: room where the OM moves.

    Component i's share of the displacement still to go, |Φ̂_i - Φ_i| + ``horizon`` |Φ̇_i|
    (where the OM sends it, and the motion it must brake), relative to the largest; none
    below ``floor``, so a held component can still be braked. With nothing to move, all 1 (the
    plain half-widths). Any weights give a box that satisfies (31)-(32): they only choose
    among the safe boxes (docs/sas.md, "EBE objective").
    """
    u0 = abs(phi_hat[0] - phi[0]) + horizon * abs(phi_dot[0])
    u1 = abs(phi_hat[1] - phi[1]) + horizon * abs(phi_dot[1])
    u2 = abs(phi_hat[2] - phi[2]) + horizon * abs(phi_dot[2])
    top = max(u0, u1, u2)
    if not top > 1e-12:
        return UNIT_WEIGHTS
    return np.array([max(u0 / top, floor), max(u1 / top, floor), max(u2 / top, floor)])


class EquivalentBounds(NamedTuple):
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
        """No room at all (the deviation's derivatives must stay zero); one shared, read-only."""
        return _NO_ROOM

    @classmethod
    def from_solution(cls, x: np.ndarray) -> EquivalentBounds:
        """Bounds from the LP variables ``x`` (13,) of :func:`build_lp`."""
        x = np.maximum(x, 0.0)  # remove round-off below zero
        return cls(-x[4:7], x[1:4], -x[10:13], x[7:10])


def _no_room() -> EquivalentBounds:
    z = np.zeros(3)
    z.flags.writeable = False
    return EquivalentBounds(z, z, z, z)


_NO_ROOM = _no_room()


class BoundTerms(NamedTuple):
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
    """``A``, ``J⁻¹ v̄_T`` and ``q̇ = J⁻¹ v̄_T̃`` (eqs. 15-19) at the modified configuration."""
    return _velocity_terms(jacobian_inverse, oRtool, velocity, angular_velocity, phi, phi_dot)


@kernel(F2, F2, F1, F1, F1, F1)
def _velocity_terms(j_inv, o_r_t, velocity, angular_velocity, phi, phi_dot):  # pragma: no cover
    a_matrix = matmul(np.ascontiguousarray(j_inv[:, 3:]), matmul(o_r_t, rate_matrix(phi)))
    twist = np.concatenate((velocity, angular_velocity))
    qd_nominal = matvec(j_inv, twist)
    return a_matrix, qd_nominal, qd_nominal + matvec(a_matrix, phi_dot)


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
    qd_lo, qd_hi = (
        (joint_bounds.qd_lower, joint_bounds.qd_upper)
        if velocity_limits is None
        else velocity_limits
    )
    bias, qd_lower, qd_upper, qdd_lower, qdd_upper = _bound_terms(
        jacobian_inverse,
        jacobian_dot_qd,
        oRtool,
        acceleration,
        angular_velocity,
        angular_acceleration,
        phi,
        phi_dot,
        qd_nominal,
        qd_lo,
        qd_hi,
        joint_bounds.qdd_lower,
        joint_bounds.qdd_upper,
    )
    return BoundTerms(a_matrix, qd_lower, qd_upper, qdd_lower, qdd_upper, qd, bias)


@kernel(F2, F1, F2, F1, F1, F1, F1, F1, F1, F1, F1, F1, F1)
def _bound_terms(
    j_inv,
    j_dot_qd,
    o_r_t,
    acceleration,
    angular_velocity,
    angular_acceleration,
    phi,
    phi_dot,
    qd_nominal,
    qd_lo,
    qd_hi,
    qdd_lo,
    qdd_hi,
):  # pragma: no cover - compiled
    bias = matvec(j_inv, np.concatenate((acceleration, angular_acceleration)) - j_dot_qd)
    if np.any(phi_dot != 0.0):  # the terms in Φ̇ of (22); zero when Φ̇ = 0
        rel_velocity = matvec(o_r_t, matvec(rate_matrix(phi), phi_dot))
        extra = cross(angular_velocity, rel_velocity) + matvec(
            o_r_t, matvec(rate_matrix_dot(phi, phi_dot), phi_dot)
        )
        bias = bias + matvec(np.ascontiguousarray(j_inv[:, 3:]), extra)
    return bias, qd_lo - qd_nominal, qd_hi - qd_nominal, qdd_lo - bias, qdd_hi - bias


@njit(cache=True, nogil=True)
def stopping_speed(distance: float, deceleration: float, dt: float) -> float:
    """Largest velocity [rad/s] from which a joint stops within ``distance`` [rad], sampled.

    In discrete time, as the controller sees commands: a velocity v held over the next sample,
    then v - a dt, v - 2a dt, ... down to zero (a = ``deceleration`` [rad/s²] > 0), covers
    dt Σ_i max(v - i a dt, 0) <= v²/2a + v dt/2 + a dt²/8. Requiring that upper bound to fit
    in ``distance`` gives

        v_stop = a dt (sqrt(1/4 + 2 (d - a dt²/8) / (a dt²)) - 1/2),

    exact at the sampling grid's breakpoints and conservative between them. With no distance
    left (d <= a dt²/8) it is min(d / dt, 0) - the joint must head back. Compiled: it runs for
    every joint in every 2 ms cycle.
    """
    a_dt = deceleration * dt
    reach = distance - 0.125 * a_dt * dt
    if reach <= 0.0:
        return min(reach / dt, 0.0)
    return a_dt * (math.sqrt(0.25 + 2.0 * reach / (a_dt * dt)) - 0.5)


@kernel(F1, F1, F1, F1, F1, F1, F8)
def first_unstoppable(
    q: np.ndarray,
    q_prev: np.ndarray,
    q_lower: np.ndarray,
    q_upper: np.ndarray,
    brake_up: np.ndarray,
    brake_down: np.ndarray,
    dt: float,
) -> tuple[int, bool]:  # pragma: no cover - compiled
    """The first joint (0-based, or -1) that could not stop in its range after moving to ``q``.

    Returns:
        (joint, upper): ``upper`` tells which limit the joint would pass.

    With v = (q - q_prev)/dt, a joint moving up brakes from ``q_prev`` with ``brake_up``
    [rad/s²] > 0 (down with ``brake_down``); it fails if v exceeds :func:`stopping_speed` of
    the distance left to the limit it heads for.
    """
    for j in range(q.shape[0]):
        v = (q[j] - q_prev[j]) / dt
        if v > stopping_speed(q_upper[j] - q_prev[j], brake_up[j], dt):
            return j, True
        if v < -stopping_speed(q_prev[j] - q_lower[j], brake_down[j], dt):
            return j, False
    return -1, False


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
    return _range_velocity_limits(
        q,
        q_lower,
        q_upper,
        bounds.qd_lower,
        bounds.qd_upper,
        bounds.qdd_lower,
        bounds.qdd_upper,
        float(dt),
    )


@kernel(F1, F1, F1, F1, F1, F1, F1, F8)
def _range_velocity_limits(q, q_lower, q_upper, v_lo, v_hi, a_lo, a_hi, dt):  # pragma: no cover
    n = q.shape[0]
    lower, upper = np.empty(n), np.empty(n)
    for j in range(n):
        upper[j] = min(v_hi[j], stopping_speed(q_upper[j] - q[j], -a_lo[j], dt))
        lower[j] = max(v_lo[j], -stopping_speed(q[j] - q_lower[j], a_hi[j], dt))
    return lower, upper


def build_lp(
    terms: BoundTerms,
    k: float = 10.0,
    objective: Objective = Objective.HALF_WIDTHS,
    vertex_form: bool = False,
    weights: np.ndarray | None = None,
) -> LinearProgram:
    """The LP (28)-(32) in the form ``max cᵀx, G x <= h, x >= 0`` (see module docstring).

    Variables: ``x = [λ, Φ̇⁺, -Φ̇⁻, Φ̈⁺, -Φ̈⁻]``. ``weights`` (3,): λ w_i <= the room of
    component i (as :func:`evaluate_bounds`).
    """
    if not k > 0:
        raise ParameterError(f"bounds_evaluator.k: must be > 0, got {k}")
    template = objective_rows(objective, float(k)).copy()
    n_obj = template.shape[0] - 24  # the template ends with 24 zero rows for the bounds
    if weights is not None:
        template[:n_obj, 0] = np.tile(np.asarray(weights, dtype=float), n_obj // 3)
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


def objective_rows(objective: Objective, k: float) -> np.ndarray:
    """Rows (28) followed by 24 zero rows for the bounds: the constant part of G (cached)."""
    key = (objective, k)
    if key not in _TEMPLATES:
        if objective in (Objective.HALF_WIDTHS, Objective.DIRECTED):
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


class EbeResult(NamedTuple):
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
    weights: np.ndarray | None = None,
) -> EbeResult:
    """Solve the LP for ``terms``, warm-started from ``basis``; never raises.

    The same LP as :func:`build_lp` and :func:`sas_service.core.lp.solve`, built and solved in one
    compiled call (:func:`_evaluate`): this runs every 2 ms. ``weights`` (3,), each in
    (0, 1], scale the room the objective asks of α, β, γ (:func:`room_weights`); None: all 1,
    the paper's equal room.
    """
    template = objective_rows(objective, float(k))
    start = NO_BASIS if basis is None else basis
    status, x, out_basis, case, iterations, relax = _evaluate(
        terms.A,
        terms.qd_lower,
        terms.qd_upper,
        terms.qdd_lower,
        terms.qdd_upper,
        template,
        template.shape[0] - 24,
        UNIT_WEIGHTS if weights is None else weights,
        start,
        MAX_ITERATIONS,
    )
    return ebe_result(basis, status, x, out_basis, case, iterations, relax)


def next_basis(
    basis: np.ndarray | None, status: int, out_basis: np.ndarray, case: int
) -> np.ndarray | None:
    """The basis the next solve starts from, after a compiled LP's (status, basis, case).

    The previous ``basis`` unless the solve found an optimum from another one (or from none);
    a new basis is made read-only.
    """
    if status != LP_OPTIMAL or (case == CASE_OPTIMAL and basis is not None):
        return basis  # unchanged: keep the previous read-only array
    out_basis.flags.writeable = False
    return out_basis


def ebe_result(
    basis: np.ndarray | None,
    status: int,
    x: np.ndarray,
    out_basis: np.ndarray,
    case: int,
    iterations: int,
    relax: bool,
    box: np.ndarray | None = None,
) -> EbeResult:
    """The :class:`EbeResult` of the compiled LP's outputs, warm-started from ``basis``.

    ``box`` (4, 3): the bounds Φ̇⁻, Φ̇⁺, Φ̈⁻, Φ̈⁺ already taken from ``x`` (by the cycle's kernel).
    """
    # the EBE's objective is c = e₀: cᵀx = λ = x[0]
    result = lp_result(
        status, x, next_basis(basis, status, out_basis, case), case, iterations, float(x[0])
    )
    if result.status is not LpStatus.OPTIMAL:
        return EbeResult(EbeStatus.FAILED, EquivalentBounds.zero(), result)
    bounds = EquivalentBounds(*box) if box is not None else EquivalentBounds.from_solution(x)
    return EbeResult(EbeStatus.RELAXED if relax else EbeStatus.OK, bounds, result)


@kernel(F2, F1, F1, F1, F1, F2, I8, F1, I1, I8)
def _evaluate(
    a_matrix,
    qd_lower,
    qd_upper,
    qdd_lower,
    qdd_upper,
    template,
    n_obj,
    weights,
    basis,
    max_iterations,
):  # pragma: no cover - compiled
    """:func:`build_lp` (row form), the relaxation and ``lp.solve_dual``, in one call."""
    g = template.copy()
    for row in range(n_obj):  # λ w_i <= room of component i (rows cycle α, β, γ)
        g[row, 0] = weights[row % 3]
    h = np.zeros(template.shape[0])
    for j in range(6):
        h[n_obj + j] = qd_upper[j]
        h[n_obj + 6 + j] = -qd_lower[j]
        h[n_obj + 12 + j] = qdd_upper[j]
        h[n_obj + 18 + j] = -qdd_lower[j]
        for i in range(3):
            pos = max(a_matrix[j, i], 0.0)
            neg = pos - a_matrix[j, i]
            for offset, row in ((1, n_obj + j), (7, n_obj + 12 + j)):
                g[row, offset + i] = pos
                g[row, offset + 3 + i] = neg
                g[row + 6, offset + i] = neg
                g[row + 6, offset + 3 + i] = pos
    relax = h.min() < 0.0
    if relax:  # raise the negative right-hand sides to 0 (module docstring)
        h = np.maximum(h, 0.0)
    # C-ordered, writable arguments, as ``lp.solve`` passes them: one compiled simplex for both
    status, x, out_basis, case, iterations = solve_dual(
        _OBJECTIVE_C.copy(), g, h, basis.copy(), max_iterations
    )
    return status, x, out_basis, case, iterations, relax
