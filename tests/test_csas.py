"""The CSAS-like baseline (``sas_stack.lab.csas``): a wrist point-to-point, the arm on the path."""

import dataclasses

import numpy as np
import pytest

from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.rotations import rotation_angle
from sas_stack.lab import csas, paper, scan, table1
from sas_stack.run.simulate import references_of, run_preflight


@pytest.fixture(scope="module")
def model():
    return RobotModel(urdf_path())


def _line(line: str, speed: float = 0.4, bounds: str = "B1"):
    scan._init_worker("paper-test1", paper.BRANCH)
    scenario = scan.scenario_of(scan._WORKER["base"], table1._case(0, line, speed, bounds, "csas"))
    return dataclasses.replace(scenario, branch=paper.BRANCH)


@pytest.mark.parametrize("line", ["vertical", "horizontal"])
@pytest.mark.parametrize("end", csas.END_CHOICES)
def test_the_tool_stays_on_the_path_and_ends_in_the_assigned_orientation(model, line, end):
    scenario = _line(line)
    references = references_of(scenario)
    check = run_preflight(model, scenario, references)
    q_start = (check.chosen or check.configured).q_start
    trajectory = csas.csas_trajectory(model, references, q_start, end)
    assert trajectory is not None
    # every commanded q puts the tool on the path (FK, independently of the Newton residual)
    for q, ref in zip(trajectory.q[::25], references[::25], strict=True):
        position, _ = model.forward(q)
        assert np.linalg.norm(position - ref.position_tool_in_base) < 1e-9
    assert np.max(trajectory.position_error) < 1e-9
    # start and end: the assigned orientation (the deviation is only in between)
    for q, ref in ((trajectory.q[0], references[0]), (trajectory.q[-1], references[-1])):
        _, rotation = model.forward(q)
        assert rotation_angle(ref.oRtool.T @ rotation) < 1e-6
    assert np.allclose(trajectory.q[-1][3:], trajectory.q_end[3:])
    assert np.max(np.abs(trajectory.phi)) > np.radians(0.1)  # it does change the orientation
    # the wrist joints move along one straight segment of joint space (point to point)
    sigma = csas.path_progress(references)
    wrist = trajectory.q[:, 3:]
    expected = q_start[3:] + np.outer(sigma, trajectory.q_end[3:] - q_start[3:])
    assert np.allclose(wrist, expected, atol=1e-12)
    assert np.all(np.diff(sigma) >= 0) and sigma[0] == 0 and sigma[-1] == 1


def test_the_nearest_end_moves_the_wrist_least(model):
    scenario = _line("horizontal")
    references = references_of(scenario)
    q_start = run_preflight(model, scenario, references).chosen.q_start
    nearest = csas.nearest_end_wrist(model, references[-1], q_start)
    continuous = csas.continuous_end(model, references, q_start)
    move = lambda q: np.max(np.abs(q[3:] - q_start[3:]))  # noqa: E731
    assert move(nearest) <= move(continuous)
    # both solve the end pose
    for q in (nearest, continuous):
        position, rotation = model.forward(q)
        assert np.linalg.norm(position - references[-1].position_tool_in_base) < 1e-9
        assert rotation_angle(references[-1].oRtool.T @ rotation) < 1e-9


def test_a_run_is_judged_by_the_controllers_checks_and_the_independent_one(model):
    scan._init_worker("paper-test1", paper.BRANCH)
    for line in ("vertical", "horizontal"):
        row = scan.run_case(table1._case(0, line, 0.4, "B2", "csas"))
        assert row["verdict"] == "held" and row["independent_ok"] is True
        assert row["max_deviation_deg"] > 0.1
    # with bounds so tight that the wrist's own point-to-point breaks them, it is refused
    scenario = _line("horizontal")
    limits = dataclasses.replace(
        scenario.params.joint_bounds,
        qdd_lower=np.full(6, -0.5),
        qdd_upper=np.full(6, 0.5),
    )
    strict = dataclasses.replace(
        scenario, params=dataclasses.replace(scenario.params, joint_bounds=limits)
    )
    result = csas.simulate_csas(strict, model)
    assert not result.verdict.held and result.verdict.reason.kind == "violation"


def test_a_bad_end_choice_is_a_programmer_error(model):
    scenario = _line("vertical")
    references = references_of(scenario)
    with pytest.raises(ValueError, match="end: one of"):
        csas.csas_trajectory(model, references, np.zeros(6), "farthest")
