"""The dual simplex against HiGHS on >= 10,000 random and trajectory-generated LPs."""

import numpy as np
import pytest

from sas_service.core.bounds import BoundTerms, Objective, build_lp
from sas_service.core.highs_reference import solve_with_highs
from sas_service.core.lp import LinearProgram, LpStatus, WarmStartCase, solve

STATUS = {
    "Optimal": LpStatus.OPTIMAL,
    "Infeasible": LpStatus.INFEASIBLE,
    "Unbounded": LpStatus.UNBOUNDED,
}


def check_against_highs(lp, result):
    status, value = solve_with_highs(lp)
    assert result.status is STATUS[status], (result.status, status)
    if status == "Optimal":
        assert result.objective == pytest.approx(value, rel=1e-9, abs=1e-9)
        assert np.all(lp.G @ result.x <= lp.h + 1e-7)
        assert np.all(result.x >= -1e-9)


def test_random_general_lps(rng):
    """6,000 random dense LPs: optimal, infeasible and unbounded ones."""
    seen = set()
    for _ in range(6000):
        m, n = int(rng.integers(3, 40)), int(rng.integers(2, 14))
        lp = LinearProgram(
            c=rng.normal(size=n),
            G=rng.normal(size=(m, n)),
            h=rng.normal(size=m) + rng.uniform(0, 2),
        )
        result = solve(lp)
        seen.add(result.status)
        check_against_highs(lp, result)
    assert seen == {LpStatus.OPTIMAL, LpStatus.INFEASIBLE, LpStatus.UNBOUNDED}


def random_terms(rng, scale=1.0):
    a = rng.normal(size=(6, 3)) * rng.uniform(0.1, 10.0, size=(6, 1))
    return BoundTerms(
        A=a,
        qd_lower=-rng.uniform(0.0, 10.0, 6) * scale,
        qd_upper=rng.uniform(0.0, 10.0, 6) * scale,
        qdd_lower=-rng.uniform(0.0, 100.0, 6) * scale,
        qdd_upper=rng.uniform(0.0, 100.0, 6) * scale,
        qd=np.zeros(6),
        qdd_bias=np.zeros(6),
    )


def drift(terms, rng):
    """The next cycle's terms: a slight random perturbation, the margins keeping their sign."""
    return BoundTerms(
        A=terms.A + rng.normal(scale=0.01, size=(6, 3)),
        qd_lower=np.minimum(terms.qd_lower + rng.normal(scale=0.05, size=6), 0),
        qd_upper=np.maximum(terms.qd_upper + rng.normal(scale=0.05, size=6), 0),
        qdd_lower=np.minimum(terms.qdd_lower + rng.normal(scale=0.5, size=6), 0),
        qdd_upper=np.maximum(terms.qdd_upper + rng.normal(scale=0.5, size=6), 0),
        qd=terms.qd,
        qdd_bias=terms.qdd_bias,
    )


def test_warm_started_ebe_sequences(rng):
    """4,000 slowly drifting EBE LPs solved with warm start, both objectives."""
    cases = set()
    for objective in Objective:
        for _ in range(20):
            terms = random_terms(rng)
            basis = None
            for _ in range(100):
                terms = drift(terms, rng)
                lp = build_lp(terms, 10.0, objective)
                result = solve(lp, basis)
                cases.add(result.case)
                check_against_highs(lp, result)
                basis = result.basis
    assert WarmStartCase.OPTIMAL in cases and WarmStartCase.TWO_PHASE in cases
    assert cases & {WarmStartCase.PRIMAL_FEASIBLE, WarmStartCase.DUAL_FEASIBLE}


def test_each_warm_start_case_is_reported(rng):
    terms = random_terms(rng)
    lp = build_lp(terms)
    cold = solve(lp)
    assert cold.case is WarmStartCase.TWO_PHASE and cold.iterations > 0
    again = solve(lp, cold.basis)
    assert again.case is WarmStartCase.OPTIMAL and again.iterations == 0
    assert again.objective == pytest.approx(cold.objective, rel=1e-12)
    # a tightened right-hand side keeps D's optimality (x = π) but may break feasibility
    tighter = LinearProgram(lp.c, lp.G, lp.h * 0.5)
    assert solve(tighter, cold.basis).case in (
        WarmStartCase.OPTIMAL,
        WarmStartCase.DUAL_FEASIBLE,
        WarmStartCase.PRIMAL_FEASIBLE,
    )
    # a basis of the wrong size, or a singular one, falls back to a cold start
    assert solve(lp, np.arange(3)).case is WarmStartCase.TWO_PHASE
    assert solve(lp, np.zeros(13, dtype=np.intp)).case is WarmStartCase.TWO_PHASE


def test_vertex_form_equals_reduced_form(rng):
    """The paper's 192 vertex rows (31)-(32) and the reduced 24 rows have the same optimum."""
    for _ in range(200):
        terms = random_terms(rng)
        for objective in Objective:
            reduced = solve(build_lp(terms, 10.0, objective))
            vertex_lp = build_lp(terms, 10.0, objective, vertex_form=True)
            assert vertex_lp.G.shape[0] in (6 + 192, 12 + 192)
            vertex = solve(vertex_lp)
            assert reduced.objective == pytest.approx(vertex.objective, rel=1e-9, abs=1e-12)
            check_against_highs(vertex_lp, vertex)


def test_weighted_ebe_lps_against_highs(rng):
    """The directed objective's weights (λ w_i <= room_i): the compiled EBE, warm-started, gives
    HiGHS's optimum on 1,000 drifting LPs whose weights change every cycle."""
    from sas_service.core.bounds import evaluate_bounds

    for _ in range(10):
        terms, basis = random_terms(rng), None
        for _ in range(100):
            weights = rng.uniform(0.02, 1.0, 3)
            weights[int(rng.integers(3))] = 1.0
            lp = build_lp(terms, 10.0, Objective.DIRECTED, weights=weights)
            result = evaluate_bounds(terms, 10.0, Objective.DIRECTED, basis, weights)
            check_against_highs(lp, result.lp)
            b = result.bounds
            room = np.concatenate(
                [10.0 * b.velocity_upper, -10.0 * b.velocity_lower, b.acceleration_upper,
                 -b.acceleration_lower]
            )  # fmt: skip
            assert np.all(room >= result.lp.objective * np.tile(weights, 4) - 1e-7)
            basis = result.lp.basis
            terms = drift(terms, rng)
