"""sas_base.rejoin: back onto the client's trajectory after an extrapolated tick, in bounds."""

import numpy as np
import pytest

from sas_base.rejoin import rejoin_step

DT = 0.002
QD = (np.full(6, -10.0), np.full(6, 10.0))
QDD = (np.full(6, -100.0), np.full(6, 100.0))


def _target(rng, ticks, use):
    """A smooth trajectory whose backward differences use ``use`` of the bounds."""
    t = np.arange(ticks) * DT
    w = rng.uniform(3.0, 8.0, 6)
    amp = use * np.minimum(10.0 / w, 100.0 / w**2)
    q = amp * np.sin(w * t[:, None] + rng.uniform(0, 6, 6))
    qd = np.diff(q, axis=0, prepend=q[:1]) / DT
    qdd = np.diff(qd, axis=0, prepend=qd[:1]) / DT
    return q, qd, qdd


@pytest.mark.parametrize("seed", range(20))
def test_never_leaves_the_bounds_and_rejoins(seed):
    rng = np.random.default_rng(seed)
    q, qd, qdd = _target(rng, 600, use=0.8)
    # the controller extrapolated a few ticks: the executed history is off the trajectory
    k0 = 10
    q_prev2 = q[k0 - 2] + rng.normal(0, 1e-4, 6)
    q_prev = q[k0 - 1] + rng.normal(0, 3e-4, 6)
    joined_at = None
    for k in range(k0, 600):
        out = rejoin_step(q_prev, q_prev2, q[k], q[k - 1], q[k - 2], QD, QDD, DT)
        assert out.feasible
        q_out = np.asarray(out.q)
        # the controller's own checks: backward differences against what it executed
        vel = (q_out - q_prev) / DT
        acc = (q_out - 2 * q_prev + q_prev2) / DT**2
        assert np.all(np.abs(vel) <= 10.0) and np.all(np.abs(acc) <= 100.0), (k, vel, acc)
        np.testing.assert_allclose(out.qd, vel, atol=1e-6)
        np.testing.assert_allclose(out.qdd, acc, atol=1e-3)
        q_prev2, q_prev = q_prev, q_out
        if out.joined and joined_at is None:
            joined_at = k
    assert joined_at is not None and joined_at - k0 < 100, joined_at
    np.testing.assert_allclose(q_prev, q[599], atol=1e-9)


def test_says_when_the_rate_bound_cannot_be_kept():
    # executed at the velocity bound, target at it too, moving away: no input keeps the rate
    q_prev2, q_prev = np.zeros(6), np.full(6, 10.0 * DT)
    target = np.full(6, 2 * 10.0 * DT) - 0.05
    back = target + 9.9 * DT  # the target moves at -9.9 rad/s, steadily
    out = rejoin_step(q_prev, q_prev2, target, back, back + 9.9 * DT, QD, QDD, DT)
    assert not out.feasible
