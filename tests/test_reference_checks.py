"""sas_base.reference_checks: t against the tick, v and a against p, ω and α against R."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from sas_base.messages import CartesianReference
from sas_base.reference_checks import T_TOLERANCE, check_pair, check_time, rotation_rate
from sas_service.core.cycle import SasStatus
from sas_service.core.hybrid import STOP_HOLD_TICKS
from sas_stack.config import load_scenario
from sas_stack.run.simulate import references_of, simulate

DT = 0.002


def _line():
    return references_of(load_scenario("paper-test1"))


def _turning(count=400, seed=0):
    """A tool turning about a fixed body axis with θ(t) = c·t³ while it moves: exact ω, α."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    o_r_start = pin.exp3(rng.normal(size=3))
    c = 3.0 * rng.uniform(0.5, 1.0)
    refs = []
    for k in range(count):
        t = k * DT
        theta, theta_d, theta_dd = c * t**3, 3 * c * t**2, 6 * c * t
        refs.append(
            CartesianReference(
                tick=k,
                t=t,
                position_tool_in_base=np.array([0.8, 0.1 * t, 1.0]),
                velocity_tool_in_base=np.array([0.0, 0.1, 0.0]),
                acceleration_tool_in_base=np.zeros(3),
                oRtool=o_r_start @ pin.exp3(theta * axis),
                angular_velocity=o_r_start @ axis * theta_d,
                angular_acceleration=o_r_start @ axis * theta_dd,
            )
        )
    return refs


def _pairs(refs):
    return [check_pair(a, b, DT) for a, b in zip(refs, refs[1:], strict=False)]


def test_the_built_in_line_planner_passes_every_check():
    refs = _line()
    assert all(check_time(r.tick, r.t, DT) is None for r in refs)
    assert _pairs(refs) == [None] * (len(refs) - 1)


@pytest.mark.parametrize("seed", range(5))
def test_a_turning_tool_with_exact_rates_passes(seed):
    assert _pairs(_turning(seed=seed)) == [None] * 399


def test_rotation_rate_of_a_fixed_axis_turn_is_exact():
    o_r = pin.exp3(np.array([0.3, -0.2, 0.5]))
    omega = np.array([0.2, -1.0, 0.4])
    after = pin.exp3(omega * DT) @ o_r  # a base-frame rate
    np.testing.assert_allclose(rotation_rate(o_r, after, DT), omega, atol=1e-9)


def test_t_half_a_tick_off_or_one_tick_late_is_named():
    for t in (100.5 * DT, 101 * DT):
        fault = check_time(100, t, DT)
        assert fault is not None and fault.field == "t" and fault.tick == 100
        assert fault.value == t and fault.expected == 100 * DT
        assert "t = " in fault.message and "expected" in fault.message
    assert check_time(100, 100 * DT + 0.5 * T_TOLERANCE, DT) is None


def _scaled(refs, field, factor):
    return [dataclasses.replace(r, **{field: getattr(r, field) * factor}) for r in refs]


@pytest.mark.parametrize(
    ("field", "factor", "name"),
    [
        ("velocity_tool_in_base", 1.5, "v"),
        ("velocity_tool_in_base", 0.0, "v"),
        ("acceleration_tool_in_base", 0.0, "a"),
        ("acceleration_tool_in_base", 2.0, "a"),
    ],
)
def test_v_or_a_that_disagree_with_p_are_named(field, factor, name):
    faults = [f for f in _pairs(_scaled(_line(), field, factor)) if f is not None]
    assert faults, f"{field} x {factor} passed"
    # v x 1.5 also breaks a while the speed ramps (its Δv/dt is 1.5 a): one pair cannot tell
    # which of the two is wrong. On the cruise (a = 0) only v disagrees
    named = [f for f in faults if f.field == name]
    assert named
    first = named[0]
    assert name in first.message and f"tick {first.tick}" in first.message
    assert first.value != first.expected
    if name == "v":
        cruise = [f for f in faults if 600 <= f.tick <= 800]
        assert cruise and {f.field for f in cruise} == {"v"}


@pytest.mark.parametrize(
    ("field", "factor", "name"),
    [("angular_velocity", 1.5, "omega"), ("angular_velocity", 0.0, "omega")],
)
def test_omega_that_disagrees_with_r_is_named(field, factor, name):
    refs = _scaled(_turning(), field, factor)
    faults = [f for f in _pairs(refs) if f is not None]
    assert name in {f.field for f in faults}


def test_alpha_that_disagrees_with_omega_is_named():
    faults = [f for f in _pairs(_scaled(_turning(), "angular_acceleration", 0.0)) if f]
    assert faults and {f.field for f in faults} == {"alpha"}


def test_omega_on_a_fixed_orientation_is_named():
    refs = _line()
    bad = [dataclasses.replace(r, angular_velocity=np.array([0.0, 0.0, 0.2])) for r in refs]
    faults = [f for f in _pairs(bad) if f is not None]
    assert faults[0].field == "omega" and faults[0].tick == 1


def _broken_run(model, tick, **change):
    """paper-test1 through ``simulate`` (the SAS service's intake and runner), its references
    from ``tick`` on changed by ``change`` (field → function of the old value)."""
    scenario = load_scenario("paper-test1")
    refs = references_of(scenario)
    refs = [
        dataclasses.replace(r, **{k: f(getattr(r, k)) for k, f in change.items()})
        if r.tick >= tick
        else r
        for r in refs
    ]
    rows = []
    result = simulate(
        scenario, model, observers=[lambda ref, out: rows.append(out)], references=refs
    )
    return result, rows


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"velocity_tool_in_base": lambda v: 1.5 * v}, "a"),  # the jump: Δv/dt disagrees with a
        ({"t": lambda t: t + 0.002}, "t"),
    ],
)
def test_a_broken_reference_is_a_controlled_stop_never_a_held_run(model, change, field):
    result, rows = _broken_run(model, 600, **change)
    assert not result.verdict.held
    statuses = [out.status for out in rows]
    assert SasStatus.REFERENCE_INVALID in statuses
    first = statuses.index(SasStatus.REFERENCE_INVALID)
    assert rows[first].halt.quantity == field and "tick 600" in rows[first].halt.message
    # the stop starts within the look-ahead, before tick 600 is followed, and ends at rest
    assert first < 600 and statuses[-1] is SasStatus.STOPPED
    q = np.array([out.command.q for out in rows])
    assert np.abs(np.diff(q[-STOP_HOLD_TICKS:], axis=0)).max() == 0.0
