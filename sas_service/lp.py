"""Warm-started simplex on the dual, for the small LPs of the equivalent-bounds evaluator.

The primal problem is ``max cᵀx  s.t.  G x <= h, x >= 0`` with few variables (13) and many
rows (30 to 200). As the paper does (Section V), the simplex runs on its dual

    D:  min hᵀy  s.t.  Gᵀy - t = c,  y >= 0, t >= 0,

whose basis is only n x n (n = number of primal variables). For a basis B of D:

- ``z_B = B⁻¹c`` are D's basic values (D is *primal feasible* when ``z_B >= 0``);
- ``π = B⁻ᵀ d_B`` are D's multipliers, which are the primal ``x``; D's reduced costs are
  ``h - Gπ`` and ``π``, so D is *dual feasible* exactly when ``x = π`` is feasible for the primal.

``solve`` starts from the previous cycle's optimal basis and reports which case occurred, the
statistics the paper gives as 99.56 / 0.40 / 0.04 %:

- ``OPTIMAL``: the old basis is still optimal (no pivot);
- ``PRIMAL_FEASIBLE``: D-primal feasible only, primal simplex on D from it;
- ``DUAL_FEASIBLE``: D-dual feasible only, dual simplex on D from it;
- ``TWO_PHASE``: neither (or no basis, as on the first cycle). Phase 1 recovers dual
  feasibility — the all-``t`` basis is D-dual feasible whenever ``h >= 0``, otherwise a textbook
  phase 1 with artificial variables finds a D-feasible basis — then phase 2 runs.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

TOLERANCE = 1e-9
REFACTOR_EVERY = 16


class LpStatus(enum.Enum):
    """Outcome of :func:`solve`."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"  # no x satisfies G x <= h, x >= 0
    UNBOUNDED = "unbounded"  # the objective grows without bound
    ITERATION_LIMIT = "iteration_limit"
    SINGULAR_BASIS = "singular_basis"


class WarmStartCase(enum.Enum):
    """How the solve started (see the module docstring)."""

    OPTIMAL = "optimal"
    PRIMAL_FEASIBLE = "primal_feasible"
    DUAL_FEASIBLE = "dual_feasible"
    TWO_PHASE = "two_phase"


@dataclass(frozen=True)
class LinearProgram:
    """``max cᵀx  s.t.  G x <= h,  x >= 0``.

    Attributes:
        c: Objective, (n,).
        G: Constraint matrix, (m, n).
        h: Right-hand side, (m,).
    """

    c: np.ndarray
    G: np.ndarray
    h: np.ndarray

    def __post_init__(self) -> None:
        m, n = self.G.shape
        if self.c.shape != (n,) or self.h.shape != (m,):
            raise ValueError(f"LinearProgram: c {self.c.shape}, G {self.G.shape}, h {self.h.shape}")


@dataclass(frozen=True)
class LpResult:
    """Result of :func:`solve`.

    Attributes:
        status: Outcome.
        x: Primal solution (n,) when OPTIMAL, else zeros.
        objective: ``cᵀx`` when OPTIMAL, else NaN.
        case: How the solve started.
        iterations: Simplex pivots made.
        basis: Optimal basis of D, (n,) read-only (column indices: ``j < m`` is ``y_j``,
            ``m + i`` is ``t_i``), to pass as ``basis`` to the next solve; None unless OPTIMAL.
    """

    status: LpStatus
    x: np.ndarray
    objective: float
    case: WarmStartCase
    iterations: int
    basis: np.ndarray | None


class _Dual:
    """Problem D in the form ``min dᵀz  s.t.  M z = c,  z >= 0`` (``Mt`` is Mᵀ = [G; -I])."""

    def __init__(self, lp: LinearProgram) -> None:
        self.m, self.n = lp.G.shape
        self.Mt = np.concatenate((lp.G, _neg_eye(self.n)))
        self.M = self.Mt.T
        self.d = np.concatenate((lp.h, np.zeros(self.n)))
        self.c = lp.c


_NEG_EYE: dict[int, np.ndarray] = {}


def _neg_eye(n: int) -> np.ndarray:
    if n not in _NEG_EYE:
        _NEG_EYE[n] = -np.eye(n)
    return _NEG_EYE[n]


def solve(
    lp: LinearProgram, basis: np.ndarray | None = None, max_iterations: int = 500
) -> LpResult:
    """Solve ``lp``, warm-started from ``basis`` (an earlier :attr:`LpResult.basis`)."""
    dual = _Dual(lp)
    n, m = dual.n, dual.m
    binv = None
    if basis is not None and basis.shape == (n,) and basis.max() < m + n:
        binv_t = _invert(dual.Mt[basis])  # (B⁻¹)ᵀ, from the rows of Mᵀ
        if binv_t is not None:
            binv = binv_t.T
    if binv is not None:
        z_b = dual.c @ binv_t
        pi = binv_t @ dual.d[basis]
        primal_ok = z_b.min() >= -TOLERANCE
        dual_ok = (dual.d - dual.Mt @ pi).min() >= -TOLERANCE
        if primal_ok and dual_ok:
            return _result(lp, pi, basis, WarmStartCase.OPTIMAL, 0)
        basis_list = basis.tolist()
        if primal_ok:
            status, basis_list, binv, its = _primal_simplex(
                dual.M, dual.d, dual.c, basis_list, binv, max_iterations
            )
            return _finish(lp, dual, status, basis_list, binv, WarmStartCase.PRIMAL_FEASIBLE, its)
        if dual_ok:
            status, basis_list, binv, its = _dual_simplex(
                dual.M, dual.d, dual.c, basis_list, binv, max_iterations
            )
            return _finish(lp, dual, status, basis_list, binv, WarmStartCase.DUAL_FEASIBLE, its)
    return _two_phase(lp, dual, max_iterations)


def _two_phase(lp: LinearProgram, dual: _Dual, max_iterations: int) -> LpResult:
    m, n = dual.m, dual.n
    slack = list(range(m, m + n))
    if np.all(lp.h >= -TOLERANCE):
        # phase 1 is immediate: the all-t basis (x = 0) is D-dual feasible
        status, basis, binv, its = _dual_simplex(
            dual.M, dual.d, dual.c, slack, -np.eye(n), max_iterations
        )
        return _finish(lp, dual, status, basis, binv, WarmStartCase.TWO_PHASE, its)
    # phase 1: artificials on the rows where t_i = -c_i would be negative
    rows = [i for i in range(n) if dual.c[i] > 0]
    art = np.zeros((n, len(rows)))
    for k, i in enumerate(rows):
        art[i, k] = 1.0
    m_ext = np.hstack([dual.M, art])
    cost1 = np.concatenate([np.zeros(m + n), np.ones(len(rows))])
    basis = [m + n + rows.index(i) if i in rows else m + i for i in range(n)]
    binv = _invert(m_ext[:, basis])
    status, basis, binv, its1 = _primal_simplex(m_ext, cost1, dual.c, basis, binv, max_iterations)
    if status is not LpStatus.OPTIMAL:
        return _failed(lp, status, its1)
    if cost1[basis] @ (binv @ dual.c) > 1e-7:
        # D infeasible: the primal is unbounded if feasible, else infeasible. Its feasibility
        # is D with c = 0, for which the all-t basis is D-feasible.
        feasible, _, _, its0 = _primal_simplex(
            dual.M, dual.d, np.zeros(n), slack, -np.eye(n), max_iterations
        )
        status = LpStatus.UNBOUNDED if feasible is LpStatus.OPTIMAL else LpStatus.INFEASIBLE
        return _failed(lp, status, its1 + its0)
    # drive remaining (zero-level) artificials out of the basis
    for pos, j in enumerate(list(basis)):
        if j >= m + n:
            row = binv[pos] @ dual.M
            row[[b for b in basis if b < m + n]] = 0.0
            k = int(np.argmax(np.abs(row)))
            if abs(row[k]) < TOLERANCE:
                return _failed(lp, LpStatus.SINGULAR_BASIS, its1)
            col = binv @ m_ext[:, k]
            binv = _pivot(binv, col, pos)
            basis[pos] = k
    status, basis, binv, its2 = _primal_simplex(
        dual.M, dual.d, dual.c, basis, binv, max_iterations - its1
    )
    return _finish(lp, dual, status, basis, binv, WarmStartCase.TWO_PHASE, its1 + its2)


def _membership(n_cols: int, basis: list[int]) -> np.ndarray:
    in_basis = np.zeros(n_cols, dtype=bool)
    in_basis[basis] = True
    return in_basis


def _enter(binv, in_basis, basis, col, leave, j):
    """Pivot column ``j`` into position ``leave`` of the basis; returns the new B⁻¹."""
    in_basis[basis[leave]] = False
    in_basis[j] = True
    basis[leave] = j
    return _pivot(binv, col, leave)


def _primal_simplex(M, d, c, basis, binv, max_iterations):
    """Primal simplex on ``min dᵀz, M z = c, z >= 0`` from a feasible basis."""
    in_basis = _membership(M.shape[1], basis)
    for it in range(max_iterations):
        if it and it % REFACTOR_EVERY == 0 and (binv := _invert(M[:, basis])) is None:
            return LpStatus.SINGULAR_BASIS, basis, None, it
        pi = binv.T @ d[basis]
        reduced = d - M.T @ pi
        reduced[in_basis] = 0.0
        bland = it > 50
        candidates = np.flatnonzero(reduced < -TOLERANCE)
        if candidates.size == 0:
            return LpStatus.OPTIMAL, basis, binv, it
        j = int(candidates[0]) if bland else int(candidates[np.argmin(reduced[candidates])])
        col = binv @ M[:, j]
        z_b = binv @ c
        positive = col > TOLERANCE
        if not positive.any():
            return LpStatus.INFEASIBLE, basis, binv, it  # D unbounded: primal infeasible
        ratios = np.full(col.shape, np.inf)
        ratios[positive] = np.maximum(z_b[positive], 0.0) / col[positive]
        best = ratios.min()
        ties = np.flatnonzero(ratios <= best + TOLERANCE)
        leave = int(ties[np.argmin(np.array(basis)[ties])]) if bland else int(ties[0])
        binv = _enter(binv, in_basis, basis, col, leave, j)
    return LpStatus.ITERATION_LIMIT, basis, binv, max_iterations


def _dual_simplex(M, d, c, basis, binv, max_iterations):
    """Dual simplex on ``min dᵀz, M z = c, z >= 0`` from a dual-feasible basis."""
    n_cols = M.shape[1]
    in_basis = _membership(n_cols, basis)
    for it in range(max_iterations):
        if it and it % REFACTOR_EVERY == 0 and (binv := _invert(M[:, basis])) is None:
            return LpStatus.SINGULAR_BASIS, basis, None, it
        z_b = binv @ c
        bland = it > 50
        negative = np.flatnonzero(z_b < -TOLERANCE)
        if negative.size == 0:
            return LpStatus.OPTIMAL, basis, binv, it
        if bland:
            leave = int(negative[np.argmin(np.array(basis)[negative])])
        else:
            leave = int(negative[np.argmin(z_b[negative])])
        row = binv[leave] @ M
        pi = binv.T @ d[basis]
        reduced = d - M.T @ pi
        eligible = (row < -TOLERANCE) & ~in_basis
        if not eligible.any():
            return LpStatus.UNBOUNDED, basis, binv, it  # D infeasible, primal feasible
        ratios = np.full(n_cols, np.inf)
        ratios[eligible] = np.maximum(reduced[eligible], 0.0) / -row[eligible]
        best = ratios.min()
        j = int(np.flatnonzero(ratios <= best + TOLERANCE)[0])
        binv = _enter(binv, in_basis, basis, binv @ M[:, j], leave, j)
    return LpStatus.ITERATION_LIMIT, basis, binv, max_iterations


def _pivot(binv: np.ndarray, col: np.ndarray, leave: int) -> np.ndarray:
    row = binv[leave] / col[leave]
    binv = binv - np.outer(col, row)
    binv[leave] = row
    return binv


def _invert(matrix: np.ndarray) -> np.ndarray | None:
    try:
        inverse = np.linalg.inv(matrix)
    except np.linalg.LinAlgError:
        return None
    if not np.abs(inverse).max() < 1e12:  # also catches NaN
        return None
    return inverse


def _finish(lp, dual, status, basis, binv, case, iterations) -> LpResult:
    if status is not LpStatus.OPTIMAL:
        return _failed(lp, status, iterations, case)
    basis_array = np.array(basis, dtype=np.intp)
    basis_array.flags.writeable = False
    return _result(lp, binv.T @ dual.d[basis_array], basis_array, case, iterations)


def _result(lp, x, basis, case, iterations) -> LpResult:
    return LpResult(
        status=LpStatus.OPTIMAL,
        x=x,
        objective=float(lp.c @ x),
        case=case,
        iterations=iterations,
        basis=basis,
    )


def _failed(lp, status, iterations, case=WarmStartCase.TWO_PHASE) -> LpResult:
    return LpResult(
        status=status,
        x=np.zeros(lp.c.shape[0]),
        objective=float("nan"),
        case=case,
        iterations=iterations,
        basis=None,
    )
