"""EBE: any deviation inside the equivalent box keeps every joint inside its bounds."""

import math

import numpy as np
import pytest

from sas_base.errors import ParameterError
from sas_base.joint_bounds import JointBounds
from sas_base.rotations import rpy_rate_matrix, rpy_to_matrix
from sas_service.core.bounds import (
    EbeStatus,
    Objective,
    bound_terms,
    evaluate_bounds,
    joint_velocity_terms,
    range_velocity_limits,
    stopping_speed,
)

NOMINAL = rpy_to_matrix(np.array([math.pi / 2, 0.0, math.pi / 2]))
BOUNDS = JointBounds.symmetric(10.0, 100.0)


def terms_at(model, position, velocity, phi, phi_dot, bounds=BOUNDS):
    seed = np.radians([70.0, -25.0, -25.0, 80.0, 20.0, -80.0])
    q = model.inverse(position, NOMINAL @ rpy_to_matrix(phi), seed).q
    j_inv = np.linalg.inv(model.jacobian(q))
    a, qd_nom, qd = joint_velocity_terms(j_inv, NOMINAL, velocity, np.zeros(3), phi, phi_dot)
    terms = bound_terms(
        j_inv,
        model.jacobian_dot_qd(q, qd),
        NOMINAL,
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
        phi,
        phi_dot,
        a,
        qd_nom,
        qd,
        bounds,
    )
    return q, j_inv, terms


@pytest.mark.parametrize("objective", list(Objective))
def test_box_guarantees_joint_bounds(model, rng, objective):
    """Eqs. (3)-(4) imply (1)-(2): sample deviations in the box, compute joints directly."""
    position = np.array([0.1, 0.83, 1.12])
    velocity = np.array([-0.4, 0.0, 0.0])
    phi = np.array([0.02, 0.03, 0.0])
    phi_dot = np.array([0.1, -0.1, 0.0])
    q, j_inv, terms = terms_at(model, position, velocity, phi, phi_dot)
    result = evaluate_bounds(terms, 10.0, objective, None)
    assert result.status is EbeStatus.OK
    b = result.bounds
    assert np.all(b.velocity_lower <= 0) and np.all(b.velocity_upper >= 0)
    assert np.all(b.acceleration_lower <= 0) and np.all(b.acceleration_upper >= 0)
    t_matrix = rpy_rate_matrix(phi)
    for _ in range(500):
        phi_dot_s = rng.uniform(b.velocity_lower, b.velocity_upper)
        phi_ddot_s = rng.uniform(b.acceleration_lower, b.acceleration_upper)
        omega = NOMINAL @ t_matrix @ phi_dot_s
        qd = j_inv @ np.concatenate([velocity, omega])
        assert np.all(np.abs(qd) <= 10.0 + 1e-9)
        qdd = terms.qdd_bias + terms.A @ phi_ddot_s
        assert np.all(np.abs(qdd) <= 100.0 + 1e-9)


def test_half_widths_leave_room_on_both_sides(model):
    position = np.array([0.1, 0.83, 1.12])
    _, _, terms = terms_at(model, position, np.array([-0.4, 0, 0]), np.zeros(3), np.zeros(3))
    b = evaluate_bounds(terms, 10.0, Objective.HALF_WIDTHS, None).bounds
    room = np.concatenate([-b.velocity_lower[:2], b.velocity_upper[:2]])
    assert np.all(room > 0)


def test_nominal_infeasible_is_relaxed_not_raised(model):
    """The nominal motion alone breaks a bound: typed status and the safest box."""
    tight = JointBounds.symmetric(0.05, 100.0)  # the nominal needs more than 0.05 rad/s
    position = np.array([0.1, 0.83, 1.12])
    _, _, terms = terms_at(model, position, np.array([-0.4, 0, 0]), np.zeros(3), np.zeros(3), tight)
    assert not terms.nominal_feasible
    result = evaluate_bounds(terms, 10.0, Objective.HALF_WIDTHS, None)
    assert result.status is EbeStatus.RELAXED
    # the box never lets the deviation push a violated joint further the wrong way
    over = terms.qd_upper < 0
    for corner in np.array(np.meshgrid(*[[0, 1]] * 3)).T.reshape(-1, 3):
        phi_dot = np.where(corner, result.bounds.velocity_upper, result.bounds.velocity_lower)
        push = terms.A @ phi_dot
        assert np.all(push[over] <= 1e-9)


def test_joint_bounds_validation():
    with pytest.raises(ParameterError, match="qd_lower"):
        JointBounds(np.ones(6), np.ones(6), -np.ones(6), np.ones(6))
    with pytest.raises(ParameterError, match="6 finite"):
        JointBounds(-np.ones(5), np.ones(6), -np.ones(6), np.ones(6))


def test_stopping_velocity_stops_inside_the_distance_in_discrete_time(rng):
    dt = 0.002
    for _ in range(3000):
        distance = rng.uniform(-0.01, 1.0)
        decel = rng.uniform(1.0, 200.0)
        v = stopping_speed(distance, decel, dt)
        # the controller's view: q moves by v dt, then by (v - a dt) dt, ... down to rest
        position, velocity = 0.0, v
        while velocity > 0.0:
            position += velocity * dt
            velocity = max(velocity - decel * dt, 0.0)
        if distance > decel * dt * dt / 8:
            assert 0.0 < v and position <= distance + 1e-12
            # and it is not needlessly small: a little faster would not stop in time at all
            assert position >= distance - decel * dt * dt - v * dt
        else:
            assert v <= 0.0  # no room left: head back


def test_range_limits_tighten_only_near_the_ranges(model):
    bounds = JointBounds.symmetric(10.0, 100.0)
    middle = 0.5 * (model.lower + model.upper)
    lo, hi = range_velocity_limits(middle, model.lower, model.upper, bounds, 0.002)
    np.testing.assert_array_equal(lo, bounds.qd_lower)
    np.testing.assert_array_equal(hi, bounds.qd_upper)
    near = model.upper - 0.01  # 10 mrad below every upper limit
    lo, hi = range_velocity_limits(near, model.lower, model.upper, bounds, 0.002)
    assert np.all(hi < 1.5) and np.all(hi > 0.0)  # sqrt(2 * 100 * 0.01) = 1.41 rad/s
    np.testing.assert_array_equal(lo, bounds.qd_lower)  # moving away is not restricted


def test_box_keeps_every_joint_able_to_stop_in_its_range(model, rng):
    """With the range terms, no deviation in the box drives a joint near its limit too fast."""
    position = np.array([0.1, 0.83, 1.12])
    velocity = np.zeros(3)  # the tool at rest: only the deviation moves the wrist
    phi, phi_dot = np.array([0.02, 0.03, 0.0]), np.zeros(3)
    q, j_inv, _ = terms_at(model, position, velocity, phi, phi_dot)
    t_matrix = rpy_rate_matrix(phi)
    a, qd_nom, qd = joint_velocity_terms(j_inv, NOMINAL, velocity, np.zeros(3), phi, phi_dot)
    j_dot_qd = model.jacobian_dot_qd(q, qd)
    for joint in (3, 4, 5):  # the wrist: put each joint 2 mrad from both limits in turn
        upper, lower = model.upper.copy(), model.lower.copy()
        upper[joint], lower[joint] = q[joint] + 0.002, q[joint] - 0.002
        stop = stopping_speed(0.002, 100.0, 0.002)  # 0.53 rad/s
        fastest = {}
        for limits in (range_velocity_limits(q, lower, upper, BOUNDS, 0.002), None):
            zero = np.zeros(3)
            terms = bound_terms(
                j_inv,
                j_dot_qd,
                NOMINAL,
                zero,
                zero,
                zero,
                phi,
                phi_dot,
                a,
                qd_nom,
                qd,
                BOUNDS,
                limits,
            )
            result = evaluate_bounds(terms, 10.0, Objective.HALF_WIDTHS, None)
            assert result.status is EbeStatus.OK
            b = result.bounds
            corners = np.array(np.meshgrid(*[[0, 1]] * 3)).T.reshape(-1, 3)
            samples = [np.where(c, b.velocity_upper, b.velocity_lower) for c in corners]
            samples += [rng.uniform(b.velocity_lower, b.velocity_upper) for _ in range(200)]
            speeds = [abs((j_inv[:, 3:] @ NOMINAL @ t_matrix @ s)[joint]) for s in samples]
            fastest[limits is None] = max(speeds)
        assert fastest[False] <= stop + 1e-9  # with the range terms: it can always stop
        assert fastest[True] > stop  # without them the same box would not let it


def test_room_weights_follow_the_displacement_to_go_and_keep_a_floor():
    from sas_service.core.bounds import ROOM_FLOOR, room_weights

    zero = np.zeros(3)
    assert np.array_equal(room_weights(zero, zero, zero), np.ones(3))  # nothing to move
    w = room_weights(np.array([0.0, 0.1, 0.0]), zero, zero)  # the OM moves β alone
    assert w[1] == 1.0 and w[0] == w[2] == ROOM_FLOOR
    # unwinding: Φ̂ = 0 with Φ and Φ̇ on α and β, both get room in proportion
    w = room_weights(zero, np.array([0.05, 0.1, 0.0]), np.array([0.1, 0.0, 0.0]))
    assert w[1] == 1.0 and w[0] == pytest.approx((0.05 + 0.1 * 0.1) / 0.1) and w[2] == ROOM_FLOOR


def test_directed_box_still_guarantees_the_joint_bounds(model, rng):
    """Any weights only choose among safe boxes: sampled points of the directed box keep
    (17) and (22), and β, the component the OM moves, gets more room than with equal weights."""
    from sas_service.core.bounds import room_weights

    position = np.array([0.1, 0.83, 1.12])
    velocity = np.array([-0.4, 0.0, 0.0])
    phi, phi_dot = np.array([0.0, 0.03, 0.0]), np.zeros(3)
    _, j_inv, terms = terms_at(model, position, velocity, phi, phi_dot)
    weights = room_weights(np.array([0.0, 0.1, 0.0]), phi, phi_dot)
    directed = evaluate_bounds(terms, 10.0, Objective.DIRECTED, None, weights).bounds
    equal = evaluate_bounds(terms, 10.0, Objective.HALF_WIDTHS, None).bounds
    assert directed.acceleration_upper[1] > equal.acceleration_upper[1]
    for _ in range(500):
        phi_dot_s = rng.uniform(directed.velocity_lower, directed.velocity_upper)
        phi_ddot_s = rng.uniform(directed.acceleration_lower, directed.acceleration_upper)
        qd = j_inv @ np.concatenate([velocity, NOMINAL @ rpy_rate_matrix(phi) @ phi_dot_s])
        assert np.all(np.abs(qd) <= 10.0 + 1e-9)
        assert np.all(np.abs(terms.qdd_bias + terms.A @ phi_ddot_s) <= 100.0 + 1e-9)
