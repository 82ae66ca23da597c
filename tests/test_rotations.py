import numpy as np
import pinocchio as pin

from sas_base.rotations import (
    cross3,
    matrix_to_rpy,
    rot_x,
    rot_y,
    rot_z,
    rpy_rate_matrix,
    rpy_rate_matrix_dot,
    rpy_to_matrix,
    rpy_to_matrix_batch,
)


def test_rpy_is_rx_ry_rz(rng):
    for _ in range(200):
        phi = rng.uniform(-3, 3, 3)
        expected = rot_x(phi[0]) @ rot_y(phi[1]) @ rot_z(phi[2])
        np.testing.assert_allclose(rpy_to_matrix(phi), expected, atol=1e-14)
        np.testing.assert_allclose(rpy_to_matrix_batch(phi[None])[0], expected, atol=1e-14)
        if abs(phi[1]) < 1.5:
            np.testing.assert_allclose(matrix_to_rpy(expected), phi, atol=1e-9)


def test_rate_matrix_is_eq_12_by_finite_differences(rng):
    """ω in the start frame of R(Φ(t)) equals T(Φ) Φ̇ (eq. 11-12)."""
    h = 1e-6
    for _ in range(200):
        phi = rng.uniform(-1, 1, 3)
        phi_dot = rng.uniform(-2, 2, 3)
        r0 = rpy_to_matrix(phi - h * phi_dot)
        r1 = rpy_to_matrix(phi + h * phi_dot)
        omega = pin.log3(r1 @ r0.T) / (2 * h)  # angular velocity in the fixed frame
        np.testing.assert_allclose(rpy_rate_matrix(phi) @ phi_dot, omega, atol=1e-7)


def test_rate_matrix_derivative(rng):
    h = 1e-6
    for _ in range(200):
        phi = rng.uniform(-1, 1, 3)
        phi_dot = rng.uniform(-2, 2, 3)
        fd = (rpy_rate_matrix(phi + h * phi_dot) - rpy_rate_matrix(phi - h * phi_dot)) / (2 * h)
        np.testing.assert_allclose(rpy_rate_matrix_dot(phi, phi_dot), fd, atol=1e-7)


def test_cross3(rng):
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(cross3(a, b), np.cross(a, b), atol=1e-15)
