import math

import numpy as np
import pytest

from planner.path import PathError, Polyline
from planner.planner import CartesianPlanner, PlannerSpec
from planner.time_law import TimeLawError, TimeLawLimits
from sas_base.rotations import rpy_to_matrix

R0 = rpy_to_matrix(np.array([math.pi / 2, 0.0, math.pi / 2]))


def sample(planner):
    return [planner.reference(k) for k in range(planner.n_ticks)]


def test_line_with_jerk_limited_time_law():
    path = Polyline.through([[0.65, 0.83, 1.12], [-0.2, 0.83, 1.12]])
    limits = TimeLawLimits(0.4, 2.0, 20.0)
    planner = CartesianPlanner(PlannerSpec(path, limits, R0, R0))
    refs = sample(planner)
    p = np.array([r.position_tool_in_base for r in refs])
    v = np.array([r.velocity_tool_in_base for r in refs])
    a = np.array([r.acceleration_tool_in_base for r in refs])
    np.testing.assert_allclose(p[0], [0.65, 0.83, 1.12])
    np.testing.assert_allclose(p[-1], [-0.2, 0.83, 1.12], atol=1e-12)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() == pytest.approx(0.4, abs=1e-9)
    assert np.linalg.norm(a, axis=1).max() <= 2.0 + 1e-9
    # velocity and acceleration are the derivatives of position (central differences)
    dt = 0.002
    np.testing.assert_allclose((p[2:] - p[:-2]) / (2 * dt), v[1:-1], atol=2e-3)
    np.testing.assert_allclose((v[2:] - v[:-2]) / (2 * dt), a[1:-1], atol=0.05)
    assert all(r.t == pytest.approx(r.tick * dt) for r in refs)
    assert all(np.all(r.angular_velocity == 0) for r in refs)


def test_polyline_stops_at_corners_and_interpolates_orientation():
    path = Polyline.through([[0.5, 0.5, 1.0], [0.5, 0.7, 1.0], [0.3, 0.7, 1.1]])
    r_end = R0 @ rpy_to_matrix(np.array([0.2, -0.1, 0.3]))
    planner = CartesianPlanner(PlannerSpec(path, TimeLawLimits(0.3, 1.0, 10.0), R0, r_end))
    refs = sample(planner)
    corner = min(refs, key=lambda r: np.linalg.norm(r.position_tool_in_base - path.points[1]))
    assert np.linalg.norm(corner.velocity_tool_in_base) < 1e-4  # at rest (to one tick)
    np.testing.assert_allclose(refs[0].oRtool, R0, atol=1e-12)
    np.testing.assert_allclose(refs[-1].oRtool, r_end, atol=1e-9)
    # ω is the derivative of the orientation
    import pinocchio as pin

    k = len(refs) // 3
    omega_fd = pin.log3(refs[k + 1].oRtool @ refs[k - 1].oRtool.T) / 0.004
    np.testing.assert_allclose(refs[k].angular_velocity, omega_fd, atol=1e-3)


def test_bad_paths_and_limits():
    with pytest.raises(PathError, match="at least two"):
        Polyline.through([[0, 0, 0]])
    with pytest.raises(PathError, match="coincide"):
        Polyline.through([[0, 0, 0], [0, 0, 0]])
    with pytest.raises(PathError, match="not a list"):
        Polyline.through([["a", 0, 0], [1, 0, 0]])
    with pytest.raises(TimeLawError, match="speed: must be a positive"):
        TimeLawLimits(-1.0, 1.0, 1.0)


def _numpy_reference(planner, tick):
    """The sampling written with NumPy arrays (the planner's former code): the oracle."""
    import bisect

    import pinocchio as pin

    spec = planner.spec
    t = tick * spec.dt
    tm = min(max(t - spec.dwell, 0.0), planner.motion_duration)
    starts = np.concatenate([[0.0], np.cumsum([law.duration for law in planner._laws])])
    arcs = np.concatenate([[0.0], np.cumsum(spec.path.segment_lengths)])
    seg = min(bisect.bisect_right(starts, tm) - 1, len(planner._laws) - 1)
    s, sd, sdd = planner._laws[seg].sample(tm - starts[seg])
    if t - spec.dwell > planner.motion_duration or t < spec.dwell:
        sd, sdd = 0.0, 0.0
    direction = spec.path.segment_direction(seg)
    total = spec.path.length
    delta = pin.log3(spec.oRstart.T @ spec.oRend)
    if np.linalg.norm(delta) < 1e-12:
        rotation = spec.oRstart
    else:
        rotation = spec.oRstart @ pin.exp3((arcs[seg] + s) / total * delta)
    world = spec.oRstart @ delta if np.linalg.norm(delta) >= 1e-12 else np.zeros(3)
    return np.concatenate(
        [
            spec.path.points[seg] + s * direction,
            sd * direction,
            sdd * direction,
            rotation.ravel(),
            world * (sd / total),
            world * (sdd / total),
        ]
    )


@pytest.mark.parametrize("rotating", [False, True])
def test_float_sampling_is_bit_for_bit_the_numpy_one_and_encodes_the_same(rotating):
    from sas_base import wire

    path = Polyline.through([[0.5, 0.5, 1.0], [0.5, 0.7, 1.0], [0.3, 0.7, 1.1]])
    r_end = R0 @ rpy_to_matrix(np.array([0.2, -0.1, 0.3])) if rotating else R0
    planner = CartesianPlanner(PlannerSpec(path, TimeLawLimits(0.3, 1.0, 10.0), R0, r_end))
    for tick in range(planner.n_ticks):
        t, values = planner.values(tick)
        assert t == tick * planner.spec.dt
        np.testing.assert_array_equal(values, _numpy_reference(planner, tick))
        last = tick == planner.n_ticks - 1
        payload = wire.encode_reference_values(tick, t, values, last=last)
        assert payload == wire.encode_reference(planner.reference(tick), last=last)
        decoded = wire.decode_reference(payload)
        assert decoded.last == last and decoded.reference.tick == tick
    with pytest.raises(ValueError, match="24 values"):
        wire.encode_reference_values(0, 0.0, values[:-1])
