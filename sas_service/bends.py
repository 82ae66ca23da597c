"""The look-ahead's |q5| search over a horizon, compiled (numba): one call per cycle.

:func:`sas_service.modifier.horizon_bends` evaluates |q5| for m poses times (1 + 26 levels)
candidate orientations. With NumPy that is about forty array operations on ~1,200 wrist
poses and two calls per cycle, 150-250 µs; :func:`bends_kernel` does the same arithmetic as
:meth:`sas_base.kinematics.RobotModel.wrist_bend` (the reference, which
``tests/test_preview.py`` checks it against) in plain loops, with the candidate rotations,
the nominal |q5| and the worst |q5| per candidate in the same call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types

from sas_service.linalg import F1, F2, F8, I8, kernel, rpy_matrix

F3 = types.Array(types.float64, 3, "A", readonly=True)  # (m, 3, 3) rotations, any layout
_TWO_PI = 2.0 * math.pi


@kernel(F2, F3, F1, F1, F1, F1, F2, F8, I8)
def bends_kernel(
    positions,
    rotations,
    q_near,
    arm,
    wc_in_tool,
    fa_in_tool,
    directions,
    gain,
    levels,
):  # pragma: no cover - compiled
    """(nominal (m,), worst (levels, n)) |q5| [rad] of :func:`~sas_service.modifier.horizon_bends`.

    ``arm`` is (a1, d1, a2, l3, δ); ``directions`` (n, 3) the unit deviation directions;
    candidate (l, i) is Φ = gain (l + 1) / levels · directions[i], its rotation Rx Ry Rz.
    The shoulder and elbow branches are those nearest ``q_near`` at the first pose's nominal
    wrist centre, as :meth:`RobotModel.wrist_bend`.
    """
    a1, d1, a2, l3, delta = arm[0], arm[1], arm[2], arm[3], arm[4]
    m = positions.shape[0]
    n = directions.shape[0]
    count = 1 + levels * n
    # wrist centre and flange axis of every candidate in the tool frame, (count, 3) each
    wc_c = np.empty((count, 3))
    fa_c = np.empty((count, 3))
    for i in range(3):
        wc_c[0, i] = wc_in_tool[i]
        fa_c[0, i] = fa_in_tool[i]
    for level in range(levels):
        scale = gain * (level + 1) / levels
        for d in range(n):
            c = 1 + level * n + d
            rot = rpy_matrix(
                scale * directions[d, 0], scale * directions[d, 1], scale * directions[d, 2]
            )
            for i in range(3):
                wc_c[c, i] = (
                    rot[i, 0] * wc_in_tool[0]
                    + rot[i, 1] * wc_in_tool[1]
                    + rot[i, 2] * wc_in_tool[2]
                )
                fa_c[c, i] = (
                    rot[i, 0] * fa_in_tool[0]
                    + rot[i, 1] * fa_in_tool[1]
                    + rot[i, 2] * fa_in_tool[2]
                )
    nominal = np.empty(m)
    worst = np.full((levels, n), np.inf)
    closest = np.full((levels, n), -np.inf)  # the largest cos(bend) over the poses
    cd, sd = math.cos(delta), math.sin(delta)
    flip_rho = False
    flip_elbow = False
    wc = np.empty(3)
    fa = np.empty(3)
    for k in range(m):
        for c in range(count):
            for i in range(3):
                wc[i] = positions[k, i] + (
                    rotations[k, i, 0] * wc_c[c, 0]
                    + rotations[k, i, 1] * wc_c[c, 1]
                    + rotations[k, i, 2] * wc_c[c, 2]
                )
                fa[i] = (
                    rotations[k, i, 0] * fa_c[c, 0]
                    + rotations[k, i, 1] * fa_c[c, 1]
                    + rotations[k, i, 2] * fa_c[c, 2]
                )
            x, y, z = wc[0], wc[1], wc[2]
            rho = math.hypot(x, y)
            if k == 0 and c == 0:
                turn = (math.atan2(y, x) - q_near[0] + math.pi) % _TWO_PI - math.pi
                flip_rho = abs(turn) > math.pi / 2  # shoulder turned back
            if flip_rho:
                rho = -rho
            c1, s1 = x / rho, y / rho
            u, w = rho - a1, z - d1
            sin_b = (u * u + w * w - a2 * a2 - l3 * l3) / (2.0 * a2 * l3)
            sin_b = min(max(sin_b, -1.0), 1.0)
            cos_b = math.sqrt(1.0 - sin_b * sin_b)
            if k == 0 and c == 0:  # elbow branch: β = asin(s) or π - asin(s), nearer q_near's
                beta0 = math.asin(sin_b)
                far = (q_near[2] + delta - (math.pi - beta0) + math.pi) % _TWO_PI - math.pi
                near = (q_near[2] + delta - beta0 + math.pi) % _TWO_PI - math.pi
                flip_elbow = abs(far) < abs(near)
            if flip_elbow:
                cos_b = -cos_b
            p_ = a2 + l3 * sin_b
            q_ = l3 * cos_b
            norm = p_ * p_ + q_ * q_
            sin_q2 = (p_ * u - q_ * w) / norm
            cos_q2 = (p_ * w + q_ * u) / norm
            cos_q3 = cos_b * cd + sin_b * sd  # q3 = β - δ
            sin_q3 = sin_b * cd - cos_b * sd
            cos_t = cos_q2 * cos_q3 + sin_q2 * sin_q3  # θ = q2 - q3, the forearm pitch
            sin_t = sin_q2 * cos_q3 - cos_q2 * sin_q3
            dot = (c1 * fa[0] + s1 * fa[1]) * cos_t - sin_t * fa[2]
            if c == 0:
                nominal[k] = math.acos(min(max(dot, -1.0), 1.0))
            else:  # the smallest bend is the largest cosine: one acos per candidate, below
                level, d = (c - 1) // n, (c - 1) % n
                if dot > closest[level, d]:
                    closest[level, d] = dot
    for level in range(levels):
        for d in range(n):
            if closest[level, d] > -np.inf:  # else no pose: inf, as before
                worst[level, d] = math.acos(min(max(closest[level, d], -1.0), 1.0))
    return nominal, worst
