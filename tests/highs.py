"""HiGHS (highspy) reference solver for the cross-checks."""

import highspy
import numpy as np

from sas_service.lp import LinearProgram


def _run(lp: LinearProgram, upper: float) -> tuple[str, float]:
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    m, n = lp.G.shape
    inf = highspy.kHighsInf
    h.addVars(n, np.zeros(n), np.full(n, upper))
    h.changeColsCost(n, np.arange(n, dtype=np.int32), -lp.c)
    for i in range(m):
        idx = np.flatnonzero(lp.G[i]).astype(np.int32)
        h.addRow(-inf, lp.h[i], len(idx), idx, lp.G[i, idx])
    h.run()
    return h.modelStatusToString(h.getModelStatus()), -h.getInfo().objective_function_value


def solve_with_highs(lp: LinearProgram) -> tuple[str, float]:
    """Status ("Optimal", "Infeasible" or "Unbounded") and value of max cᵀx, Gx <= h, x >= 0."""
    status, value = _run(lp, highspy.kHighsInf)
    if status in ("Optimal", "Infeasible", "Unbounded"):
        return status, value
    # HiGHS sometimes answers "Unknown" on small degenerate LPs: decide with boxed variables
    # (infeasible stays infeasible; an unbounded objective grows with the box)
    small, value_small = _run(lp, 1e6)
    if small == "Infeasible":
        return "Infeasible", float("nan")
    large, value_large = _run(lp, 1e8)
    if small == large == "Optimal" and value_large > 10 * abs(value_small) + 1.0:
        return "Unbounded", float("inf")
    raise AssertionError(f"HiGHS could not decide: {status}, boxed {small} {large}")
