"""Steps 3-6 of the cycle around pinocchio's two calls, in two compiled calls (numba).

Between the IK of the modified pose and the command, the cycle used to make eight kernel
calls (inverse, (15)-(19), ranges, (17)-(22), the LP, the NFS, (20), the controller's checks),
each paying numba's dispatch and the Python around it, about half of the cycle's time. Here
they are the same compiled functions (``py_func`` of the kernels in :mod:`sas_service.core.linalg`,
:mod:`sas_service.core.bounds`, :mod:`sas_service.core.filters` and
:mod:`sas_service.core.synthesizer`),
composed in two calls:

1. :func:`velocity_kernel`: J⁻¹ (never ``pinv``: a singular J is a status), ``A``, J⁻¹ v̄_T
   and q̇ = J⁻¹ v̄_T̃, eqs. (15)-(19), in one packed array; then pinocchio's J̇ q̇ at (q̃, q̇);
2. :func:`ebe_kernel`: the range-tightened velocity bounds, the terms of (17)-(22), the LP
   (28)-(32) warm-started, the NFS step, q̈ of eq. (20) and the controller's checks of the
   command (:func:`sas_base.checks.check_command`'s five quantities, which it also runs when
   a check fails, for the reason), returned in one packed array.

Each returned array costs numba a boxing (about half a microsecond here), so each kernel
returns one array of floats, split into views by :func:`velocity_parts` and :func:`ebe_parts`
where they are read. ``tests/test_chain.py`` checks both against the separate kernels on
random draws.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

from sas_base.checks import CommandLimits
from sas_service.core.bounds import (
    _bound_terms,
    _evaluate,
    _range_velocity_limits,
    _velocity_terms,
)
from sas_service.core.filters import _filter_step
from sas_service.core.linalg import F1, F2, I1, I8, invert, kernel
from sas_service.core.synthesizer import _joint_acceleration

_velocity = njit(cache=True, nogil=True)(_velocity_terms.py_func)
_terms = njit(cache=True, nogil=True)(_bound_terms.py_func)
_ranges = njit(cache=True, nogil=True)(_range_velocity_limits.py_func)
_lp = njit(cache=True, nogil=True)(_evaluate.py_func)
_nfs = njit(cache=True, nogil=True)(_filter_step.py_func)
_qdd = njit(cache=True, nogil=True)(_joint_acceleration.py_func)

# the packed constants of ebe_kernel (ChainConstants.values)
_LOWER, _UPPER, _QD_LO, _QD_HI, _QDD_LO, _QDD_HI, _CHECK_LO, _CHECK_HI, _DT = (
    0,
    6,
    12,
    18,
    24,
    30,
    36,
    66,
    96,
)
N_CONSTS = 97


# the packed result of velocity_kernel
J_INV, A, QD_NOMINAL, QD = slice(0, 36), slice(36, 54), slice(54, 60), slice(60, 66)
N_VELOCITY = 66
# the packed result of ebe_kernel: the command, the NFS's next (Φ, Φ̇) and Φ̈, the bounds'
# box, the LP's x, the terms (bias, q̇⁻, q̇⁺, q̈⁻, q̈⁺) of (17)-(22)
COMMAND, FILTER, BOX = slice(0, 18), slice(18, 27), slice(27, 39)
X, ROWS = slice(39, 52), slice(52, 82)
N_EBE = 82


@kernel(F2, F2, F1, F1, F1)
def velocity_kernel(jacobian, o_r_t, ref_values, phi, phi_dot):  # pragma: no cover - compiled
    """(ok, packed (66,)): J⁻¹, A, J⁻¹ v̄_T and q̇ at the modified configuration, row-major.

    ``ok`` False: J singular. ``ref_values`` are the reference's 24 values (v_T at 3:6, ω_T at
    18:21). Slices :data:`J_INV`, :data:`A`, :data:`QD_NOMINAL`, :data:`QD`
    (:func:`velocity_parts`): one array to box, not four.
    """
    ok, j_inv = invert(jacobian)
    a_matrix, qd_nominal, qd = _velocity(
        j_inv, o_r_t, ref_values[3:6], ref_values[18:21], phi, phi_dot
    )
    out = np.empty(N_VELOCITY)
    for i in range(6):
        for j in range(6):
            out[6 * i + j] = j_inv[i, j]
        for j in range(3):
            out[36 + 3 * i + j] = a_matrix[i, j]
        out[54 + i] = qd_nominal[i]
        out[60 + i] = qd[i]
    return ok, out


def velocity_parts(chain: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(J⁻¹ (6, 6), A (6, 3), J⁻¹ v̄_T (6,), q̇ (6,)): views of :func:`velocity_kernel`'s array."""
    return chain[J_INV].reshape(6, 6), chain[A].reshape(6, 3), chain[QD_NOMINAL], chain[QD]


def ebe_parts(result: tuple) -> tuple:
    """:func:`ebe_kernel`'s result as separate parts (views of its packed array).

    Returns:
        ((bias, q̇⁻, q̇⁺, q̈⁻, q̈⁺), (status, x, basis, case, iterations, relaxed), box (4, 3),
        (Φ, Φ̇, Φ̈), command (18,), passes).
    """
    status, case, iterations, relax, passes, basis, out = result
    rows = out[ROWS]
    terms = (rows[0:6], rows[6:12], rows[12:18], rows[18:24], rows[24:30])
    nfs = out[FILTER]
    return (
        terms,
        (status, out[X], basis, case, iterations, relax),
        out[BOX].reshape(4, 3),
        (nfs[0:3], nfs[3:6], nfs[6:9]),
        out[COMMAND],
        passes,
    )


@kernel(F1, F1, F2, F1, F1, F1, F1, F1, F1, F1, F1, F2, I8, F1, I1, I8, types.boolean)
def ebe_kernel(
    chain,
    j_dot_qd,
    o_r_t,
    ref_values,
    phi,
    phi_dot,
    phi_hat,
    q,
    q_prev,
    q_before,
    consts,
    template,
    n_obj,
    weights,
    basis,
    max_iterations,
    active,
):  # pragma: no cover - compiled
    """Steps 4-6 and the checks, see the module docstring; ``chain`` is velocity_kernel's.

    Returns:
        The LP's status, warm-start case, iterations, whether it was relaxed; whether the
        command passes the controller's checks; the LP's basis; and one array (82,): the
        command q, q̇, q̈ (:data:`COMMAND`), the NFS's next (Φ, Φ̇) and Φ̈ (:data:`FILTER`),
        the equivalent bounds' rows Φ̇⁻, Φ̇⁺, Φ̈⁻, Φ̈⁺ (:data:`BOX`; zero if the LP failed), the
        LP's x (:data:`X`), and (bias, q̇⁻, q̇⁺, q̈⁻, q̈⁺) of (17)-(22) (:data:`ROWS`):
        :func:`ebe_parts` splits it. With ``active`` False (SAS off, no deviation) steps 4-5
        are skipped: the LP's status is -1, Φ̈ = 0.

    Size exception (100 lines): the compiled form of steps 4-6, written in the order of eqs.
    (17)-(22), the LP (28)-(32), the NFS and eq. (20), to be read top to bottom beside
    docs/sas.md; its parts are the compiled functions it calls (the LP, the filters, the
    synthesizer). It was kept whole in the reshaping of issue 39, whose commands had to stay
    bit-equal.
    """
    j_inv = np.ascontiguousarray(chain[J_INV]).reshape(6, 6)
    a_matrix = np.ascontiguousarray(chain[A]).reshape(6, 3)
    qd_nominal, qd = chain[QD_NOMINAL], chain[QD]
    dt = consts[_DT]
    acceleration, omega, alpha = ref_values[6:9], ref_values[18:21], ref_values[21:24]
    lo, hi = consts[_QD_LO:_QD_HI], consts[_QD_HI:_QDD_LO]
    qdd_lo, qdd_hi = consts[_QDD_LO:_QDD_HI], consts[_QDD_HI:_CHECK_LO]
    zeros3 = np.zeros(3)
    if active:
        v_lo, v_hi = _ranges(
            q, consts[_LOWER:_UPPER], consts[_UPPER:_QD_LO], lo, hi, qdd_lo, qdd_hi, dt
        )
        bias, qd_lower, qd_upper, qdd_lower, qdd_upper = _terms(
            j_inv,
            j_dot_qd,
            o_r_t,
            acceleration,
            omega,
            alpha,
            phi,
            phi_dot,
            qd_nominal,
            v_lo,
            v_hi,
            qdd_lo,
            qdd_hi,
        )
        status, x, out_basis, case, iterations, relax = _lp(
            a_matrix,
            qd_lower,
            qd_upper,
            qdd_lower,
            qdd_upper,
            template,
            n_obj,
            weights,
            basis,
            max_iterations,
        )
        box = np.zeros((4, 3))  # Φ̇⁻, Φ̇⁺, Φ̈⁻, Φ̈⁺: EquivalentBounds.from_solution, or zero
        if status == 0:
            for i in range(3):
                box[0, i] = -max(x[4 + i], 0.0)
                box[1, i] = max(x[1 + i], 0.0)
                box[2, i] = -max(x[10 + i], 0.0)
                box[3, i] = max(x[7 + i], 0.0)
        position, velocity, phi_ddot = _nfs(
            phi, phi_dot, phi_hat, box[0], box[1], box[2], box[3], dt
        )
    else:
        bias = qd_lower = qd_upper = qdd_lower = qdd_upper = np.zeros(6)
        status, x, out_basis, case, iterations, relax = -1, np.zeros(13), basis, -1, 0, False
        box = np.zeros((4, 3))
        position, velocity, phi_ddot = zeros3, zeros3, zeros3
    qdd = _qdd(j_inv, j_dot_qd, o_r_t, acceleration, omega, alpha, phi, phi_dot, phi_ddot)
    passes = _passes(
        q, qd, qdd, q_prev, q_before, consts[_CHECK_LO:_CHECK_HI], consts[_CHECK_HI:_DT], dt
    )
    out = np.empty(N_EBE)
    for j in range(6):
        out[j], out[6 + j], out[12 + j] = q[j], qd[j], qdd[j]
        out[52 + j], out[58 + j], out[64 + j] = bias[j], qd_lower[j], qd_upper[j]
        out[70 + j], out[76 + j] = qdd_lower[j], qdd_upper[j]
    for i in range(3):
        out[18 + i], out[21 + i], out[24 + i] = position[i], velocity[i], phi_ddot[i]
        for r in range(4):
            out[27 + 3 * r + i] = box[r, i]
    for i in range(13):
        out[39 + i] = x[i]
    return status, case, iterations, relax, passes, out_basis, out


@njit(cache=True, nogil=True)
def _passes(q, qd, qdd, q_prev, q_before, lower, upper, dt):  # pragma: no cover - compiled
    """Whether the command passes :func:`sas_base.checks.check_command` (same arithmetic)."""
    dt2 = dt * dt
    for j in range(6):
        values = (
            q[j],
            qd[j],
            qdd[j],
            (q[j] - q_prev[j]) / dt,
            (q[j] - 2.0 * q_prev[j] + q_before[j]) / dt2,
        )
        for k in range(5):
            if not lower[6 * k + j] <= values[k] <= upper[6 * k + j]:
                return False
    return True


def pack_constants(q_lower, q_upper, ebe_bounds, limits: CommandLimits) -> np.ndarray:
    """:func:`ebe_kernel`'s ``consts``.

    Joint ranges [rad], the EBE's bounds, the checks' 30 bounds each side (``limits``, in
    :data:`sas_base.checks.QUANTITIES` order) and dt [s].
    """
    b = ebe_bounds
    consts = np.concatenate(
        [
            q_lower,
            q_upper,
            b.qd_lower,
            b.qd_upper,
            b.qdd_lower,
            b.qdd_upper,
            *limits.flat,
            [limits.dt],
        ]
    ).astype(float)
    if consts.shape != (N_CONSTS,):
        raise ValueError(f"chain constants: expected {N_CONSTS} values, got {consts.shape}")
    consts.setflags(write=False)
    return consts
