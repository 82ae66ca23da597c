"""The cycle's compiled IK against the model's Python IK (the reference)."""

import math

import numpy as np

from sas_base.kinematics import Branch, IkStatus
from sas_service.core.ik import BranchIk


def test_compiled_ik_matches_the_model(model, rng):
    """3,000 random poses x every branch, seeds near and far, ranges checked or not."""
    ik = BranchIk(model)
    branches = list(Branch.every())
    statuses = {status: 0 for status in IkStatus}
    for _ in range(3000):
        q = rng.uniform(model.lower, model.upper)
        if rng.random() < 0.1:
            q[4] = 0.0  # exactly at the wrist singularity: joint 4 keeps the seed's value
        position, rotation = model.forward(q)
        if rng.random() < 0.05:
            position = position * 3.0  # out of reach
        seed = q + rng.normal(scale=rng.choice([0.01, 1.0, 5.0]), size=6)
        branch = branches[int(rng.integers(len(branches)))]
        check = bool(rng.random() < 0.7)
        expected = model.inverse_on_branch(position, rotation, seed, branch, check_ranges=check)
        got = ik(position, rotation, seed, branch, check_ranges=check)
        assert got.status is expected.status and got.joint == expected.joint
        np.testing.assert_allclose(got.q, expected.q, rtol=0, atol=1e-12)
        statuses[got.status] += 1
    assert all(count > 50 for count in statuses.values()), statuses  # every outcome was drawn


def test_compiled_ik_takes_fortran_and_read_only_arrays(model):
    q = np.array([0.3, 0.2, -0.4, 1.0, 0.7, -0.5])
    position, rotation = model.forward(q)
    frozen = position.copy()
    frozen.flags.writeable = False
    got = BranchIk(model)(frozen, np.asfortranarray(rotation), q, model.branch_of(q))
    assert got.ok
    np.testing.assert_allclose(got.q, q, atol=1e-9)
    assert math.isclose(got.q[4], 0.7, abs_tol=1e-9)
