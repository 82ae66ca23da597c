"""The look-ahead's |q5| search over a horizon, compiled (numba): one call per cycle.

:func:`sas_service.core.modifier.horizon_bends` evaluates |q5| for m poses times (1 + 26 levels)
candidate orientations. With NumPy that is about forty array operations on ~1,200 wrist
poses and two calls per cycle, 150-250 µs; :func:`bends_kernel` does the same arithmetic as
:meth:`sas_base.kinematics.RobotModel.wrist_bend` (the reference, which
``tests/test_preview.py`` checks it against) in plain loops, with the candidate rotations,
the nominal |q5| and the worst |q5| per candidate in the same call.

It is built of pieces that the look-ahead (:mod:`sas_service.core.look_ahead`) calls on their
own: :func:`horizon_search` (the arm branch and the nominal |q5|, once per horizon) and
:func:`level_worst` (one level of candidates), so that it evaluates a level only when its
search reaches it: on paper-test1 the search ends at the first, second or third of four
levels, and the levels it never reaches cost nothing. Each candidate's arithmetic is the same
whichever way it is called, so the results are bit-equal.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from sas_service.core.linalg import F1, F2, F8, I8, kernel, rpy_from_sines

F3 = types.Array(types.float64, 3, "A", readonly=True)  # (m, 3, 3) rotations, any layout
_TWO_PI = 2.0 * math.pi


@njit(cache=True, nogil=True)
def _point(positions, rotations, k, cx, cy, cz):  # pragma: no cover - compiled
    """Pose ``k``'s position plus its rotation times (cx, cy, cz): a tool-frame point in base."""
    return (
        positions[k, 0]
        + (rotations[k, 0, 0] * cx + rotations[k, 0, 1] * cy + rotations[k, 0, 2] * cz),
        positions[k, 1]
        + (rotations[k, 1, 0] * cx + rotations[k, 1, 1] * cy + rotations[k, 1, 2] * cz),
        positions[k, 2]
        + (rotations[k, 2, 0] * cx + rotations[k, 2, 1] * cy + rotations[k, 2, 2] * cz),
    )


@njit(cache=True, nogil=True)
def direction_magnitudes(directions):  # pragma: no cover - compiled
    """(slot (n, 3), magnitudes): |directions[d, i]| is magnitudes[slot[d, i]], each once.

    The directions' components take few magnitudes (0, 1/√3, 1/√2, 1 for eq. (6)): one sine
    and cosine per magnitude and level, the sign applied after (sin is odd, cos even).
    """
    n = directions.shape[0]
    slot = np.empty((n, 3), dtype=np.intp)
    magnitudes = np.empty(3 * n)
    unique = 0
    for d in range(n):
        for i in range(3):
            value = abs(directions[d, i])
            found = -1
            for j in range(unique):
                if magnitudes[j] == value:
                    found = j
                    break
            if found < 0:
                magnitudes[unique] = value
                found = unique
                unique += 1
            slot[d, i] = found
    return slot, magnitudes[:unique].copy()


@njit(cache=True, nogil=True)
def bend_signs(positions, rotations, q_near, arm, wc_in_tool):  # pragma: no cover - compiled
    """(ρ sign, cos β sign): the shoulder and elbow branches nearest ``q_near``.

    Found at the first pose's nominal wrist centre, as :meth:`RobotModel.wrist_bend` does.
    """
    a1, d1, a2, l3, delta = arm[0], arm[1], arm[2], arm[3], arm[4]
    x0, y0, z0 = _point(positions, rotations, 0, wc_in_tool[0], wc_in_tool[1], wc_in_tool[2])
    turn = (math.atan2(y0, x0) - q_near[0] + math.pi) % _TWO_PI - math.pi
    rho_sign = -1.0 if abs(turn) > math.pi / 2 else 1.0  # -1: shoulder turned back
    rho0 = rho_sign * math.hypot(x0, y0)
    u0, w0 = rho0 - a1, z0 - d1
    sin_b0 = min(max((u0 * u0 + w0 * w0 - a2 * a2 - l3 * l3) / (2.0 * a2 * l3), -1.0), 1.0)
    beta0 = math.asin(sin_b0)  # elbow branch: β = asin(s) or π - asin(s), nearer q_near's
    far = (q_near[2] + delta - (math.pi - beta0) + math.pi) % _TWO_PI - math.pi
    near = (q_near[2] + delta - beta0 + math.pi) % _TWO_PI - math.pi
    cos_sign = -1.0 if abs(far) < abs(near) else 1.0
    return rho_sign, cos_sign


@njit(cache=True, nogil=True)
def _cosines(positions, rotations, arm, signs, axes, closest, nominal):  # pragma: no cover
    """cos(bend) of the candidates ``axes`` (6, c) at every pose.

    ``axes`` rows are the candidates' wrist centre (x, y, z) and flange axis (x, y, z) in the
    tool frame. With ``nominal`` (m,) (then c = 1), the bend itself per pose; else
    ``closest`` (c,) gets each candidate's largest cosine over the poses (its smallest bend).
    """
    a1, d1, a2, l3, delta = arm[0], arm[1], arm[2], arm[3], arm[4]
    rho_sign, cos_sign = signs
    cd, sd = math.cos(delta), math.sin(delta)
    count = axes.shape[1]
    wcx, wcy, wcz, fax, fay, faz = axes[0], axes[1], axes[2], axes[3], axes[4], axes[5]
    for k in range(positions.shape[0]):
        # this pose's position and rotation as scalars: loop-invariant in the candidates' loop
        px, py, pz = positions[k, 0], positions[k, 1], positions[k, 2]
        r00, r01, r02 = rotations[k, 0, 0], rotations[k, 0, 1], rotations[k, 0, 2]
        r10, r11, r12 = rotations[k, 1, 0], rotations[k, 1, 1], rotations[k, 1, 2]
        r20, r21, r22 = rotations[k, 2, 0], rotations[k, 2, 1], rotations[k, 2, 2]
        for c in range(count):  # the cosine of each candidate's bend at this pose
            cx, cy, cz = wcx[c], wcy[c], wcz[c]
            ax, ay, az = fax[c], fay[c], faz[c]
            x = px + (r00 * cx + r01 * cy + r02 * cz)
            y = py + (r10 * cx + r11 * cy + r12 * cz)
            z = pz + (r20 * cx + r21 * cy + r22 * cz)
            fx = r00 * ax + r01 * ay + r02 * az
            fy = r10 * ax + r11 * ay + r12 * az
            fz = r20 * ax + r21 * ay + r22 * az
            rho = rho_sign * math.hypot(x, y)
            u, w = rho - a1, z - d1
            sin_b = min(max((u * u + w * w - a2 * a2 - l3 * l3) / (2.0 * a2 * l3), -1.0), 1.0)
            cos_b = cos_sign * math.sqrt(1.0 - sin_b * sin_b)
            p_ = a2 + l3 * sin_b
            q_ = l3 * cos_b
            norm = p_ * p_ + q_ * q_
            sin_q2 = (p_ * u - q_ * w) / norm
            cos_q2 = (p_ * w + q_ * u) / norm
            cos_q3 = cos_b * cd + sin_b * sd  # q3 = β - δ
            sin_q3 = sin_b * cd - cos_b * sd
            cos_t = cos_q2 * cos_q3 + sin_q2 * sin_q3  # θ = q2 - q3, the forearm pitch
            sin_t = sin_q2 * cos_q3 - cos_q2 * sin_q3
            dot = (x / rho * fx + y / rho * fy) * cos_t - sin_t * fz
            if nominal.shape[0]:
                nominal[k] = math.acos(min(max(dot, -1.0), 1.0))
            elif dot > closest[c]:
                closest[c] = dot


@njit(cache=True, nogil=True)
def nominal_bends(positions, rotations, arm, signs, wc_in_tool, fa_in_tool):  # pragma: no cover
    """|q5| [rad] (m,) of the nominal orientation at each pose, on the branches ``signs``."""
    axes = np.empty((6, 1))
    axes[0:3, 0] = wc_in_tool
    axes[3:6, 0] = fa_in_tool
    nominal = np.empty(positions.shape[0])
    _cosines(positions, rotations, arm, signs, axes, nominal, nominal)
    return nominal


@njit(cache=True, nogil=True)
def horizon_search(
    positions, rotations, q_near, arm, wc_in_tool, fa_in_tool, directions
):  # pragma: no cover - compiled
    """(nominal |q5| [rad] (m,), search) of a horizon, the branches nearest ``q_near``.

    ``search`` packs what :func:`level_worst` needs.
    """
    signs = bend_signs(positions, rotations, q_near, arm, wc_in_tool)
    nominal = nominal_bends(positions, rotations, arm, signs, wc_in_tool, fa_in_tool)
    slot, magnitudes = direction_magnitudes(directions)
    search = (
        positions,
        rotations,
        arm,
        signs,
        wc_in_tool,
        fa_in_tool,
        directions,
        slot,
        magnitudes,
    )
    return nominal, search


@njit(cache=True, nogil=True)
def level_worst(search, gain, level, levels):  # pragma: no cover - compiled
    """Worst |q5| [rad] (n,) over the poses of each candidate of ``level`` (inf: no pose).

    Candidate (``level``, i) is Φ = gain (level + 1) / levels · directions[i], its rotation
    Rx Ry Rz; ``search`` is :func:`horizon_search`'s.
    """
    positions, rotations, arm, signs, wc_in_tool, fa_in_tool, directions, slot, magnitudes = search
    n = directions.shape[0]
    scale = gain * (level + 1) / levels
    sines, cosines = np.empty(magnitudes.shape[0]), np.empty(magnitudes.shape[0])
    for j in range(magnitudes.shape[0]):
        sines[j] = math.sin(scale * magnitudes[j])
        cosines[j] = math.cos(scale * magnitudes[j])
    # wrist centre and flange axis of every candidate in the tool frame, one row per axis
    # (the candidates' loop then runs on contiguous arrays, without branches)
    axes = np.empty((6, n))
    wx, wy, wz = wc_in_tool[0], wc_in_tool[1], wc_in_tool[2]
    ux, uy, uz = fa_in_tool[0], fa_in_tool[1], fa_in_tool[2]
    for d in range(n):
        ca, cb, cg = cosines[slot[d, 0]], cosines[slot[d, 1]], cosines[slot[d, 2]]
        sa, sb, sg = sines[slot[d, 0]], sines[slot[d, 1]], sines[slot[d, 2]]
        if directions[d, 0] < 0.0:
            sa = -sa
        if directions[d, 1] < 0.0:
            sb = -sb
        if directions[d, 2] < 0.0:
            sg = -sg
        rot = rpy_from_sines(ca, cb, cg, sa, sb, sg)
        axes[0, d] = rot[0, 0] * wx + rot[0, 1] * wy + rot[0, 2] * wz
        axes[1, d] = rot[1, 0] * wx + rot[1, 1] * wy + rot[1, 2] * wz
        axes[2, d] = rot[2, 0] * wx + rot[2, 1] * wy + rot[2, 2] * wz
        axes[3, d] = rot[0, 0] * ux + rot[0, 1] * uy + rot[0, 2] * uz
        axes[4, d] = rot[1, 0] * ux + rot[1, 1] * uy + rot[1, 2] * uz
        axes[5, d] = rot[2, 0] * ux + rot[2, 1] * uy + rot[2, 2] * uz
    closest = np.full(n, -np.inf)  # the largest cos(bend) over the poses
    _cosines(positions, rotations, arm, signs, axes, closest, np.empty(0))
    worst = np.full(n, np.inf)
    for d in range(n):
        if closest[d] > -np.inf:  # else no pose: inf
            worst[d] = math.acos(min(max(closest[d], -1.0), 1.0))
    return worst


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
    """(nominal (m,), worst (levels, n)) |q5| [rad] of ``horizon_bends``.

    As :func:`~sas_service.core.modifier.horizon_bends` returns them.

    ``arm`` is (a1, d1, a2, l3, δ); ``directions`` (n, 3) the unit deviation directions;
    candidate (l, i) is Φ = gain (l + 1) / levels · directions[i], its rotation Rx Ry Rz.
    The shoulder and elbow branches are those nearest ``q_near`` at the first pose's nominal
    wrist centre, as :meth:`RobotModel.wrist_bend`.
    """
    nominal, search = horizon_search(
        positions, rotations, q_near, arm, wc_in_tool, fa_in_tool, directions
    )
    worst = np.full((levels, directions.shape[0]), np.inf)
    for level in range(levels):
        worst[level] = level_worst(search, gain, level, levels)
    return nominal, worst
