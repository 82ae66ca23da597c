"""Orientation Synthesizer (OS), eqs. (11)-(14) of the paper.

Given the nominal orientation, angular velocity and acceleration of frame T and the filtered
deviation (Φ, Φ̇, Φ̈) = ([α β γ], ...), it returns those of the modified frame T̃:

    ⁰_T̃R = ⁰_TR · R(Φ)
    ω_T̃ = ω_T + ⁰_TR T(Φ) Φ̇                                              (13)
    α_T̃ = α_T + ω_T × (⁰_TR T Φ̇) + ⁰_TR (Ṫ Φ̇ + T Φ̈)                        (14)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from sas_base.rotations import rpy_to_matrix
from sas_service.core.linalg import F1, F2, cross, kernel, matvec, rate_matrix, rate_matrix_dot


@dataclass(frozen=True)
class ModifiedOrientation:
    """Orientation signals of the modified tool frame T̃, in the base frame.

    Attributes:
        oRtool: ⁰_T̃R, (3, 3).
        angular_velocity: ω_T̃ [rad/s], (3,).
        angular_acceleration: α_T̃ [rad/s²], (3,).
    """

    oRtool: np.ndarray
    angular_velocity: np.ndarray
    angular_acceleration: np.ndarray


def synthesize(
    oRtool: np.ndarray,
    angular_velocity: np.ndarray,
    angular_acceleration: np.ndarray,
    phi: np.ndarray,
    phi_dot: np.ndarray,
    phi_ddot: np.ndarray,
) -> ModifiedOrientation:
    """Eqs. (11)-(14): modified orientation from the nominal one and the deviation."""
    if not (phi.any() or phi_dot.any() or phi_ddot.any()):
        return ModifiedOrientation(oRtool, angular_velocity, angular_acceleration)  # T̃ = T
    omega, alpha = _angular_entry(
        oRtool, angular_velocity, angular_acceleration, phi, phi_dot, phi_ddot
    )
    return ModifiedOrientation(oRtool @ rpy_to_matrix(phi), omega, alpha)


def joint_acceleration(
    jacobian_inverse: np.ndarray,
    jacobian_dot_qd: np.ndarray,
    oRtool: np.ndarray,
    acceleration: np.ndarray,
    angular_velocity: np.ndarray,
    angular_acceleration: np.ndarray,
    phi: np.ndarray,
    phi_dot: np.ndarray,
    phi_ddot: np.ndarray,
) -> np.ndarray:
    """Eq. (20): q̈ = J⁻¹ (ā_T̃ - J̇ q̇) [rad/s²], (6,), with α_T̃ of eq. (14).

    ``acceleration`` [m/s²] and the angular terms are the *nominal* frame T's; the tool
    point's acceleration is not changed by the deviation.
    """
    return _joint_acceleration(
        jacobian_inverse,
        jacobian_dot_qd,
        oRtool,
        acceleration,
        angular_velocity,
        angular_acceleration,
        phi,
        phi_dot,
        phi_ddot,
    )


@njit(cache=True, nogil=True)
def _angular(o_r_t, omega_t, alpha_t, phi, phi_dot, phi_ddot):  # pragma: no cover - compiled
    """ω_T̃ (13) and α_T̃ (14)."""
    t_matrix = rate_matrix(phi)
    rel_velocity = matvec(o_r_t, matvec(t_matrix, phi_dot))
    omega = omega_t + rel_velocity
    inner = matvec(rate_matrix_dot(phi, phi_dot), phi_dot) + matvec(t_matrix, phi_ddot)
    alpha = alpha_t + cross(omega_t, rel_velocity) + matvec(o_r_t, inner)
    return omega, alpha


@kernel(F2, F1, F2, F1, F1, F1, F1, F1, F1)
def _joint_acceleration(
    j_inv, j_dot_qd, o_r_t, acceleration, omega_t, alpha_t, phi, phi_dot, phi_ddot
):  # pragma: no cover - compiled
    _, alpha = _angular(o_r_t, omega_t, alpha_t, phi, phi_dot, phi_ddot)
    return matvec(j_inv, np.concatenate((acceleration, alpha)) - j_dot_qd)


_angular_entry = kernel(F2, F1, F1, F1, F1, F1)(_angular.py_func)
