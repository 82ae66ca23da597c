"""Steps 1-3 of the cycle in one compiled call (numba): from the reference to q̃.

Before the EBE, the cycle used to make four to six kernel calls and a dozen Python steps
between them: the nominal IK, the SD (eq. 5), the look-ahead (:mod:`sas_service.core.look_ahead`),
the hold of its Φ̂, the IK of the modified pose, its continuity and the joint ranges. Each
call paid numba's dispatch and the boxing of its results, and the Python around them cost
more than the arithmetic. :func:`front_kernel` is the same compiled functions composed in one
call (the IK of :mod:`sas_service.core.ik`, ``look_ahead_kernel``, ``first_unstoppable``), with
one packed result.

It decides, it does not explain: on any fault (no IK, a branch that leaves a range, a jump, a
joint that could no longer stop in its range) it returns the fault bit, and the cycle runs the
Python path (:meth:`sas_service.core.stops.Stops.modified_fault`) that names the joint, the
value
and the bound. ``tests/test_front.py`` checks it against those separate calls on random
draws.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from sas_service.core.bounds import first_unstoppable
from sas_service.core.linalg import F1, F2, F8, I1, kernel, matmul, rpy_matrix
from sas_service.core.look_ahead import (
    _CONTINUOUS,
    _DET_A1,
    _DET_A2,
    _DET_B,
    _DT,
    _LOWER,
    _UPPER,
    _alarm,
    _solve,
    look_ahead_kernel,
)

_look_ahead = njit(cache=True, nogil=True)(look_ahead_kernel.py_func)
_unstoppable = njit(cache=True, nogil=True)(first_unstoppable.py_func)

# bits of the returned code
NOMINAL_CODE = 0b11  # the nominal IK's status code (ik._STATUSES): 0 ok, 1 unreachable, 2 range
SD = 1 << 2  # the SD (eq. 5) alarms at the current pose
FOUND = 1 << 3  # the look-ahead chose a Φ̂ (else none: Φ̂ = 0)
FAULT = 1 << 4  # the modified pose has no continuous, in-range solution, or a joint could not
# stop in its range after it: the cycle's Python path names it and stops
# slices of the packed result
Q_NOM, Q, PHI_HAT, R_MOD = slice(0, 6), slice(6, 12), slice(12, 15), slice(15, 24)
N_OUT = 24
# the front's own constants (after the look-ahead's): continuity steps, braking
_STEP, _BRAKE_UP, _BRAKE_DOWN = 0, 6, 12
N_FRONT = 18
HOLD_BAND = 0.05  # a continuous look-ahead holds its Φ̂ while the new one is up to 5 % smaller
HOLD_COSINE = 0.999  # ... and in the same direction (cosine of the angle between them)


@njit(cache=True, nogil=True)
def _held(new, last):  # pragma: no cover - compiled
    """``last`` while ``new`` is in its direction and at most HOLD_BAND smaller, else ``new``."""
    n_new = math.sqrt(new[0] * new[0] + new[1] * new[1] + new[2] * new[2])
    n_last = math.sqrt(last[0] * last[0] + last[1] * last[1] + last[2] * last[2])
    if n_new == 0.0 or n_last == 0.0:
        return new
    cosine = (new[0] * last[0] + new[1] * last[1] + new[2] * last[2]) / (n_new * n_last)
    if cosine > HOLD_COSINE and n_last * (1.0 - HOLD_BAND) <= n_new <= n_last:
        return last
    return new


@njit(cache=True, nogil=True)
def _jumps(q, q_near, steps):  # pragma: no cover - compiled
    """Whether a joint moves more than its continuity step."""
    for j in range(6):
        if abs(q[j] - q_near[j]) > steps[j]:
            return True
    return False


@kernel(F2, F1, F8, F1, F1, F1, F1, types.boolean, types.boolean, I1, F1, F1, F2, I1)
def front_kernel(
    horizon,
    ticks,
    s_now,
    q_nominal_prev,
    q_command,
    phi,
    phi_hat_prev,
    first,
    enabled,
    branch,
    consts,
    front,
    directions,
    flags,
):  # pragma: no cover - compiled
    """(code, packed (24,)) of steps 1-3 for the reference ``horizon[0]``.

    Size exception (92 lines): steps 1-3 in one compiled call, in the cycle's order (nominal
    IK, SD, look-ahead, its hold, the modified IK, continuity, ranges); each step is a
    compiled function it calls. Kept whole in the reshaping of issue 39 (bit-equal commands).

    Args:
        horizon: (m, 24) reference values, the current one first, then later ones (the
            look-ahead runs only with m > 1 and ``enabled``).
        ticks: (m,) their path ticks (the first unused).
        s_now: Where the current reference is on the path's time line [ticks].
        q_nominal_prev: The previous nominal IK [rad] (the nominal IK's seed, and q̇5).
        q_command: The previous command [rad] (the modified IK's seed, continuity, ranges).
        phi: Φ [rad] (3,) applied at this tick.
        phi_hat_prev: The last Φ̂ [rad] (3,), all zero if none, which a continuous look-ahead
            holds (:func:`_held`).
        first: No cycle ran yet (q̇5 = 0).
        enabled: The SAS is on (SD and look-ahead run).
        branch: (shoulder, elbow, wrist).
        consts: The look-ahead's constants (:attr:`sas_service.core.look_ahead.LookAhead.consts`).
        front: Continuity steps [rad], braking up and down [rad/s²], 6 each.
        directions: The 26 search directions (26, 3).
        flags: The look-ahead's flags (:attr:`sas_service.core.look_ahead.LookAhead.flags`).

    Returns:
        The code's bits (:data:`NOMINAL_CODE`, :data:`SD`, :data:`FOUND`, :data:`FAULT`), and
        q_nom, q̃, Φ̂ and ⁰R_T̃ row-major (slices :data:`Q_NOM`, :data:`Q`, :data:`PHI_HAT`,
        :data:`R_MOD`).
    """
    out = np.zeros(N_OUT)
    position = np.ascontiguousarray(horizon[0, 0:3])
    rotation = np.ascontiguousarray(horizon[0, 9:18]).reshape(3, 3)
    lower, upper = consts[_LOWER:_UPPER], consts[_UPPER:32]
    dt = consts[_DT]
    nominal_code, q_nom = _solve(position, rotation, q_nominal_prev, branch, consts, False)
    code = nominal_code
    out[Q_NOM] = q_nom
    if enabled and nominal_code == 0:
        q5_dot = 0.0 if first else (q_nom[4] - q_nominal_prev[4]) / dt
        sd = _alarm(q_nom[4], q5_dot, consts[_DET_A1], consts[_DET_A2], consts[_DET_B])
        if sd:
            code |= SD
        if horizon.shape[0] > 1:
            found, phi_hat = _look_ahead(
                horizon, ticks, q_nom, s_now, sd, branch, consts, directions, flags
            )
            if found:
                if flags[_CONTINUOUS] != 0:
                    phi_hat = _held(phi_hat, phi_hat_prev)
                code |= FOUND
                out[PHI_HAT] = phi_hat
    steps = front[_STEP:_BRAKE_UP]
    deviated = phi[0] != 0.0 or phi[1] != 0.0 or phi[2] != 0.0
    r_mod = rotation
    is_nominal = False
    if deviated:  # the pose (p, ⁰_TR · R(Φ)), eq. (11)
        r_mod = matmul(rotation, rpy_matrix(phi[0], phi[1], phi[2]))
        modified_code, q = _solve(position, r_mod, q_command, branch, consts, True)
    else:
        is_nominal = nominal_code == 0 and not _jumps(q_nom, q_command, steps)
        for j in range(6):
            if not lower[j] <= q_nom[j] <= upper[j]:
                is_nominal = False
        q = q_nom
        modified_code = 0
        if not is_nominal:
            modified_code, q = _solve(position, rotation, q_command, branch, consts, True)
    if not is_nominal and (modified_code != 0 or nominal_code == 1 or _jumps(q, q_command, steps)):
        code |= FAULT
    else:
        joint, _ = _unstoppable(
            q, q_command, lower, upper, front[_BRAKE_UP:_BRAKE_DOWN], front[_BRAKE_DOWN:N_FRONT], dt
        )
        if joint >= 0:
            code |= FAULT
    out[Q] = q
    for i in range(3):
        for j in range(3):
            out[15 + 3 * i + j] = r_mod[i, j]
    return code, out
