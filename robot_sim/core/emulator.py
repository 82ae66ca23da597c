"""PyBullet emulation of the Smart SiX joint servo loop.

A computed-torque joint controller (inverse-dynamics feedforward of the commanded
acceleration plus PD on the tracking error) runs at ``substeps`` per tick (1 kHz at the
default 2 ms tick), so the measured joints lag the command as a real arm's do. The PyBullet
client is passed in explicitly; nothing here touches global PyBullet state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from sas_base.kinematics import JOINT_NAMES
from sas_base.messages import Floats as _Floats
from sas_base.messages import float_list


class EmulatorError(Exception):
    """The emulator cannot start (URDF, PyBullet)."""


def connect(gui: bool = False) -> BulletClient:
    """A PyBullet client: DIRECT (headless) by default."""
    try:
        return BulletClient(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
    except pybullet.error as exc:
        raise EmulatorError(f"pybullet: cannot connect ({exc})") from None


class SmartSixEmulator:
    """The arm in a PyBullet world, driven by joint commands held over each tick.

    Args:
        client: PyBullet client.
        urdf_path: Robot model (the same URDF as pinocchio's).
        dt: Tick [s].
        substeps: Servo-loop steps per tick (>= 2 for 1 kHz at 2 ms).
        natural_frequency: Bandwidth of the tracking loop [rad/s].
    """

    def __init__(
        self,
        client: BulletClient,
        urdf_path: Path,
        dt: float = 0.002,
        substeps: int = 2,
        natural_frequency: float = 60.0,
    ) -> None:
        self.client, self.dt, self.substeps = client, dt, substeps
        client.resetSimulation()
        client.setGravity(0.0, 0.0, -9.81)
        client.setTimeStep(dt / substeps)
        try:
            self.body = client.loadURDF(
                str(urdf_path), useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE
            )
        except pybullet.error as exc:
            raise EmulatorError(f"pybullet: cannot load {urdf_path} ({exc})") from None
        names = {
            client.getJointInfo(self.body, i)[1].decode(): i
            for i in range(client.getNumJoints(self.body))
        }
        missing = [n for n in JOINT_NAMES if n not in names]
        if missing:
            raise EmulatorError(f"pybullet: {urdf_path} has no joints {missing}")
        self.joints = [names[n] for n in JOINT_NAMES]
        # free the joints from PyBullet's default velocity motors: torque control only
        client.setJointMotorControlArray(
            self.body, self.joints, pybullet.VELOCITY_CONTROL, forces=[0.0] * 6
        )
        self.kp = natural_frequency**2
        self.kd = 2.0 * natural_frequency
        # the client's functions, bound once: a BulletClient builds a new partial on every
        # attribute access (about half of a bare call's cost on a virtual machine)
        self._joint_states = client.getJointStates
        self._inverse_dynamics = client.calculateInverseDynamics
        self._motor_control = client.setJointMotorControlArray
        self._step_simulation = client.stepSimulation
        self._measured: tuple[list[float], list[float]] | None = None  # since the last step

    def reset(self, q: np.ndarray) -> None:
        """Place the arm at rest at ``q`` [rad]."""
        for joint, value in zip(self.joints, q, strict=True):
            self.client.resetJointState(self.body, joint, float(value), 0.0)
        self._measured = None

    def measured_lists(self) -> tuple[list[float], list[float]]:
        """Measured joint positions [rad] and velocities [rad/s], as six floats each.

        Read from PyBullet once per simulation step: the state published at a tick is the one
        the next tick's servo loop starts from (lists not to be modified).
        """
        if self._measured is None:
            states = self._joint_states(self.body, self.joints)
            self._measured = ([s[0] for s in states], [s[1] for s in states])
        return self._measured

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint positions [rad] and velocities [rad/s]."""
        q, qd = self.measured_lists()
        return np.array(q), np.array(qd)

    def step(self, q: _Floats, qd: _Floats, qdd: _Floats) -> None:
        """Track the command (q, q̇, q̈) held over one tick (arrays or lists of six floats).

        Inside the tick the reference is the command's second-order Taylor expansion. The
        servo law runs on plain floats: six joints are too few for NumPy's per-call cost.
        """
        h = self.dt / self.substeps
        kp, kd = self.kp, self.kd
        q_c, qd_c, qdd_c = float_list(q), float_list(qd), float_list(qdd)
        for i in range(self.substeps):
            tau = i * h
            q_meas, qd_meas = self.measured_lists()
            acc = [
                a + kp * (p + v * tau + 0.5 * a * tau * tau - pm) + kd * (v + a * tau - vm)
                for p, v, a, pm, vm in zip(q_c, qd_c, qdd_c, q_meas, qd_meas, strict=True)
            ]
            torque = self._inverse_dynamics(self.body, q_meas, qd_meas, acc)
            self._motor_control(
                self.body, self.joints, pybullet.TORQUE_CONTROL, forces=list(torque)
            )
            self._step_simulation()
            self._measured = None
