"""One SAS cycle and a whole paper-test1 run of the core (no processes)."""

import dataclasses

import numpy as np
import pytest

from planner.planner import CartesianPlanner
from sas_service.bounds import JointBounds, build_lp
from sas_service.highs_reference import solve_with_highs
from sas_service.lp import LpStatus
from sas_service.sas import SasCycle, SasParams, SasState, SasStatus
from sas_stack.config import load_scenario
from sas_stack.messages import CartesianReference
from sas_stack.simulate import initial_state


@pytest.fixture(scope="module")
def paper_run(model):
    scenario = load_scenario("paper-test1")
    planner = CartesianPlanner(scenario.planner)
    cycle = SasCycle(model, scenario.params)
    state = SasState.initial(initial_state(model, scenario, planner.reference(0)))
    refs, outs = [], []
    for tick in range(planner.n_ticks):
        ref = planner.reference(tick)
        out, state = cycle.step(state, ref)
        refs.append(ref)
        outs.append(out)
    return scenario, refs, outs


def test_every_trajectory_lp_matches_highs(paper_run):
    """The 1,314 LPs of paper-test1, as built each cycle, against HiGHS."""
    scenario, _, outs = paper_run
    for out in outs:
        assert out.lp_status is LpStatus.OPTIMAL
        lp = build_lp(out.terms, scenario.params.k, scenario.params.objective)
        status, value = solve_with_highs(lp)
        assert status == "Optimal"
        assert out.lp_objective == pytest.approx(value, rel=1e-9, abs=1e-12)


def test_commands_are_consistent_with_the_equivalent_bounds(paper_run):
    """q̇ = J⁻¹v̄_T̃ (15) and q̈ = J⁻¹(ā_T̃ - J̇q̇) (20) equal the EBE's affine forms."""
    _, _, outs = paper_run
    for out in outs:
        t = out.terms
        np.testing.assert_allclose(out.command.qdd, t.qdd_bias + t.A @ out.phi_ddot, atol=1e-8)
        b = out.bounds
        assert np.all(out.phi_ddot >= b.acceleration_lower - 1e-12)
        assert np.all(out.phi_ddot <= b.acceleration_upper + 1e-12)


def test_paper_test1_core_results(model, paper_run):
    _, refs, outs = paper_run
    qd = np.array([o.command.qd for o in outs])
    qdd = np.array([o.command.qdd for o in outs])
    phi = np.array([o.phi for o in outs])
    assert np.abs(qd).max() <= 10.0 and np.abs(qdd).max() <= 100.0
    assert np.all(phi[:, 2] == 0.0)  # γ stays 0
    assert 0.5 < np.degrees(np.abs(phi).max()) <= 10.0
    assert any(o.sd_alarm for o in outs) and all(o.status is SasStatus.OK for o in outs)
    for ref, out in zip(refs, outs, strict=True):
        position, _ = model.forward(out.command.q)
        assert np.linalg.norm(position - ref.position_tool_in_base) < 1e-6


def test_infeasible_nominal_raises_the_alarm_and_keeps_running(model):
    scenario = load_scenario("paper-test1")
    params = dataclasses.replace(scenario.params, joint_bounds=JointBounds.symmetric(3.0, 100.0))
    planner = CartesianPlanner(scenario.planner)
    cycle = SasCycle(model, params)
    state = SasState.initial(initial_state(model, scenario, planner.reference(0)))
    statuses = []
    for tick in range(planner.n_ticks):
        out, state = cycle.step(state, planner.reference(tick))
        statuses.append(out.status)
        assert np.all(np.isfinite(out.command.q))
    assert SasStatus.LP_RELAXED in statuses
    assert all(s in (SasStatus.OK, SasStatus.LP_RELAXED) for s in statuses)


def test_unreachable_reference_is_a_status(model):
    cycle = SasCycle(model, SasParams())
    state = SasState.initial(np.radians([36.0, 0.0, -4.0, 93.0, 54.0, -95.0]))
    ref = CartesianReference(
        tick=0,
        t=0.0,
        position_tool_in_base=[5.0, 0.0, 1.0],
        velocity_tool_in_base=[0, 0, 0],
        acceleration_tool_in_base=[0, 0, 0],
        oRtool=np.eye(3),
        angular_velocity=[0, 0, 0],
        angular_acceleration=[0, 0, 0],
    )
    out, new_state = cycle.step(state, ref)
    assert out.status is SasStatus.IK_FAILED and out.alarm
    np.testing.assert_array_equal(out.command.q, state.q_command)
    np.testing.assert_array_equal(out.command.qd, np.zeros(6))


def test_sas_off_is_plain_inverse_kinematics(model):
    scenario = load_scenario("paper-test1")
    planner = CartesianPlanner(scenario.planner)
    cycle = SasCycle(model, scenario.params, enabled=False)
    state = SasState.initial(initial_state(model, scenario, planner.reference(0)))
    for tick in range(0, planner.n_ticks, 50):
        ref = planner.reference(tick)
        out, state = cycle.step(state, ref)
        assert np.all(out.phi == 0) and out.lp_status is None
        _, rotation = model.forward(out.command.q)
        np.testing.assert_allclose(rotation, ref.oRtool, atol=1e-9)


def test_switching_off_mid_run_brings_the_deviation_back_smoothly(model):
    scenario = load_scenario("paper-test1")
    planner = CartesianPlanner(scenario.planner)
    cycle = SasCycle(model, scenario.params)
    state = SasState.initial(initial_state(model, scenario, planner.reference(0)))
    phis = []
    for tick in range(planner.n_ticks):
        if tick == 960:  # deviation in full swing
            assert np.abs(state.filter.position).max() > 0.01
            cycle.enabled = False
        out, state = cycle.step(state, planner.reference(tick))
        phis.append(out.phi)
        if tick >= 960:
            assert np.all(out.phi_hat == 0)  # no new deviation once off
            b = out.bounds  # the way back stays inside the equivalent bounds...
            assert np.all(out.phi_ddot >= b.acceleration_lower - 1e-12)
            assert np.all(out.phi_ddot <= b.acceleration_upper + 1e-12)
            assert np.abs(out.command.qd).max() <= 10.0  # ...and the joints inside theirs
            assert np.abs(out.command.qdd).max() <= 100.0
    phis = np.array(phis)
    assert np.all(phis[-50:] == 0)  # back to the nominal orientation, exactly
    assert out.lp_status is None  # and to plain inverse kinematics
