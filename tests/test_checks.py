"""The controller's checks, shared by every runner (sas_base.checks)."""

import numpy as np

import robot_sim.core.controller
from sas_base import checks
from sas_base.checks import CommandChecker, CommandLimits, RateExtremes, assess, check_command
from sas_base.joint_bounds import JointBounds

DT = 0.002
BOUNDS = JointBounds.symmetric(10.0, 100.0)


def limits(model):
    return CommandLimits.of(model.lower, model.upper, BOUNDS, DT)


def test_the_emulated_controller_uses_this_very_code():
    assert robot_sim.core.controller.CommandChecker is checks.CommandChecker
    assert robot_sim.core.controller.StopReason is checks.StopReason


def test_backward_differences_are_checked_not_only_the_commanded_derivatives(model):
    q0 = np.zeros(6)
    zero = np.zeros(6)
    # analytic qd and qdd say "at rest", but q moved 0.03 rad in one tick: 15 rad/s
    q = np.array([0.0, 0.0, 0.0, 0.03, 0.0, 0.0])
    reason = check_command(limits(model), 7, q, zero, zero, q0, q0)
    assert (reason.joint, reason.quantity, reason.tick) == (4, "velocity (difference)", 7)
    assert reason.value == np.float64(15.0) and reason.bound == 10.0
    # 0.015 rad after rest: 7.5 rad/s is fine, but (q - 2 q1 + q2)/dt² = 3750 rad/s² is not
    q = np.array([0.0, 0.0, 0.0, 0.015, 0.0, 0.0])
    reason = check_command(limits(model), 8, q, zero, zero, q0, q0)
    assert reason.quantity == "acceleration (difference)" and reason.value > 100.0
    assert "joint 4 acceleration (difference) +3750.0000 rad/s^2 broke bound +100.0000" in (
        reason.message
    )


def test_nan_fails_and_order_is_position_first(model):
    zero = np.zeros(6)
    q = zero.copy()
    q[2] = np.nan
    assert check_command(limits(model), 0, q, zero, zero, zero, zero).quantity == "position"
    qd = zero.copy()
    qd[0] = np.nan
    reason = check_command(limits(model), 0, zero, qd, zero, zero, zero)
    assert (reason.joint, reason.quantity) == (1, "velocity")


def test_peek_does_not_record_and_check_does(model):
    checker = CommandChecker(model.lower, model.upper, BOUNDS, DT)
    checker.reset(np.zeros(6))
    q = np.full(6, 1e-4)  # 0.05 rad/s, 25 rad/s² from rest
    assert checker.peek(1, q, np.full(6, 0.05), np.zeros(6)) is None
    np.testing.assert_array_equal(checker.previous[0], np.zeros(6))
    assert checker.check(1, q, np.full(6, 0.05), np.zeros(6)) is None
    np.testing.assert_array_equal(checker.previous[0], q)


def test_ratios_to_bounds_on_each_side(model):
    b = JointBounds(-np.full(6, 5.0), np.full(6, 10.0), -np.full(6, 50.0), np.full(6, 100.0))
    lim = CommandLimits.of(model.lower, model.upper, b, DT)
    qd = np.array([10.0, -5.0, 0.0, 2.0, -1.0, 0.0])
    q_prev = np.zeros(6)
    q = q_prev + qd * DT  # from rest: backward velocity qd, backward acceleration qd / dt
    reason, rates = assess(lim, 1, q, qd, -qd * 10, q_prev, q_prev)
    np.testing.assert_allclose(rates[:6], qd)
    np.testing.assert_allclose(rates[18:], qd / DT)
    extremes = RateExtremes()
    assert extremes.ratios(lim) == [[0.0] * 6] * 4  # no tick yet
    extremes.update(rates)
    ratios = extremes.ratios(lim)
    np.testing.assert_allclose(ratios[0], [1.0, 1.0, 0.0, 0.2, 0.2, 0.0])
    np.testing.assert_allclose(ratios[1], [2.0, 0.5, 0.0, 0.4, 0.1, 0.0])
    np.testing.assert_allclose(ratios[2], ratios[0])
    np.testing.assert_allclose(ratios[3], np.abs(qd) / DT / np.where(qd >= 0, 100.0, 50.0))
    assert reason == check_command(lim, 1, q, qd, -qd * 10, q_prev, q_prev)
    assert reason.quantity == "acceleration" and reason.joint == 1


def test_rate_extremes_give_the_largest_ratio_of_each_side_over_seeded_ticks(model):
    rng = np.random.default_rng(11)
    b = JointBounds(-np.full(6, 5.0), np.full(6, 10.0), -np.full(6, 50.0), np.full(6, 100.0))
    lim = CommandLimits.of(model.lower, model.upper, b, DT)
    extremes, every = RateExtremes(), []
    for _ in range(50):
        rates = rng.normal(scale=20.0, size=24).tolist()
        extremes.update(rates)
        every.append(rates)
    values = np.array(every).reshape(50, 4, 6)
    upper = np.array([10.0, 100.0, 10.0, 100.0])[None, :, None]
    lower = np.array([5.0, 50.0, 5.0, 50.0])[None, :, None]
    expected = np.where(values >= 0, values / upper, -values / lower).max(axis=0)
    np.testing.assert_allclose(extremes.ratios(lim), expected)


def test_lists_and_arrays_get_the_same_verdicts(model):
    rng = np.random.default_rng(5)
    lim = limits(model)
    verdicts = set()
    for tick in range(300):
        q1 = rng.uniform(-0.5, 0.5, 6)
        q2 = q1 - rng.normal(scale=0.01, size=6)
        q = 2.0 * q1 - q2 + rng.normal(scale=2e-4, size=6)
        qd, qdd = rng.normal(scale=3.0, size=6), rng.normal(scale=30.0, size=6)
        arrays = check_command(lim, tick, q, qd, qdd, q1, q2)
        lists = check_command(lim, tick, *(x.tolist() for x in (q, qd, qdd, q1, q2)))
        assert arrays == lists
        verdicts.add(None if arrays is None else arrays.quantity)
        checker = CommandChecker(model.lower, model.upper, BOUNDS, DT)
        checker.reset(q2)
        checker.record(q1.tolist())
        assert checker.peek(tick, q.tolist(), qd, qdd.tolist()) == arrays
    assert None in verdicts and len(verdicts) >= 3  # passes and several kinds of failure
