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

The simplex itself is compiled with numba (``solve_kernel`` and the kernels below it, plain loops
over the 13 x 13 basis); :func:`solve` is its typed wrapper.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from sas_service.core.linalg import invert, matvec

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


class LpResult(NamedTuple):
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


_STATUSES = (
    LpStatus.OPTIMAL,
    LpStatus.INFEASIBLE,
    LpStatus.UNBOUNDED,
    LpStatus.ITERATION_LIMIT,
    LpStatus.SINGULAR_BASIS,
)
_CASES = (
    WarmStartCase.OPTIMAL,
    WarmStartCase.PRIMAL_FEASIBLE,
    WarmStartCase.DUAL_FEASIBLE,
    WarmStartCase.TWO_PHASE,
)
_OPTIMAL, _INFEASIBLE, _UNBOUNDED, _ITERATION_LIMIT, _SINGULAR = range(5)
_CASE_OPTIMAL, _CASE_PRIMAL, _CASE_DUAL, _CASE_TWO_PHASE = range(4)
CASE_OPTIMAL = _CASE_OPTIMAL  # the kernel's code for WarmStartCase.OPTIMAL
LP_OPTIMAL = _OPTIMAL  # the kernel's code for LpStatus.OPTIMAL
MAX_ITERATIONS = 500
NO_BASIS = np.zeros(0, dtype=np.intp)
NO_BASIS.flags.writeable = False  # the EBE's "no basis yet" (a previous one is read-only)


def solve(
    lp: LinearProgram, basis: np.ndarray | None = None, max_iterations: int = MAX_ITERATIONS
) -> LpResult:
    """Solve ``lp``, warm-started from ``basis`` (an earlier :attr:`LpResult.basis`)."""
    # private C-ordered copies: the same argument types as the EBE's call inside
    # ``bounds._evaluate``, so that both share one compiled simplex
    start = np.zeros(0, dtype=np.intp) if basis is None else np.array(basis, dtype=np.intp)
    status, x, out_basis, case, iterations = solve_dual(
        np.array(lp.c, dtype=np.float64),
        np.array(lp.G, dtype=np.float64, order="C"),
        np.array(lp.h, dtype=np.float64),
        start,
        max_iterations,
    )
    if case == _CASE_OPTIMAL and basis is not None and not basis.flags.writeable:
        out_basis = basis  # unchanged: keep the caller's read-only array
    objective = float(lp.c @ x) if status == _OPTIMAL else math.nan
    return lp_result(status, x, out_basis, case, iterations, objective)


def lp_result(
    status: int, x: np.ndarray, basis: np.ndarray, case: int, iterations: int, objective: float
) -> LpResult:
    """The :class:`LpResult` of a kernel's (status, x, basis, case, iterations) and cᵀx."""
    if status != _OPTIMAL:
        return LpResult(
            _STATUSES[status], np.zeros(x.shape[0]), math.nan, _CASES[case], iterations, None
        )
    if basis.flags.writeable:
        basis.flags.writeable = False
    return LpResult(LpStatus.OPTIMAL, x, objective, _CASES[case], iterations, basis)


# ---------------------------------------------------------------- compiled kernels
# D is ``min dᵀz, M z = c, z >= 0`` with Mᵀ = [G; -I]: column j of M is row j of ``mt``.
# Every kernel below takes ``mt`` (rows = D's columns) and B⁻¹ for the basis ``basis``.


@njit(cache=True, nogil=True)
def _basis_inverse(mt, basis):  # pragma: no cover - compiled
    """(ok, B⁻¹) for B = M[:, basis] (B[i, k] = mt[basis[k], i])."""
    n = basis.shape[0]
    b = np.empty((n, n))
    for k in range(n):
        for i in range(n):
            b[i, k] = mt[basis[k], i]
    return invert(b)


@njit(cache=True, nogil=True)
def _multipliers(binv, d, basis):  # pragma: no cover - compiled
    """π = B⁻ᵀ d_B."""
    n = basis.shape[0]
    pi = np.zeros(n)
    for k in range(n):
        dk = d[basis[k]]
        if dk != 0.0:
            for i in range(n):
                pi[i] += binv[k, i] * dk
    return pi


@njit(cache=True, nogil=True)
def _reduced_costs(mt, d, pi):  # pragma: no cover - compiled
    """The reduced costs d - Mᵀ π."""
    return d - matvec(mt, pi)


@njit(cache=True, nogil=True)
def _membership(cols, basis):  # pragma: no cover - compiled
    """in_basis[j]: whether column j of D is in ``basis``."""
    in_basis = np.zeros(cols, dtype=np.bool_)
    for k in range(basis.shape[0]):
        in_basis[basis[k]] = True
    return in_basis


@njit(cache=True, nogil=True)
def _enter(binv, in_basis, basis, col, leave, j):  # pragma: no cover - compiled
    """Column ``j`` (``col`` = B⁻¹ M_j) enters at position ``leave``: all in place."""
    in_basis[basis[leave]] = False
    in_basis[j] = True
    basis[leave] = j
    _pivot(binv, col, leave)


@njit(cache=True, nogil=True)
def _pivot(binv, col, leave):  # pragma: no cover - compiled
    """B⁻¹ after column ``col`` (= B⁻¹ M_j) enters at position ``leave``, in place."""
    n = binv.shape[0]
    scale = 1.0 / col[leave]
    row = binv[leave].copy() * scale
    for i in range(n):
        if i != leave and col[i] != 0.0:
            for k in range(n):
                binv[i, k] -= col[i] * row[k]
    binv[leave] = row


@njit(cache=True, nogil=True)
def _primal_simplex(mt, d, c, basis, binv, max_iterations):  # pragma: no cover - compiled
    """Primal simplex on D from a feasible basis: (status, B⁻¹, iterations); basis in place."""
    cols, n = mt.shape
    in_basis = _membership(cols, basis)
    for it in range(max_iterations):
        if it > 0 and it % REFACTOR_EVERY == 0:
            ok, binv = _basis_inverse(mt, basis)
            if not ok:
                return _SINGULAR, binv, it
        reduced = _reduced_costs(mt, d, _multipliers(binv, d, basis))
        bland = it > 50
        j = -1
        for col_index in range(cols):
            if in_basis[col_index] or not reduced[col_index] < -TOLERANCE:
                continue
            if j < 0 or (not bland and reduced[col_index] < reduced[j]):
                j = col_index
            if bland:
                break
        if j < 0:
            return _OPTIMAL, binv, it
        col = matvec(binv, mt[j])
        z_b = matvec(binv, c)
        best = np.inf
        for i in range(n):
            if col[i] > TOLERANCE:
                ratio = max(z_b[i], 0.0) / col[i]
                if ratio < best:
                    best = ratio
        if best == np.inf:
            return _INFEASIBLE, binv, it  # D unbounded: primal infeasible
        leave = -1
        for i in range(n):
            if col[i] > TOLERANCE and max(z_b[i], 0.0) / col[i] <= best + TOLERANCE:
                if leave < 0 or (bland and basis[i] < basis[leave]):
                    leave = i
                if not bland:
                    break
        _enter(binv, in_basis, basis, col, leave, j)
    return _ITERATION_LIMIT, binv, max_iterations


@njit(cache=True, nogil=True)
def _dual_simplex(mt, d, c, basis, binv, max_iterations):  # pragma: no cover - compiled
    """Dual simplex on D from a dual-feasible basis: (status, B⁻¹, iterations)."""
    cols, n = mt.shape
    in_basis = _membership(cols, basis)
    for it in range(max_iterations):
        if it > 0 and it % REFACTOR_EVERY == 0:
            ok, binv = _basis_inverse(mt, basis)
            if not ok:
                return _SINGULAR, binv, it
        z_b = matvec(binv, c)
        bland = it > 50
        leave = -1
        for i in range(n):
            if not z_b[i] < -TOLERANCE:
                continue
            if leave < 0:
                leave = i
            elif bland:
                if basis[i] < basis[leave]:
                    leave = i
            elif z_b[i] < z_b[leave]:
                leave = i
        if leave < 0:
            return _OPTIMAL, binv, it
        reduced = _reduced_costs(mt, d, _multipliers(binv, d, basis))
        best = np.inf
        ratios = np.full(cols, np.inf)
        for j in range(cols):
            if in_basis[j]:
                continue
            row_j = 0.0
            for i in range(n):
                row_j += binv[leave, i] * mt[j, i]
            if row_j < -TOLERANCE:
                ratios[j] = max(reduced[j], 0.0) / -row_j
                if ratios[j] < best:
                    best = ratios[j]
        if best == np.inf:
            return _UNBOUNDED, binv, it  # D infeasible, primal feasible
        j = 0
        while not ratios[j] <= best + TOLERANCE:
            j += 1
        col = matvec(binv, mt[j])
        _enter(binv, in_basis, basis, col, leave, j)
    return _ITERATION_LIMIT, binv, max_iterations


@njit(cache=True, nogil=True)
def solve_dual(c, g, h, start, max_iterations):  # pragma: no cover - compiled
    """(status, x, basis, case, iterations) of ``max cᵀx, G x <= h, x >= 0`` on its dual."""
    m, n = g.shape
    mt = np.zeros((m + n, n))
    mt[:m] = g
    for i in range(n):
        mt[m + i, i] = -1.0
    d = np.zeros(m + n)
    d[:m] = h
    valid = start.shape[0] == n
    if valid:
        for k in range(n):
            if start[k] < 0 or start[k] >= m + n:
                valid = False
    if valid:
        basis = start.copy()
        ok, binv = _basis_inverse(mt, basis)
        if ok:
            z_b = matvec(binv, c)
            pi = _multipliers(binv, d, basis)
            primal_ok = z_b.min() >= -TOLERANCE
            dual_ok = _reduced_costs(mt, d, pi).min() >= -TOLERANCE
            if primal_ok and dual_ok:
                return _OPTIMAL, pi, basis, _CASE_OPTIMAL, 0
            if primal_ok:
                status, binv, its = _primal_simplex(mt, d, c, basis, binv, max_iterations)
                return _finish(status, binv, d, basis, _CASE_PRIMAL, its)
            if dual_ok:
                status, binv, its = _dual_simplex(mt, d, c, basis, binv, max_iterations)
                return _finish(status, binv, d, basis, _CASE_DUAL, its)
    return _two_phase(mt, d, c, h, m, n, max_iterations)


@njit(cache=True, nogil=True)
def _finish(status, binv, d, basis, case, iterations):  # pragma: no cover - compiled
    if status != _OPTIMAL:
        return status, np.zeros(basis.shape[0]), basis, case, iterations
    return status, _multipliers(binv, d, basis), basis, case, iterations


@njit(cache=True, nogil=True)
def _two_phase(mt, d, c, h, m, n, max_iterations):  # pragma: no cover - compiled
    slack = np.arange(m, m + n)
    if h.min() >= -TOLERANCE:
        # phase 1 is immediate: the all-t basis (x = 0) is D-dual feasible
        basis = slack.copy()
        status, binv, its = _dual_simplex(mt, d, c, basis, -np.eye(n), max_iterations)
        return _finish(status, binv, d, basis, _CASE_TWO_PHASE, its)
    # phase 1: artificials on the rows where t_i = -c_i would be negative
    rows = np.flatnonzero(c > 0)
    n_art = rows.shape[0]
    mt_ext = np.zeros((m + n + n_art, n))
    mt_ext[: m + n] = mt
    cost1 = np.zeros(m + n + n_art)
    basis = slack.copy()
    for k in range(n_art):
        mt_ext[m + n + k, rows[k]] = 1.0
        cost1[m + n + k] = 1.0
        basis[rows[k]] = m + n + k
    ok, binv = _basis_inverse(mt_ext, basis)
    if not ok:
        return _SINGULAR, np.zeros(n), basis, _CASE_TWO_PHASE, 0
    status, binv, its1 = _primal_simplex(mt_ext, cost1, c, basis, binv, max_iterations)
    if status != _OPTIMAL:
        return status, np.zeros(n), basis, _CASE_TWO_PHASE, its1
    z_b = matvec(binv, c)
    infeasibility = 0.0
    for k in range(n):
        infeasibility += cost1[basis[k]] * z_b[k]
    if infeasibility > 1e-7:
        # D infeasible: the primal is unbounded if feasible, else infeasible. Its feasibility
        # is D with c = 0, for which the all-t basis is D-feasible.
        probe = slack.copy()
        feasible, _, its0 = _primal_simplex(mt, d, np.zeros(n), probe, -np.eye(n), max_iterations)
        status = _UNBOUNDED if feasible == _OPTIMAL else _INFEASIBLE
        return status, np.zeros(n), basis, _CASE_TWO_PHASE, its1 + its0
    # drive remaining (zero-level) artificials out of the basis
    for pos in range(n):
        if basis[pos] < m + n:
            continue
        best_k, best_value = -1, 0.0
        for k in range(m + n):
            in_b = False
            for b in basis:
                if b == k:
                    in_b = True
            if in_b:
                continue
            value = 0.0
            for i in range(n):
                value += binv[pos, i] * mt[k, i]
            if best_k < 0 or abs(value) > best_value:
                best_k, best_value = k, abs(value)
        if best_value < TOLERANCE:
            return _SINGULAR, np.zeros(n), basis, _CASE_TWO_PHASE, its1
        col = matvec(binv, mt_ext[best_k])
        _pivot(binv, col, pos)
        basis[pos] = best_k
    status, binv, its2 = _primal_simplex(mt, d, c, basis, binv, max_iterations - its1)
    return _finish(status, binv, d, basis, _CASE_TWO_PHASE, its1 + its2)
