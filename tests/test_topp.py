"""The time-optimal baseline (sas_stack.lab.topp): TOPP-RA on the nominal path."""

from __future__ import annotations

import numpy as np

from sas_base.config import load_bounds
from sas_stack.config import load_scenario, with_bounds
from sas_stack.lab.topp import ik_path, time_optimal
from sas_stack.run.simulate import references_of, run_preflight


def _start(model, scenario):
    check = run_preflight(model, scenario, references_of(scenario))
    return (check.chosen or check.configured).q_start


def test_the_law_keeps_the_bounds_at_the_controllers_sample_time(model):
    scenario = load_scenario("paper-test1")
    result = time_optimal(model, scenario, _start(model, scenario), grid=1500)
    assert result.status == "ok"
    assert result.duration > 0 and result.time_lost == result.duration - result.nominal_duration
    # sampled at dt and judged by backward differences: within the grid's error of the bounds
    assert result.max_qd_ratio < 1.01 and result.max_qdd_ratio < 1.01


def test_tighter_bounds_take_longer(model):
    scenario = load_scenario("paper-test1")
    q_start = _start(model, scenario)
    loose = time_optimal(model, scenario, q_start, grid=1500)
    tight = time_optimal(model, with_bounds(scenario, load_bounds("B2"), "B2"), q_start, grid=1500)
    assert tight.duration > loose.duration


def test_the_ik_path_follows_the_line_on_the_start_branch(model):
    scenario = load_scenario("paper-test1")
    q_start = _start(model, scenario)
    arcs, joints = ik_path(model, scenario, q_start, grid=200)
    assert arcs[0] == 0.0 and np.isclose(arcs[-1], scenario.planner.path.length)
    np.testing.assert_allclose(joints[0], q_start, atol=1e-9)
    start, end = scenario.planner.path.points
    for s, q in zip(arcs[::20], joints[::20], strict=True):
        p, _ = model.forward(q)
        np.testing.assert_allclose(
            p, start + s * (end - start) / np.linalg.norm(end - start), atol=1e-9
        )
    assert all(model.branch_of(q) == model.branch_of(q_start) for q in joints)
