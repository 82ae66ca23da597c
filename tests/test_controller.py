"""The emulated controller's checks (pure) and the PyBullet servo loop."""

import numpy as np
import pytest

from robot_sim.core.controller import CommandChecker, DeadlineCounter, deadline_policy, extrapolate
from robot_sim.core.emulator import SmartSixEmulator, connect
from sas_base.config import urdf_path
from sas_base.joint_bounds import JointBounds

DT = 0.002


def checker(model):
    c = CommandChecker(model.lower, model.upper, JointBounds.symmetric(10, 100), DT)
    c.reset(np.zeros(6))
    return c


def test_commands_within_bounds_pass(model):
    c = checker(model)
    for k in range(1, 200):  # from rest at 50 rad/s² up to 0.4 rad/s², positions consistent
        t = k * DT
        q, qd, qdd = 25.0 * t * t * np.ones(6), 50.0 * t * np.ones(6), 50.0 * np.ones(6)
        if qd[0] > 9.0:
            break
        assert c.check(k, q, qd, qdd) is None


def test_each_kind_of_violation_names_joint_value_and_bound(model):
    c = checker(model)
    reason = c.check(3, np.zeros(6), np.array([0, 0, 0, 10.5, 0, 0]), np.zeros(6))
    assert (reason.joint, reason.quantity, reason.bound, reason.tick) == (4, "velocity", 10.0, 3)
    assert "joint 4 velocity +10.5000" in reason.message
    c = checker(model)
    reason = c.check(0, np.zeros(6), np.zeros(6), np.array([0, 0, 0, 0, 0, -101.0]))
    assert (reason.joint, reason.quantity, reason.bound) == (6, "acceleration", -100.0)
    c = checker(model)  # a position jump: its backward difference is too fast
    reason = c.check(0, np.array([0, 0.1, 0, 0, 0, 0]), np.zeros(6), np.zeros(6))
    assert (reason.joint, reason.quantity) == (2, "velocity (difference)")
    c = checker(model)
    reason = c.check(0, np.array([0, 0, 0, 0, 3.0, 0]), np.zeros(6), np.zeros(6))
    assert (reason.joint, reason.quantity) == (5, "position")


def test_franka_policy_stops_after_twenty_consecutive_misses_and_says_so():
    d = DeadlineCounter(deadline_policy("franka"), DT)
    assert not any(d.on_tick(False) for _ in range(19))
    assert d.on_tick(True) is None  # one command resets the count
    assert not any(d.on_tick(False) for _ in range(19))
    reason = d.on_tick(False)
    assert reason is not None and "policy franka" in reason and d.total == 39


def test_strict_policy_stops_on_the_first_miss():
    d = DeadlineCounter(deadline_policy("strict"), DT)
    assert "policy strict" in d.on_tick(False)


def test_ur_policy_stops_after_20_ms_without_command_at_any_rate():
    for dt in (0.002, 0.001, 0.004):
        d = DeadlineCounter(deadline_policy("ur"), dt)
        ticks = [d.on_tick(False) for _ in range(round(0.02 / dt))]
        assert all(r is None for r in ticks[:-1]) and "policy ur" in ticks[-1]


def test_rsi_policy_counts_late_commands_in_all_not_in_a_row():
    d = DeadlineCounter(deadline_policy("rsi"), DT)
    for _ in range(99):
        assert d.on_tick(False) is None
        assert d.on_tick(True) is None
    assert "100 late commands in all: policy rsi" in d.on_tick(False)


def test_unknown_policy_names_the_allowed_ones():
    with pytest.raises(ValueError, match=r"allowed: \['franka', 'rsi', 'strict', 'ur'\]"):
        deadline_policy("kuka")


def test_extrapolations_keep_the_last_command_smooth():
    q, qd, qdd = np.ones(6), np.full(6, 2.0), np.full(6, 4.0)
    qa, qda, qdda = extrapolate((q, qd, qdd), "acceleration", DT)
    assert np.allclose(qa, q + qd * DT + 0.5 * qdd * DT**2) and np.allclose(qda, qd + qdd * DT)
    qv, qdv, qddv = extrapolate((q, qd, qdd), "velocity", DT)
    assert np.allclose(qv, q + qd * DT) and np.allclose(qdv, qd) and not qddv.any()


def test_servo_loop_lags_and_tracks(model):
    emulator = SmartSixEmulator(connect(), urdf_path(), dt=DT, substeps=2)
    q0 = np.radians([36.0, 0.0, -4.0, 93.0, 54.0, -95.0])
    emulator.reset(q0)
    errors = []
    for k in range(500):
        t = k * DT
        q = q0 + 0.2 * np.sin(3 * t)
        qd = 0.6 * np.cos(3 * t) * np.ones(6)
        qdd = -1.8 * np.sin(3 * t) * np.ones(6)
        emulator.step(q, qd, qdd)
        measured, _ = emulator.measured()
        errors.append(np.abs(measured - (q0 + 0.2 * np.sin(3 * (t + DT)))).max())
    # it lags a little, as a real servo loop does, and settles after the start transient
    assert 0 < max(errors[250:]) < 1e-3 and max(errors) < 1e-2


def test_measured_joints_are_pybullets_after_every_step_and_reset(model):
    client = connect()
    emulator = SmartSixEmulator(client, urdf_path(), dt=DT, substeps=2)
    rng = np.random.default_rng(8)
    q0 = np.radians([36.0, 0.0, -4.0, 93.0, 54.0, -95.0])
    emulator.reset(q0)
    for k in range(200):
        if k == 120:
            q0 = q0 + 0.1
            emulator.reset(q0)  # a reset is seen at once, too
        q, qd = emulator.measured_lists()
        states = client.getJointStates(emulator.body, emulator.joints)
        assert q == [s[0] for s in states] and qd == [s[1] for s in states]
        emulator.step(q0 + 0.01 * rng.normal(size=6), rng.normal(size=6), rng.normal(size=6))
