"""HiGHS (highspy) as a reference solver for the LPs of :mod:`sas_service.core.lp`.

Used by the tests to cross-check the dual simplex, and by the benchmark to time a
general-purpose solver on the same LPs. highspy is an optional dependency (``.[test]``).
"""

from __future__ import annotations

import numpy as np

from sas_service.core.errors import SasError
from sas_service.core.lp import LinearProgram


def _highspy():
    try:
        import highspy
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise SasError("highspy is not installed (pip install -e '.[test]')") from exc
    return highspy


def _run(lp: LinearProgram, upper: float) -> tuple[str, float]:
    highspy = _highspy()
    m, n = lp.G.shape
    model = highspy.HighsLp()
    model.num_col_, model.num_row_ = n, m
    model.col_cost_ = -lp.c
    model.col_lower_ = np.zeros(n)
    model.col_upper_ = np.full(n, upper)
    model.row_lower_ = np.full(m, -highspy.kHighsInf)
    model.row_upper_ = lp.h
    nonzero = lp.G.T != 0.0  # column-wise
    model.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    model.a_matrix_.start_ = np.concatenate([[0], np.cumsum(nonzero.sum(axis=1))]).astype(np.int32)
    model.a_matrix_.index_ = np.nonzero(nonzero)[1].astype(np.int32)
    model.a_matrix_.value_ = lp.G.T[nonzero]
    solver = highspy.Highs()
    solver.setOptionValue("output_flag", False)
    solver.passModel(model)
    solver.run()
    status = solver.modelStatusToString(solver.getModelStatus())
    return status, -solver.getInfo().objective_function_value


def solve_with_highs(lp: LinearProgram) -> tuple[str, float]:
    """Status ("Optimal", "Infeasible" or "Unbounded") and optimal value of ``lp``."""
    status, value = _run(lp, float("inf"))
    if status in ("Optimal", "Infeasible", "Unbounded"):
        return status, value
    # HiGHS sometimes answers "Unknown" on small degenerate LPs: decide with boxed variables
    # (an infeasible LP stays infeasible; an unbounded objective grows with the box)
    small, value_small = _run(lp, 1e6)
    if small == "Infeasible":
        return "Infeasible", float("nan")
    large, value_large = _run(lp, 1e8)
    if small == large == "Optimal" and value_large > 10 * abs(value_small) + 1.0:
        return "Unbounded", float("inf")
    raise SasError(f"HiGHS could not decide: {status}, boxed {small} {large}")
