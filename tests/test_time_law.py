"""The planned time law (sas_service.core.time_law): TOPP's passes on joint paths."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sas_service.core.time_law import RateLaw, backward, forward, smooth_below
from sas_stack.lab import scan
from sas_stack.run.simulate import simulate

DT = 0.002
BOUNDS = (-np.full(6, 5.0), np.full(6, 5.0), -np.full(6, 25.0), np.full(6, 25.0))


def _sweep_path(rng: np.random.Generator, n: int = 700) -> np.ndarray:
    """Joints (n, 6) with a fast sweep of a random joint (a wrist passing near q5 = 0)."""
    tau = np.arange(n) * DT
    q = 0.2 * np.outer(tau, rng.normal(size=6))
    joint = int(rng.integers(6))
    width = float(rng.uniform(0.01, 0.1))  # [s] of path time
    q[:, joint] += float(rng.uniform(0.5, 3.0)) * np.arctan(
        (tau - float(rng.uniform(0.4, 1.0))) / width
    )
    return q


def _executed(q: np.ndarray, law: RateLaw) -> np.ndarray:
    """Joints at each robot tick when the path runs on ``law`` (piecewise-cubic in s)."""
    from scipy.interpolate import CubicSpline

    path = CubicSpline(np.arange(q.shape[0]), q)
    s, rate, out = 0.0, 1.0, []
    while s < q.shape[0] - 1:
        out.append(path(s))
        nxt = law.rate_at(s + rate)
        s, rate = s + 0.5 * (rate + nxt), nxt
    return np.array(out)


@pytest.mark.parametrize("seed", range(12))
def test_the_law_keeps_the_bounds_it_plans_for(seed):
    rng = np.random.default_rng(seed)
    q = _sweep_path(rng)
    top = backward(q, BOUNDS, DT, 20.0)
    law = forward(q, 0, top, BOUNDS, DT, 20.0, 1.0, 0.02)
    assert np.all(law.rates <= np.sqrt(top) + 1e-9)  # the law stays below X
    executed = _executed(q, law)
    qd = np.diff(executed, axis=0) / DT
    qdd = np.diff(qd, axis=0) / DT
    # within a few per cent (the joints' accelerations are kept at both ends of each
    # interval; the executed law runs on a spline of the path, a tick at a time)
    assert np.abs(qd).max() <= 5.0 * 1.02, np.abs(qd).max()
    assert np.abs(qdd).max() <= 25.0 * 1.06, np.abs(qdd).max()


def test_a_path_inside_the_bounds_is_not_slowed():
    tau = np.arange(500) * DT
    q = np.outer(np.sin(tau), np.full(6, 0.5))  # |q̇| <= 0.5, |q̈| <= 0.5
    top = backward(q, BOUNDS, DT, 4.0)
    law = forward(q, 0, top, BOUNDS, DT, 4.0, 1.0, 0.02, 10)
    assert np.all(law.rates == 1.0)


def test_the_law_slows_no_more_than_the_velocity_bound_needs():
    # joint 4 at 10 rad/s at full speed, twice its bound: ṡ 0.5 there, no lower
    tau = np.arange(1000) * DT
    q = np.zeros((1000, 6))
    q[:, 3] = 10.0 * tau
    q[:300, 3] = 0.0  # at rest, then a step of velocity: the law must brake before it
    q[300:, 3] = 10.0 * (tau[300:] - tau[300])
    top = backward(q, BOUNDS, DT, 50.0)
    law = forward(q, 0, top, BOUNDS, DT, 50.0, 1.0, 0.02)
    assert law.rates[600] == pytest.approx(0.5, rel=1e-6)
    assert law.rates[:200].min() == 1.0


def test_smoothing_stays_below_its_input(rng):
    for _ in range(20):
        rates = np.clip(rng.uniform(0.0, 1.5, size=200).cumsum() % 1.0, 0.05, 1.0)
        smooth = smooth_below(rates, int(rng.integers(0, 15)))
        assert np.all(smooth <= rates + 1e-12) and smooth[0] == rates[0]


def test_rate_law_interpolates_and_ends_at_full_speed():
    law = RateLaw(10, np.array([1.0, 0.5, 0.7]))
    assert law.end == 12 and law.rate_at(11.5) == pytest.approx(0.6)
    assert law.rate_at(5.0) == 1.0 and law.rate_at(13.0) == 1.0
    other = RateLaw(11, np.array([0.4, 0.9]))
    assert law.below(other).rates.tolist() == [1.0, 0.4, 0.7]


def test_the_planned_law_loses_less_time_than_the_caps_alone(model):
    """Line 20 of ``scan random --seed 1`` (B2): the caps alone lost 1.09 s, the law less."""
    from tests.test_time_scaling import _line_case

    scan._init_worker("paper-test1", "auto")
    base = scan._WORKER["base"]
    lost = {}
    for planned in (False, True):
        scenario = scan.scenario_of(base, _line_case(True))
        hybrid = dataclasses.replace(scenario.params.time_scaling, planned=planned)
        scenario = dataclasses.replace(
            scenario, params=dataclasses.replace(scenario.params, time_scaling=hybrid)
        )
        result = simulate(scenario, model)
        assert result.verdict.held, result.verdict.line()
        lost[planned] = result.summary["time_scaling"]["time_lost_s"]
    assert lost[True] < 0.7 * lost[False], lost


def test_budget_zero_is_the_time_law_alone_and_planned_beats_the_caps(model):
    """Table I row 5-B2 with no orientation change: the path is exact, the law near optimal.

    Measured 2026-12-25: the planned law loses 0.44 s, the caps alone 2.73 s (TOPP-RA at the
    nominal orientation: 0.27 s, without a jerk bound).
    """
    from sas_stack.lab import table1

    scan._init_worker("paper-test1", "auto")
    base = scan._WORKER["base"]
    index = next(
        i
        for i, (row, mode) in enumerate(table1.table1_rows())
        if row.experiment == "5-B2" and mode == "on"
    )
    case = dataclasses.replace(
        table1.table1_cases()[index], time_scaling=True, max_deviation_deg=0.0
    )
    lost = {}
    for planned in (False, True):
        scenario = scan.scenario_of(base, case)
        hybrid = dataclasses.replace(scenario.params.time_scaling, planned=planned)
        scenario = dataclasses.replace(
            scenario, params=dataclasses.replace(scenario.params, time_scaling=hybrid)
        )
        result = simulate(scenario, model)
        assert result.verdict.held, result.verdict.line()
        assert result.summary["max_deviation_deg"] == 0.0
        lost[planned] = result.summary["time_scaling"]["time_lost_s"]
    assert lost[True] < 0.6 and lost[True] < 0.3 * lost[False], lost
