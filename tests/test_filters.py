"""NFS properties: bounds never left, minimum-time convergence, no limit cycle."""

import math

import numpy as np

from sas_service.core.bounds import EquivalentBounds
from sas_service.core.filters import FilterState, filter_step, track

DT = 0.002


def minimum_time(distance, v_max, a_max):
    if distance > v_max**2 / a_max:
        return distance / v_max + v_max / a_max
    return 2.0 * math.sqrt(distance / a_max)


def run(x, v, r, bounds, steps):
    """Yield (x, v, u) for constant bounds (v_lo, v_hi, a_lo, a_hi)."""
    for _ in range(steps):
        u = track(x, v, r, *bounds, DT)
        yield x, v, u
        x, v = x + v * DT + 0.5 * u * DT * DT, v + u * DT


def test_converges_in_minimum_time_without_overshoot(rng):
    for _ in range(300):
        r = rng.uniform(-0.3, 0.3)
        v_max, a_max = rng.uniform(0.05, 2.0), rng.uniform(1.0, 100.0)
        bounds = (-v_max, v_max, -a_max, a_max)
        history, landed = [], None
        for k, (x, v, u) in enumerate(run(0.0, 0.0, r, bounds, 100000)):
            history.append((x, v, u))
            if landed is None and abs(x - r) < 1e-12 and abs(v) < 1e-12:
                landed = k
            if landed is not None and k > landed + 500:
                break
        assert landed is not None
        assert landed * DT <= minimum_time(abs(r), v_max, a_max) + 2 * DT
        overshoot = max((x - r) * math.copysign(1.0, r) for x, _, _ in history)
        assert overshoot < 1e-12
        # at rest on the reference the filter stays exactly there: no limit cycle
        assert all(u == 0.0 or abs(u) < 1e-9 for _, _, u in history[landed : landed + 500])


def test_asymmetric_bounds_are_kept(rng):
    for _ in range(300):
        v_lo, v_hi = -rng.uniform(0.0, 1.0), rng.uniform(0.0, 1.0)
        a_lo, a_hi = -rng.uniform(0.5, 50.0), rng.uniform(0.5, 50.0)
        bounds = (v_lo, v_hi, a_lo, a_hi)
        for _, v, u in run(0.0, 0.0, rng.uniform(-0.5, 0.5), bounds, 2000):
            assert a_lo <= u <= a_hi
            assert v_lo - 1e-12 <= v <= v_hi + 1e-12


def test_bounds_that_change_every_cycle_are_never_left(rng):
    """Random bounds each cycle (always containing 0) and a jumping reference."""
    for _ in range(50):
        state = FilterState.at_rest()
        reference = np.zeros(3)
        for k in range(3000):
            if k % 97 == 0:
                reference = rng.uniform(-0.2, 0.2, 3)
            scale = rng.uniform(0.5, 1.5)
            bounds = EquivalentBounds(
                velocity_lower=-scale * rng.uniform(0.1, 1.0, 3),
                velocity_upper=scale * rng.uniform(0.1, 1.0, 3),
                acceleration_lower=-rng.uniform(1.0, 20.0, 3),
                acceleration_upper=rng.uniform(1.0, 20.0, 3),
            )
            v = state.velocity
            velocity_inside = np.all((v >= bounds.velocity_lower) & (v <= bounds.velocity_upper))
            new = filter_step(state, reference, bounds, DT)
            assert np.all(new.acceleration >= bounds.acceleration_lower)
            assert np.all(new.acceleration <= bounds.acceleration_upper)
            if velocity_inside:
                assert np.all(new.velocity >= bounds.velocity_lower - 1e-12)
                assert np.all(new.velocity <= bounds.velocity_upper + 1e-12)
            else:
                # outside after the bounds moved: it heads back at the fastest allowed rate
                out_high = state.velocity > bounds.velocity_upper
                assert np.all(new.velocity[out_high] < state.velocity[out_high] + 1e-15)
            state = new


def test_zero_room_keeps_the_deviation_still():
    state = FilterState(np.array([0.01, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    new = filter_step(state, np.array([0.1, -0.1, 0.0]), EquivalentBounds.zero(), DT)
    np.testing.assert_array_equal(new.position, state.position)
    np.testing.assert_array_equal(new.acceleration, np.zeros(3))


def test_integration_is_exact_for_held_acceleration():
    state = FilterState(np.array([0.0, 0.1, -0.1]), np.array([0.5, 0.0, -0.2]), np.zeros(3))
    bounds = EquivalentBounds(-np.ones(3), np.ones(3), -10 * np.ones(3), 10 * np.ones(3))
    new = filter_step(state, np.array([1.0, 1.0, -1.0]), bounds, DT)
    np.testing.assert_allclose(
        new.position, state.position + state.velocity * DT + 0.5 * new.acceleration * DT**2
    )
    np.testing.assert_allclose(new.velocity, state.velocity + new.acceleration * DT)
