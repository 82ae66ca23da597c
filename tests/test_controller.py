"""The emulated controller's checks (pure) and the PyBullet servo loop."""

import numpy as np

from robot_sim.controller import CommandChecker, DeadlineCounter
from robot_sim.emulator import SmartSixEmulator, connect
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


def test_deadline_counter_stops_after_ten_consecutive_misses():
    d = DeadlineCounter()
    assert not any(d.on_tick(False) for _ in range(9))
    assert not d.on_tick(True)  # one command resets the count
    assert not any(d.on_tick(False) for _ in range(9))
    assert d.on_tick(False) and d.total == 19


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
