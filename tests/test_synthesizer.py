"""OS (eqs. 11-14) against finite differences of ⁰_TR(t) R(Φ(t))."""

import numpy as np
import pinocchio as pin

from sas_base.rotations import rpy_to_matrix
from sas_service.core.synthesizer import synthesize


def test_angular_velocity_and_acceleration_by_finite_differences(rng):
    h = 1e-4
    for _ in range(100):
        w0, w1 = rng.normal(size=3), rng.normal(size=3)  # ω_T(t) = w0 + w1 t
        p0, p1, p2 = rng.uniform(-0.3, 0.3, 3), rng.normal(size=3), rng.normal(size=3)
        r0 = rpy_to_matrix(rng.uniform(-3, 3, 3))

        def nominal(t, r0=r0, w0=w0, w1=w1):
            return r0 @ pin.exp3(pin.log3(r0.T @ r0)) @ pin.exp3(0 * w0) if t == 0 else None

        # integrate the nominal orientation with ω(t) = w0 + w1 t (world frame)
        def orient(t, r0=r0, w0=w0, w1=w1):
            steps = 200
            r = r0.copy()
            dt = t / steps
            for k in range(steps):
                tm = (k + 0.5) * dt
                r = pin.exp3((w0 + w1 * tm) * dt) @ r
            return r

        def phi(t, p0=p0, p1=p1, p2=p2):
            return p0 + p1 * t + 0.5 * p2 * t * t

        def modified(t):
            return orient(t) @ rpy_to_matrix(phi(t))

        out = synthesize(orient(0.0), w0, w1, phi(0.0), p1, p2)
        np.testing.assert_allclose(out.oRtool, modified(0.0), atol=1e-12)
        omega = lambda t: pin.log3(modified(t + h) @ modified(t - h).T) / (2 * h)  # noqa: E731
        np.testing.assert_allclose(out.angular_velocity, omega(0.0), atol=1e-5)
        alpha = (omega(h) - omega(-h)) / (2 * h)
        np.testing.assert_allclose(out.angular_acceleration, alpha, atol=1e-3)
