"""Kinematics: pinocchio's Jacobian and J̇q̇ against finite differences; IK round trips."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from sas_base.errors import ModelError
from sas_base.kinematics import Branch, IkStatus, RobotModel
from sas_base.rotations import rpy_to_matrix


def random_q(model, rng, n):
    return rng.uniform(model.lower, model.upper, size=(n, 6))


def test_jacobian_matches_finite_differences(model, rng):
    h = 1e-6
    for q in random_q(model, rng, 1000):
        jac = model.jacobian(q)
        fd = np.empty((6, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            p1, r1 = model.forward(q + dq)
            p0, r0 = model.forward(q - dq)
            fd[:3, i] = (p1 - p0) / (2 * h)
            fd[3:, i] = pin.log3(r1 @ r0.T) / (2 * h)
        np.testing.assert_allclose(jac, fd, atol=1e-6)


def test_jacobian_and_bias_are_not_views_of_the_model_data(model, rng):
    """The cycle keeps J and J̇q̇ across later pinocchio calls: they must not change under it."""
    q, qd = random_q(model, rng, 2), rng.uniform(-3, 3, 6)
    jac, bias = model.jacobian(q[0]), model.jacobian_dot_qd(q[0], qd)
    kept_jac, kept_bias = jac.copy(), bias.copy()
    model.jacobian(q[1])
    model.jacobian_dot_qd(q[1], -qd)
    model.forward(q[1])
    np.testing.assert_array_equal(jac, kept_jac)
    np.testing.assert_array_equal(bias, kept_bias)


def test_jacobian_dot_qd_matches_finite_differences(model, rng):
    h = 1e-6
    for q in random_q(model, rng, 300):
        qd = rng.uniform(-3, 3, 6)
        fd = (model.jacobian(q + h * qd) - model.jacobian(q - h * qd)) @ qd / (2 * h)
        np.testing.assert_allclose(model.jacobian_dot_qd(q, qd), fd, atol=1e-5)


def test_ik_round_trip(model, rng):
    for q in random_q(model, rng, 1500):
        if abs(q[4]) < 1e-3:
            continue
        position, rotation = model.forward(q)
        result = model.inverse(position, rotation, q)
        assert result.ok
        np.testing.assert_allclose(result.q, q, atol=1e-7)


def test_ik_picks_the_branch_nearest_the_previous_configuration(model, rng):
    """From a nearby seed the IK returns the continuation, including multi-turn joint 6."""
    for q in random_q(model, rng, 300):
        if abs(q[4]) < 0.05:
            continue
        q_next = q + rng.uniform(-0.01, 0.01, 6)
        q_next = np.clip(q_next, model.lower, model.upper)
        position, rotation = model.forward(q_next)
        result = model.inverse(position, rotation, q)
        assert result.ok
        np.testing.assert_allclose(result.q, q_next, atol=1e-7)


def test_ik_unreachable_is_a_status(model):
    result = model.inverse(np.array([3.0, 0.0, 1.0]), np.eye(3), np.zeros(6))
    assert result.status is IkStatus.UNREACHABLE
    assert not result.ok


def test_ik_joint_limit_is_a_status(model):
    # a wrist bend of 150 deg is reachable geometrically but beyond J5's ±130 deg
    q = np.radians([0.0, 10.0, 0.0, 0.0, 150.0, 0.0])
    position, rotation = model.forward(q)
    result = model.inverse(position, rotation, np.zeros(6))
    assert result.status is IkStatus.JOINT_LIMIT


def test_wrist_bend_matches_ik(model, rng):
    q = np.radians([60.0, -20.0, -20.0, 80.0, 20.0, -80.0])
    position, rotation = model.forward(q)
    rotations = rotation @ np.array([rpy_to_matrix(rng.uniform(-0.05, 0.05, 3)) for _ in range(27)])
    centers = position + rotations @ model.wrist_center_in_tool
    bend = model.wrist_bend(centers, rotations @ model.flange_axis_in_tool, q)
    for r, b in zip(rotations, bend, strict=True):
        assert abs(abs(model.inverse(position, r, q).q[4]) - b) < 1e-9


def test_missing_urdf_is_a_model_error(tmp_path):
    with pytest.raises(ModelError, match="no URDF"):
        RobotModel(tmp_path / "nothing.urdf")


def test_other_structure_is_rejected(tmp_path):
    text = Path(__file__).parents[1].joinpath("config", "smart_six.urdf").read_text()
    joint_5 = '<axis xyz="0 1 0"/>\n    <limit lower="-2.268928"'
    assert joint_5 in text
    text = text.replace(joint_5, joint_5.replace("0 1 0", "1 0 0"))  # J5 about x: no wrist
    path = tmp_path / "other.urdf"
    path.write_text(text)
    with pytest.raises(ModelError, match="spherical-wrist"):
        RobotModel(path)


def test_wrong_joint_names_are_rejected(tmp_path):
    text = Path(__file__).parents[1].joinpath("config", "smart_six.urdf").read_text()
    path = tmp_path / "renamed.urdf"
    path.write_text(text.replace('"joint_6"', '"wrist_roll"'))
    with pytest.raises(ModelError, match="joint_1"):
        RobotModel(path)


def test_ik_on_branch_round_trip_and_never_changes_branch(model, rng):
    for q in random_q(model, rng, 1500):
        if abs(q[4]) < 1e-3:
            continue
        position, rotation = model.forward(q)
        branch = model.branch_of(q)
        result = model.inverse_on_branch(position, rotation, q + rng.normal(0, 0.01, 6), branch)
        assert result.ok
        np.testing.assert_allclose(result.q, q, atol=1e-7)
        for other in Branch.every():  # any branch asked: that branch or a status, never another
            r = model.inverse_on_branch(position, rotation, q, other, check_ranges=False)
            if r.status is not IkStatus.UNREACHABLE:
                assert model.branch_of(r.q) == other
                p, rot = model.forward(r.q)
                np.testing.assert_allclose(p, position, atol=1e-9)
                np.testing.assert_allclose(rot, rotation, atol=1e-9)


def test_ik_on_branch_reports_the_joint_out_of_range_instead_of_switching(model):
    q = np.radians([36.0, 0.0, -4.0, 205.0, 54.0, -95.0])  # q4 near its +210 deg limit
    branch = model.branch_of(q)
    position, rotation = model.forward(q)
    # the pose with q4 pushed 10 deg further: on this branch q4 is beyond its range
    q_far = q.copy()
    q_far[3] = np.radians(215.0)
    p_far, r_far = model.forward(q_far)
    result = model.inverse_on_branch(p_far, r_far, q, branch)
    assert result.status is IkStatus.JOINT_LIMIT and result.joint == 4
    assert result.q[3] == pytest.approx(np.radians(215.0))  # not the turn at -145 deg
    assert model.limit_beyond(4, result.q[3]) == model.upper[3]
    assert model.inverse_on_branch(position, rotation, q, branch).ok


def test_branch_names_round_trip():
    for branch in Branch.every():
        assert Branch.parse(branch.name) == branch
    assert len({b.name for b in Branch.every()}) == 8
    with pytest.raises(ValueError, match="front/up/q5\\+"):
        Branch.parse("front-up")


def test_configurations_are_every_start_solution(model):
    seed = np.radians([36.0, 0.0, -4.0, 93.0, 54.0, -95.0])
    position, rotation = model.forward(seed)
    configs = model.configurations(position, rotation, seed)
    np.testing.assert_allclose(configs[0], seed, atol=1e-9)  # nearest the seed first
    assert len({model.branch_of(c) for c in configs}) >= 2
    for c in configs:
        assert np.all(c >= model.lower) and np.all(c <= model.upper)
        p, rot = model.forward(c)
        np.testing.assert_allclose(p, position, atol=1e-9)
        np.testing.assert_allclose(rot, rotation, atol=1e-9)


def test_tool_position_is_forward_s_position_on_seeded_draws(model):
    rng = np.random.default_rng(5)
    for _ in range(50):
        q = rng.uniform(model.lower, model.upper)
        np.testing.assert_allclose(model.tool_position(q), model.forward(q)[0], atol=1e-12)
