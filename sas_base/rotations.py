"""RPY rotations and the angular-velocity map of the paper, eq. (12).

Convention everywhere in the project: ``R(α, β, γ) = Rx(α) · Ry(β) · Rz(γ)``, angles in [rad].
It is the convention for which the map from ``Φ̇ = [α̇, β̇, γ̇]`` to the relative angular
velocity (expressed in the frame the rotation starts from) is eq. (12).
"""

from __future__ import annotations

import numpy as np


def rot_x(angle: float) -> np.ndarray:
    """Rotation about x by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation about y by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation about z by ``angle`` [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix ``Rx(α) Ry(β) Rz(γ)`` of ``phi = [α, β, γ]`` [rad]."""
    ca, cb, cg = np.cos(phi)
    sa, sb, sg = np.sin(phi)
    return np.array(
        [
            [cb * cg, -cb * sg, sb],
            [ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb],
            [sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb],
        ]
    )


def rpy_to_matrix_batch(phi: np.ndarray) -> np.ndarray:
    """Vectorised :func:`rpy_to_matrix` for ``phi`` of shape (n, 3); returns (n, 3, 3)."""
    ca, cb, cg = np.cos(phi).T
    sa, sb, sg = np.sin(phi).T
    out = np.empty((phi.shape[0], 3, 3))
    out[:, 0, 0] = cb * cg
    out[:, 0, 1] = -cb * sg
    out[:, 0, 2] = sb
    out[:, 1, 0] = ca * sg + sa * sb * cg
    out[:, 1, 1] = ca * cg - sa * sb * sg
    out[:, 1, 2] = -sa * cb
    out[:, 2, 0] = sa * sg - ca * sb * cg
    out[:, 2, 1] = sa * cg + ca * sb * sg
    out[:, 2, 2] = ca * cb
    return out


def matrix_to_rpy(rotation: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix`, with β in [-π/2, π/2] [rad]."""
    beta = np.arcsin(np.clip(rotation[0, 2], -1.0, 1.0))
    alpha = np.arctan2(-rotation[1, 2], rotation[2, 2])
    gamma = np.arctan2(-rotation[0, 1], rotation[0, 0])
    return np.array([alpha, beta, gamma])


def rpy_rate_matrix(phi: np.ndarray) -> np.ndarray:
    """Matrix ``T(Φ)`` of eq. (12): ``ω_rel = T(Φ) Φ̇`` in the frame the rotation starts from."""
    alpha, beta = phi[0], phi[1]
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    return np.array([[1.0, 0.0, sb], [0.0, ca, -sa * cb], [0.0, sa, ca * cb]])


def rpy_rate_matrix_dot(phi: np.ndarray, phi_dot: np.ndarray) -> np.ndarray:
    """Time derivative ``Ṫ`` of :func:`rpy_rate_matrix` along ``phi_dot`` [rad/s].

    This is the matrix that multiplies Φ̇ in eq. (14); it is computed from eq. (12) by the
    chain rule (the matrix printed under eq. (14) in the paper is not this derivative).
    """
    alpha, beta = phi[0], phi[1]
    da, db = phi_dot[0], phi_dot[1]
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    return np.array(
        [
            [0.0, 0.0, cb * db],
            [0.0, -sa * da, -ca * cb * da + sa * sb * db],
            [0.0, ca * da, -sa * cb * da - ca * sb * db],
        ]
    )


def rotation_angle(rotation: np.ndarray) -> float:
    """Angle [rad] of the rotation ``rotation`` (geodesic distance to the identity)."""
    return float(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0)))


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (``np.cross`` costs ~15x more on such small inputs)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )
