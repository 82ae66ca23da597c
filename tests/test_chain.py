"""The cycle's two fused kernels (sas_service.core.chain) against the separate steps they fuse."""

import numpy as np
import pytest

from sas_base.checks import CommandLimits, check_command
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.rotations import rpy_to_matrix
from sas_service.core.bounds import (
    JointBounds,
    Objective,
    bound_terms,
    ebe_result,
    evaluate_bounds,
    joint_velocity_terms,
    objective_rows,
    range_velocity_limits,
    room_weights,
)
from sas_service.core.chain import (
    ebe_kernel,
    ebe_parts,
    pack_constants,
    velocity_kernel,
    velocity_parts,
)
from sas_service.core.filters import FilterState, filter_step
from sas_service.core.linalg import inverse_or_raise
from sas_service.core.lp import MAX_ITERATIONS, NO_BASIS
from sas_service.core.synthesizer import joint_acceleration

DT = 0.002  # [s]


@pytest.fixture(scope="module")
def model():
    return RobotModel(urdf_path())


def _draw(rng, model):
    """A configuration near the wrist singularity, a reference, a deviation and its rates."""
    q = rng.uniform(model.lower * 0.8, model.upper * 0.8)
    q[4] = rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 0.4)  # [rad]
    o_r_t = rpy_to_matrix(rng.uniform(-np.pi, np.pi, 3))
    values = np.concatenate(
        [
            rng.normal(0.0, 0.5, 3),  # p [m] (unused by the kernels)
            rng.normal(0.0, 0.5, 3),  # v [m/s]
            rng.normal(0.0, 2.0, 3),  # a [m/s²]
            o_r_t.ravel(),
            rng.normal(0.0, 0.3, 3),  # ω [rad/s]
            rng.normal(0.0, 1.0, 3),  # α [rad/s²]
        ]
    )
    phi = rng.normal(0.0, 0.1, 3) * rng.integers(2)
    phi_dot = rng.normal(0.0, 0.3, 3) * rng.integers(2)
    phi_hat = rng.normal(0.0, 0.15, 3)
    return q, o_r_t, values, phi, phi_dot, phi_hat


@pytest.mark.parametrize("objective", [Objective.HALF_WIDTHS, Objective.DIRECTED])
def test_the_fused_kernels_give_the_separate_steps_results(model, objective):
    rng = np.random.default_rng(2025)
    bounds = JointBounds.symmetric(10.0, 100.0)
    ebe_bounds = JointBounds.symmetric(9.8, 98.0)
    limits = CommandLimits.of(model.lower, model.upper, bounds, DT)
    consts = pack_constants(model.lower, model.upper, ebe_bounds, limits)
    template = objective_rows(objective, 10.0)
    outcomes = {"relaxed": 0, "passes": 0, "fails": 0}
    basis = None
    for _ in range(400):
        q, o_r_t, values, phi, phi_dot, phi_hat = _draw(rng, model)
        jacobian = model.jacobian(q)
        j_inv = inverse_or_raise(jacobian)
        v, w, a, alpha = values[3:6], values[18:21], values[6:9], values[21:24]
        a_matrix, qd_nominal, qd = joint_velocity_terms(j_inv, o_r_t, v, w, phi, phi_dot)
        ok, chain = velocity_kernel(jacobian, o_r_t, values, phi, phi_dot)
        assert ok
        j_inv_k, a_k, qd_nom_k, qd_k = velocity_parts(chain)
        for mine, theirs in ((j_inv_k, j_inv), (a_k, a_matrix), (qd_nom_k, qd_nominal), (qd_k, qd)):
            np.testing.assert_array_equal(mine, theirs)
        j_dot_qd = model.jacobian_dot_qd(q, qd)
        limits_v = range_velocity_limits(q, model.lower, model.upper, ebe_bounds, DT)
        terms = bound_terms(
            j_inv, j_dot_qd, o_r_t, a, w, alpha, phi, phi_dot, a_matrix, qd_nominal, qd,
            ebe_bounds, limits_v,
        )  # fmt: skip
        weights = room_weights(phi_hat, phi, phi_dot) if objective is Objective.DIRECTED else None
        ebe = evaluate_bounds(terms, 10.0, objective, basis, weights)
        filt = filter_step(FilterState(phi, phi_dot, np.zeros(3)), phi_hat, ebe.bounds, DT)
        qdd = joint_acceleration(
            j_inv, j_dot_qd, o_r_t, a, w, alpha, phi, phi_dot, filt.acceleration
        )
        q_prev = q - qd * DT + rng.normal(0.0, 1e-4, 6)
        q_before = q_prev - qd * DT + rng.normal(0.0, 1e-5, 6)
        reason = check_command(limits, 0, q, qd, qdd, q_prev, q_before)
        rows, lp, box, (position, velocity, phi_ddot), command, passes = ebe_parts(ebe_kernel(
            chain, j_dot_qd, o_r_t, values, phi, phi_dot, phi_hat, q,
            q_prev, q_before, consts, template, template.shape[0] - 24,
            np.ones(3) if weights is None else weights,
            NO_BASIS if basis is None else basis, MAX_ITERATIONS, True,
        ))  # fmt: skip
        for mine, theirs in zip(
            rows,
            (terms.qdd_bias, terms.qd_lower, terms.qd_upper, terms.qdd_lower, terms.qdd_upper),
            strict=True,
        ):
            np.testing.assert_array_equal(mine, theirs)
        fused = ebe_result(basis, *lp, box)
        for mine, theirs in zip(fused.bounds, ebe.bounds, strict=True):
            np.testing.assert_array_equal(mine, theirs)
        assert (fused.status, fused.lp.status, fused.lp.case, fused.lp.iterations) == (
            ebe.status, ebe.lp.status, ebe.lp.case, ebe.lp.iterations
        )  # fmt: skip
        np.testing.assert_array_equal(fused.lp.x, ebe.lp.x)
        relax = lp[5]
        for mine, theirs in ((position, filt.position), (velocity, filt.velocity)):
            np.testing.assert_array_equal(mine, theirs)
        np.testing.assert_array_equal(phi_ddot, filt.acceleration)
        np.testing.assert_array_equal(command, np.concatenate([q, qd, qdd]))
        assert passes == (reason is None)
        outcomes["relaxed"] += relax
        outcomes["passes" if passes else "fails"] += 1
        basis = ebe.lp.basis
    # the draws reach both sides of every branch
    assert outcomes["relaxed"] > 10 and outcomes["passes"] > 10 and outcomes["fails"] > 10, outcomes


def test_the_inactive_chain_is_the_plain_joint_acceleration(model):
    """SAS off, no deviation: no LP, Φ̈ = 0, q̈ as eq. (20) with Φ ≡ 0."""
    rng = np.random.default_rng(7)
    bounds = JointBounds.symmetric(10.0, 100.0)
    limits = CommandLimits.of(model.lower, model.upper, bounds, DT)
    consts = pack_constants(model.lower, model.upper, bounds, limits)
    template = objective_rows(Objective.HALF_WIDTHS, 10.0)
    zero = np.zeros(3)
    for _ in range(50):
        q, o_r_t, values, _, _, _ = _draw(rng, model)
        ok, chain = velocity_kernel(model.jacobian(q), o_r_t, values, zero, zero)
        j_inv, _, _, qd = velocity_parts(chain)
        j_dot_qd = model.jacobian_dot_qd(q, qd)
        _, lp, _, filt, command, _ = ebe_parts(ebe_kernel(
            chain, j_dot_qd, o_r_t, values, zero, zero, zero, q, q, q,
            consts, template, 12, np.ones(3), NO_BASIS, MAX_ITERATIONS, False,
        ))  # fmt: skip
        assert lp[0] == -1 and not np.any(filt[2])
        expected = joint_acceleration(
            j_inv, j_dot_qd, o_r_t, values[6:9], values[18:21], values[21:24], zero, zero, zero
        )
        np.testing.assert_array_equal(command[12:], expected)
