"""One SAS cycle and a whole paper-test1 run of the core (no processes)."""

import dataclasses

import numpy as np
import pytest

from planner.path import Polyline
from planner.planner import CartesianPlanner
from sas_base.checks import CommandChecker
from sas_base.joint_bounds import JointBounds
from sas_base.messages import CartesianReference
from sas_base.rotations import rpy_to_matrix
from sas_service.core.bounds import build_lp
from sas_service.core.cycle import SasCycle, SasParams, SasState, SasStatus
from sas_service.core.highs_reference import solve_with_highs
from sas_service.core.lp import LpStatus
from sas_stack.config import load_scenario
from sas_stack.run.simulate import initial_state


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


def run_core(model, scenario, params=None, references=None, q_start=None):
    """SasCycle over a whole trajectory, every command judged by the controller's checks."""
    params = params or scenario.params
    planner = CartesianPlanner(scenario.planner)
    references = references or [planner.reference(k) for k in range(planner.n_ticks)]
    q0 = initial_state(model, scenario, references[0]) if q_start is None else q_start
    cycle = SasCycle(model, params)
    state = SasState.initial(q0)
    checker = CommandChecker(model.lower, model.upper, params.joint_bounds, params.dt)
    checker.reset(q0)
    outs = []
    for ref in references:
        out, state = cycle.step(state, ref)
        c = out.command
        reason = checker.check(ref.tick, c.q, c.qd, c.qdd)
        assert reason is None, (out.status, reason.message)
        outs.append(out)
    return outs


def test_infeasible_nominal_relaxes_then_stops_in_a_controlled_way(model):
    scenario = load_scenario("paper-test1")
    params = dataclasses.replace(scenario.params, joint_bounds=JointBounds.symmetric(3.0, 100.0))
    outs = run_core(model, scenario, params)  # every command passes the controller's checks
    statuses = [o.status for o in outs]
    assert SasStatus.LP_RELAXED in statuses  # the relaxation raises the alarm first
    first_stop = statuses.index(SasStatus.BOUND_STOP)
    halt = outs[first_stop].halt
    assert halt.kind == "bound_stop" and halt.joint in (4, 6) and abs(halt.bound) == 3.0
    assert f"at tick {first_stop}" in halt.message
    after = statuses[first_stop + 1 :]
    assert set(after) <= {SasStatus.STOPPING, SasStatus.STOPPED} and after[-1] is SasStatus.STOPPED
    assert np.all(outs[-1].command.qd == 0) and all(o.halt == halt for o in outs[first_stop:])
    assert all(o.status.stops and o.alarm for o in outs[first_stop:])


def test_unreachable_reference_is_a_controlled_stop(model):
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
    assert (
        out.status is SasStatus.IK_FAILED
        and out.alarm
        and "out of the arm's reach" in (out.halt.message)
    )
    np.testing.assert_array_equal(out.command.q, state.q_command)  # at rest: it holds
    np.testing.assert_array_equal(out.command.qd, np.zeros(6))
    out, _ = cycle.step(new_state, ref)
    assert out.status is SasStatus.STOPPED


def test_wrist_range_on_the_branch_is_a_status_and_a_controlled_stop(model):
    """The line below p̄ from the q5+ start (no pre-flight): q4 nears its range, no flip."""
    scenario = load_scenario("paper-test1")
    spec = dataclasses.replace(
        scenario.planner,
        path=Polyline.through([[0.65, 0.83, 1.05], [-0.2, 0.83, 1.05]]),
    )
    scenario = dataclasses.replace(scenario, planner=spec)
    for enabled in (True, False):
        params = scenario.params
        planner = CartesianPlanner(scenario.planner)
        refs = [planner.reference(k) for k in range(planner.n_ticks)]
        q0 = initial_state(model, scenario, refs[0])
        cycle = SasCycle(model, params, enabled=enabled)
        state = SasState.initial(q0)
        checker = CommandChecker(model.lower, model.upper, params.joint_bounds, params.dt)
        checker.reset(q0)
        statuses, qs = [], []
        for ref in refs:
            out, state = cycle.step(state, ref)
            reason = checker.check(ref.tick, out.command.q, out.command.qd, out.command.qdd)
            statuses.append(out.status)
            qs.append(out.command.q)
            if reason is not None:  # SAS off: the nominal motion breaks the bounds first
                assert not enabled and reason.quantity in ("velocity", "acceleration")
                break
        qs = np.array(qs)
        assert np.all(np.sign(qs[:, 4]) == np.sign(q0[4]))  # q5 never changes sign
        assert np.abs(np.diff(qs, axis=0)).max() < 10.0 * 0.002 * 1.01  # never a jump
        if enabled:
            lost = statuses.index(SasStatus.RANGE_STOP)  # stops before q4 reaches its range
            assert state.halt.joint == 4 and state.halt.bound == pytest.approx(model.upper[3])
            assert "front/up/q5+" in state.halt.message
            assert statuses[-1] is SasStatus.STOPPED and lost > 800
            assert qs[:, 3].max() <= model.upper[3]


def test_a_jump_of_the_solution_is_a_status_not_a_command(model):
    """A reference that turns the tool by π about its axis between two ticks."""
    scenario = load_scenario("paper-test1")
    planner = CartesianPlanner(scenario.planner)
    ref0 = planner.reference(0)
    cycle = SasCycle(model, scenario.params)
    state = SasState.initial(initial_state(model, scenario, ref0))
    out, state = cycle.step(state, ref0)
    flipped = dataclasses.replace(
        ref0, tick=1, t=0.002, oRtool=ref0.oRtool @ rpy_to_matrix([0, 0, np.pi])
    )
    out, state = cycle.step(state, flipped)
    assert out.status is SasStatus.IK_DISCONTINUOUS and out.halt.joint == 6
    np.testing.assert_array_equal(out.command.qd, np.zeros(6))


def test_sas_off_is_plain_inverse_kinematics(model):
    scenario = load_scenario("paper-test1")
    planner = CartesianPlanner(scenario.planner)
    cycle = SasCycle(model, scenario.params, enabled=False)
    state = SasState.initial(initial_state(model, scenario, planner.reference(0)))
    for tick in range(planner.n_ticks):
        ref = planner.reference(tick)
        out, state = cycle.step(state, ref)
        assert np.all(out.phi == 0) and out.lp_status is None and out.status is SasStatus.OK
        if tick % 50 == 0:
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


def test_singular_jacobian_is_a_controlled_stop_not_an_exception(model):
    """A pose whose tool Jacobian is singular (q5 = 0, the SAS off) stops; it never raises."""
    q_singular = np.radians([36.0, 0.0, -4.0, 93.0, 0.0, -95.0])
    position, o_r_tool = model.forward(q_singular)
    cycle = SasCycle(model, SasParams(), enabled=False)
    state = SasState.initial(q_singular)
    ref = CartesianReference(
        tick=0,
        t=0.0,
        position_tool_in_base=position,
        velocity_tool_in_base=[0.1, 0, 0],
        acceleration_tool_in_base=[0, 0, 0],
        oRtool=o_r_tool,
        angular_velocity=[0, 0, 0],
        angular_acceleration=[0, 0, 0],
    )
    out, new_state = cycle.step(state, ref)
    assert out.status is SasStatus.SINGULAR and out.status.stops and out.alarm
    assert out.halt.kind == "singular" and "Jacobian is singular" in out.halt.message
    np.testing.assert_array_equal(out.command.qd, np.zeros(6))  # at rest: it holds
    out, _ = cycle.step(new_state, ref)
    assert out.status is SasStatus.STOPPED


def test_every_stop_status_is_a_wire_stop_kind_and_the_reverse():
    """The cycle's stop statuses, the wire's stop kinds (alarms, monitor) and the recorder agree."""
    from sas_base.alarm_sources import SAS_STOP_KINDS
    from sas_base.wire import SAS_STATUS_CODES

    starting = {s.value for s in SasStatus if s.stops} - {"stopping", "stopped"}
    assert starting == set(SAS_STOP_KINDS)
    assert {s.value for s in SasStatus} == set(SAS_STATUS_CODES)
    assert SasStatus.SINGULAR.stops and not SasStatus.LP_RELAXED.stops
