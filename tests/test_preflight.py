"""Pre-flight: the path on the start configuration's IK branch, and the alternatives."""

import dataclasses

import numpy as np
import pytest

from planner.path import Polyline
from sas_stack.config import load_scenario
from sas_stack.run.preflight import StartPoseError, preflight
from sas_stack.run.simulate import references_of


def line(z, branch="seed"):
    scenario = load_scenario("paper-test1")
    spec = dataclasses.replace(
        scenario.planner, path=Polyline.through([[0.65, 0.83, z], [-0.2, 0.83, z]])
    )
    return dataclasses.replace(scenario, planner=spec, branch=branch)


def test_paper_test1_is_feasible_on_its_configured_branch(model):
    scenario = line(1.12)
    check = preflight(model, references_of(scenario), scenario.initial_q)
    assert check.ok and check.chosen is check.configured and check.alternatives == []
    assert check.chosen.branch.name == "front/up/q5+"


@pytest.mark.parametrize("z", [1.05, 1.06, 1.07])
def test_lines_below_the_singular_point_need_the_other_wrist(model, z):
    scenario = line(z)
    refs = references_of(scenario)
    check = preflight(model, refs, scenario.initial_q)
    assert not check.ok and check.chosen is None
    problem = check.configured.problem
    assert problem.joint == 4 and problem.bound == pytest.approx(model.upper[3])
    feasible = [c.branch.name for c in check.alternatives if c.ok]
    assert feasible == ["front/up/q5-"]
    assert 'branch = "front/up/q5-"' in check.reason.message
    auto = preflight(model, refs, scenario.initial_q, "auto")
    assert auto.ok and auto.chosen.branch.name == "front/up/q5-"
    named = preflight(model, refs, scenario.initial_q, "front/up/q5-")
    assert named.ok and np.array_equal(named.chosen.q_start, auto.chosen.q_start)


def test_a_branch_the_start_pose_does_not_have_is_bad_input(model):
    scenario = line(1.12)
    with pytest.raises(StartPoseError, match="no solution on branch front/down/q5\\+"):
        preflight(model, references_of(scenario), scenario.initial_q, "front/down/q5+")


@pytest.mark.parametrize(("offset_mm", "refused"), [(0.0, True), (0.01, True), (0.1, False)])
@pytest.mark.parametrize("end", ["start", "end"])
def test_a_path_that_starts_or_ends_on_the_singular_locus_is_refused(
    model, offset_mm, refused, end
):
    p_bar = np.array([0.0, 0.83, 1.077])
    direction = np.array([-1.0, 0.0, -0.3]) / np.linalg.norm([-1.0, 0.0, -0.3])
    normal = np.cross(direction, [0.0, 1.0, 0.0])
    near = p_bar + offset_mm * 1e-3 * normal / np.linalg.norm(normal)
    points = [near, near + 0.3 * direction] if end == "start" else [near - 0.3 * direction, near]
    scenario = load_scenario("paper-test1")
    spec = dataclasses.replace(scenario.planner, path=Polyline.through([list(p) for p in points]))
    scenario = dataclasses.replace(scenario, planner=spec, branch="auto")
    check = preflight(model, references_of(scenario), scenario.initial_q, "auto")
    assert check.ok is not refused
    if refused:
        message = check.reason.message
        assert f"the path {end}s on the wrist's singular locus" in message and "\n" not in message
        assert check.reason.joint == 5
