"""The compiled look-ahead (sas_service.core.look_ahead) against its Python reference."""

import dataclasses

import numpy as np
import pytest
from stack_helpers import line_scenario

from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference
from sas_base.rotations import rpy_to_matrix
from sas_service.core.cycle import SasCycle, SasState
from sas_service.core.detector import singularity_alarm
from sas_service.core.look_ahead_reference import LookAheadReference
from sas_service.core.time_scaling import TimeScalingParams
from sas_stack.config import load_scenario
from sas_stack.run.simulate import references_of, run_preflight

HORIZONTAL_B2 = line_scenario(
    (0.65, 0.83, 1.0805), (-0.2, 0.83, 1.0805), 0.4, "B2", "Table I, 11-B2, 3.5 mm above p-bar"
)
PREVIEW = "[sas.modifier]\npreview = [25, 50, 75, 100, 125, 150, 175, 200, 225, 250]\n"


@pytest.fixture(scope="module")
def model():
    return RobotModel(urdf_path())


def _inputs(cycle, state, ref, preview):
    """What the cycle's look-ahead sees at this tick: q_nom, the SD, the branch."""
    branch = state.branch or cycle.model.branch_of(state.q_command)
    nominal = cycle.ik(ref.position_tool_in_base, ref.oRtool, state.q_nominal, branch, False)
    q5_dot = 0.0 if state.first else (nominal.q[4] - state.q_nominal[4]) / cycle.params.dt
    sd = singularity_alarm(nominal.q[4], q5_dot, cycle.params.detector)
    return nominal.q, bool(sd), branch


def _both(cycle, ref, later, q_nom, sd, branch, s_now):
    horizon = np.array([ref.values(), *[r.values() for r in later]])
    ticks = np.array([s_now, *[r.tick for r in later]], dtype=float)
    compiled = cycle._look_ahead(horizon, ticks, q_nom, s_now, sd, branch)
    reference = LookAheadReference(cycle.model, cycle.params).look_ahead(
        ref, later, q_nom, branch, sd, s_now
    )
    return compiled, reference


def _agree(compiled, reference):
    if reference is None:
        return compiled is None
    return compiled is not None and np.allclose(compiled, reference, rtol=0, atol=1e-12)


def _variants(params):
    """The default look-ahead, and every switch of the search flipped."""
    mod = params.modifier
    yield params
    yield dataclasses.replace(params, modifier=dataclasses.replace(mod, continuous=False))
    yield dataclasses.replace(params, modifier=dataclasses.replace(mod, need="speed", levels=3))
    hybrid = TimeScalingParams(enabled=True, max_deviation_deg=3.0)
    yield dataclasses.replace(params, time_scaling=hybrid)


def _run(model, scenario, params, visit):
    """Step the cycle along the scenario's path; ``visit(cycle, ref, later, q_nom, sd, branch)``
    at every tick, before the cycle runs it, up to a controlled stop if there is one."""
    references = references_of(scenario)
    check = run_preflight(model, scenario, references)
    cycle = SasCycle(model, params)
    state = SasState.initial((check.chosen or check.configured).q_start)
    by_tick = {r.tick: r for r in references}
    last = references[-1].tick
    for ref in references:
        later = [by_tick[t] for t in params.modifier.preview_ticks(ref.tick, last)]
        if later:
            q_nom, sd, branch = _inputs(cycle, state, ref, later)
            visit(cycle, ref, later, q_nom, sd, branch)
        out, state = cycle.step(state, ref, later)
        if out.status.stops:  # a variant may not hold the path: compared up to its stop
            return


@pytest.mark.parametrize("path", ["paper-test1", "11-B2"])
def test_the_compiled_look_ahead_chooses_the_references_phi_hat_at_every_tick(
    model, tmp_path, path
):
    """Along the paper's test 1 and Table I's 11-B2, every tick, with four parameter sets."""
    if path == "11-B2":
        (tmp_path / "b2.toml").write_text(HORIZONTAL_B2 + PREVIEW)
        path = str(tmp_path / "b2.toml")
    scenario = load_scenario(path)
    for params in _variants(scenario.params):
        chosen, ticks = [], []

        def visit(cycle, ref, later, q_nom, sd, branch, ticks=ticks, chosen=chosen):
            compiled, reference = _both(cycle, ref, later, q_nom, sd, branch, float(ref.tick))
            assert _agree(compiled, reference), (ref.tick, compiled, reference)
            ticks.append(ref.tick)
            chosen.append(reference is not None)

        _run(model, scenario, params, visit)
        assert len(ticks) > 500 and sum(chosen) > 100, (len(ticks), sum(chosen))


def test_the_compiled_look_ahead_agrees_on_random_horizons(model):
    """Seeded draws: paper-test1's horizons turned and shifted at random, on the path's time
    line and between its ticks (as the hybrid plays it), SD up or down."""
    scenario = load_scenario("paper-test1")
    rng = np.random.default_rng(25)
    draws = {"n": 0, "chosen": 0}

    def visit(cycle, ref, later, q_nom, sd, branch):
        if ref.tick % 3:
            return
        turn = rpy_to_matrix(rng.normal(0.0, 0.05, 3))
        shift = rng.normal(0.0, 0.01, 3)  # [m]
        moved = [
            CartesianReference.from_checked_values(
                r.tick,
                r.t,
                (
                    *(r.position_tool_in_base + shift),
                    *r.values()[3:9],
                    *(r.oRtool @ turn).ravel(),
                    *r.values()[18:24],
                ),
            )
            for r in (ref, *later)
        ]
        s_now = ref.tick - rng.uniform(0.0, 0.9)
        sd = bool(rng.integers(2))
        compiled, reference = _both(cycle, moved[0], moved[1:], q_nom, sd, branch, s_now)
        assert _agree(compiled, reference), (ref.tick, compiled, reference)
        draws["n"] += 1
        draws["chosen"] += reference is not None

    _run(model, scenario, scenario.params, visit)
    assert draws["n"] > 300 and draws["chosen"] > 50, draws


def test_joint_4_turns_the_nominal_way_round_on_a_line_through_the_singular_point(model):
    """Line 12 of ``scan random --seed 3 --distance-mm 0,0.5`` (B2, 0.31 m/s, 0.0098 mm from
    p̄): the nominal joint 4 turns -175° past p̄; the look-ahead's deviation used to turn it
    the other way, +157°, and the line ended in a joint-4 range stop at +210°."""
    from sas_stack.lab import scan
    from sas_stack.run.simulate import simulate

    scan._init_worker("paper-test1", "auto")
    case = scan.ScanCase(
        0,
        "random",
        (0.204661, 0.830528, 0.933426),
        (-0.204670, 0.829484, 1.220562),
        0.3111,
        "B2",
        "on",
        0.0098e-3,
    )
    scenario = scan.scenario_of(scan._WORKER["base"], case)
    commands = []
    result = simulate(scenario, model, observers=[lambda ref, out: commands.append(out.command.q)])
    assert result.verdict.held, result.verdict.line()
    q4 = np.degrees(np.array(commands)[:, 3])
    assert q4.max() < 120.0 and q4.min() > -80.0  # the nominal's span: -65° ... +115°
