"""The cycle's closed-form IK on one branch, compiled (numba).

:meth:`sas_base.kinematics.RobotModel.inverse_on_branch` is the reference: the same formulas
in Python, used by every other node. The SAS cycle calls the IK two to four times a tick, and
in Python each call costs 60-70 µs on this kind of machine, most of it interpreter overhead;
:class:`BranchIk` runs the same arithmetic in one compiled call. ``tests/test_ik.py`` checks
that both give the same joints and statuses on random poses, branches and seeds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from sas_base.kinematics import Branch, IkResult, IkStatus, RobotModel
from sas_service.core.linalg import F1, F2, I8, kernel, matmul, rpy_matrix

_STATUSES = (IkStatus.OK, IkStatus.UNREACHABLE, IkStatus.JOINT_LIMIT)
_TWO_PI = 2.0 * math.pi


@kernel(F1, F2, F1, I8, I8, I8, F1, F2, F1, F1, F1, types.boolean)
def _inverse_on_branch(
    position,
    o_r_tool,
    q_near,
    shoulder,
    elbow,
    wrist,
    arm,
    six_r_tool,
    wc_in_tool,
    lower,
    upper,
    check_ranges,
):  # pragma: no cover - compiled
    """(status code, q (6,), joint) of :meth:`RobotModel.inverse_on_branch`.

    ``arm`` is (a1, d1, a2, l3, δ); the status code indexes :data:`_STATUSES`.
    """
    a1, d1, a2, l3, delta = arm[0], arm[1], arm[2], arm[3], arm[4]
    wc = np.empty(3)
    for i in range(3):
        wc[i] = position[i] + (
            o_r_tool[i, 0] * wc_in_tool[0]
            + o_r_tool[i, 1] * wc_in_tool[1]
            + o_r_tool[i, 2] * wc_in_tool[2]
        )
    near = np.empty(6)
    for j in range(6):
        near[j] = q_near[j]
    base_angle = math.atan2(wc[1], wc[0])
    q1 = base_angle if shoulder > 0 else base_angle + math.pi
    rho = math.cos(q1) * wc[0] + math.sin(q1) * wc[1]
    u, w = rho - a1, wc[2] - d1
    s = (u * u + w * w - a2 * a2 - l3 * l3) / (2.0 * a2 * l3)
    if abs(s) > 1.0:
        return 1, near, 0
    asin_s = math.asin(s)
    beta = asin_s if elbow > 0 else math.pi - asin_s
    p_ = a2 + l3 * math.sin(beta)
    q_ = l3 * math.cos(beta)
    q2 = math.atan2(p_ * u - q_ * w, p_ * w + q_ * u)
    q3 = beta - delta
    # ⁰R₆ = ⁰R_tool ⁶R_toolᵀ, then W = (Rz(q1) Ry(θ))ᵀ ⁰R₆ with θ = q2 - q3
    r6 = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            r6[i, j] = (
                o_r_tool[i, 0] * six_r_tool[j, 0]
                + o_r_tool[i, 1] * six_r_tool[j, 1]
                + o_r_tool[i, 2] * six_r_tool[j, 2]
            )
    c1, s1 = math.cos(q1), math.sin(q1)
    theta = q2 - q3
    ct, st = math.cos(theta), math.sin(theta)
    wm = np.empty((3, 3))
    for k in range(3):
        x0 = c1 * r6[0, k] + s1 * r6[1, k]
        wm[1, k] = -s1 * r6[0, k] + c1 * r6[1, k]
        wm[0, k] = ct * x0 - st * r6[2, k]
        wm[2, k] = st * x0 + ct * r6[2, k]
    sb = math.hypot(wm[1, 0], wm[2, 0])
    if sb < 1e-12:  # q5 = 0: joint 4 keeps its value, joint 6 takes the rest
        q4 = near[3]
        q5 = 0.0
        q6 = math.atan2(wm[2, 1], wm[1, 1]) - near[3]
    else:
        q5 = math.atan2(sb, wm[0, 0])
        q4 = math.atan2(wm[1, 0], -wm[2, 0])
        q6 = math.atan2(wm[0, 1], wm[0, 2])
        if wrist < 0:
            q4 = (q4 + math.pi + math.pi) % _TWO_PI - math.pi
            q5 = -q5
            q6 = (q6 + math.pi + math.pi) % _TWO_PI - math.pi
    q = np.empty(6)
    for j, value in enumerate((q1, q2, q3, q4, q5, q6)):
        q[j] = value + _TWO_PI * round((near[j] - value) / _TWO_PI)
    q[4] = q5  # in (-π, π): its sign is the wrist branch, never unwrapped
    if check_ranges:
        for j in range(6):
            if not lower[j] <= q[j] <= upper[j]:
                return 2, q, j + 1
    return 0, q, 0


_ik = njit(cache=True, nogil=True)(_inverse_on_branch.py_func)


@kernel(F1, F2, F1, F1, I8, I8, I8, F1, F2, F1, F1, F1)
def _inverse_deviated(
    position,
    o_r_tool,
    phi,
    q_near,
    shoulder,
    elbow,
    wrist,
    arm,
    six_r_tool,
    wc_in_tool,
    lower,
    upper,
):  # pragma: no cover - compiled
    """(status code, q, joint, ⁰R_T̃) for the pose (p, ⁰_TR · R(Φ)), joint ranges checked."""
    rotation = matmul(o_r_tool, rpy_matrix(phi[0], phi[1], phi[2]))
    code, q, joint = _ik(
        position,
        rotation,
        q_near,
        shoulder,
        elbow,
        wrist,
        arm,
        six_r_tool,
        wc_in_tool,
        lower,
        upper,
        True,
    )
    return code, q, joint, rotation


class BranchIk:
    """:meth:`RobotModel.inverse_on_branch` of ``model``, compiled; same arguments and result.

    Args:
        model: The robot model whose geometry and joint ranges it uses.
    """

    def __init__(self, model: RobotModel) -> None:
        g = model.geometry
        l3, delta = math.hypot(g.a3, g.d4), math.atan2(g.a3, g.d4)
        self._constants = (
            np.array([g.a1, g.d1, g.a2, l3, delta]),
            np.ascontiguousarray(model.sixRtool, dtype=float),
            np.ascontiguousarray(model.wrist_center_in_tool, dtype=float),
            np.ascontiguousarray(model.lower, dtype=float),
            np.ascontiguousarray(model.upper, dtype=float),
        )

    def __call__(
        self,
        position_tool_in_base: np.ndarray,
        oRtool: np.ndarray,  # noqa: N803 - pinocchio's notation
        q_near: np.ndarray,
        branch: Branch,
        check_ranges: bool = True,
    ) -> IkResult:
        """The solution on ``branch`` nearest ``q_near`` [rad], as the model's method."""
        arm, six_r_tool, wc_in_tool, lower, upper = self._constants
        code, q, joint = _inverse_on_branch(
            position_tool_in_base,
            oRtool,
            q_near,
            branch.shoulder,
            branch.elbow,
            branch.wrist,
            arm,
            six_r_tool,
            wc_in_tool,
            lower,
            upper,
            check_ranges,
        )
        return IkResult(_STATUSES[code], q, joint)

    def deviated(
        self,
        position_tool_in_base: np.ndarray,
        oRtool: np.ndarray,  # noqa: N803 - pinocchio's notation
        phi: np.ndarray,
        q_near: np.ndarray,
        branch: Branch,
    ) -> tuple[IkResult, np.ndarray]:
        """The solution for the deviated pose (p, ⁰_TR · R(Φ)), ranges checked, and ⁰R_T̃.

        ``phi`` is Φ [rad] (3,), eq. (11); one compiled call for the rotation and the IK.
        """
        arm, six_r_tool, wc_in_tool, lower, upper = self._constants
        code, q, joint, rotation = _inverse_deviated(
            position_tool_in_base,
            oRtool,
            phi,
            q_near,
            branch.shoulder,
            branch.elbow,
            branch.wrist,
            arm,
            six_r_tool,
            wc_in_tool,
            lower,
            upper,
        )
        return IkResult(_STATUSES[code], q, joint), rotation
