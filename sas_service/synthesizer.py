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

from sas_base.rotations import cross3, rpy_rate_matrix, rpy_rate_matrix_dot, rpy_to_matrix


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
    t_matrix = rpy_rate_matrix(phi)
    rel_velocity = oRtool @ (t_matrix @ phi_dot)
    omega = angular_velocity + rel_velocity
    alpha = (
        angular_acceleration
        + cross3(angular_velocity, rel_velocity)
        + oRtool @ (rpy_rate_matrix_dot(phi, phi_dot) @ phi_dot + t_matrix @ phi_ddot)
    )
    return ModifiedOrientation(oRtool @ rpy_to_matrix(phi), omega, alpha)
