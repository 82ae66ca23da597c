"""The URDF of config/: DH lengths, ranges, masses, and the tool that puts the wrist
singularity at the paper's point."""

import math

import numpy as np
import pinocchio as pin
import pytest

from sas_base.rotations import rpy_to_matrix

PAPER_SINGULAR_POINT = np.array([0.0, 0.83, 1.077])
NOMINAL = rpy_to_matrix(np.array([math.pi / 2, 0.0, math.pi / 2]))


def test_dh_lengths_are_the_public_ones(model):
    g = model.geometry
    assert (g.d1, g.a1, g.a2, g.a3, g.d4, g.d6) == (0.450, 0.150, 0.590, 0.130, 0.64707, 0.095)


def test_joint_ranges_map_to_comau_ranges(model):
    deg = np.degrees
    lower, upper = deg(model.lower), deg(model.upper)
    # Comau J3 = q3 - 90 deg; the others are equal
    comau_lower = lower - np.array([0, 0, 90, 0, 0, 0])
    comau_upper = upper - np.array([0, 0, 90, 0, 0, 0])
    np.testing.assert_allclose(comau_lower, [-170, -85, -170, -210, -130, -2700], atol=1e-4)
    np.testing.assert_allclose(comau_upper, [170, 155, 0, 210, 130, 2700], atol=1e-4)


def test_total_mass_is_near_170_kg(model):
    total = sum(inertia.mass for inertia in model.model.inertias)
    assert 160.0 <= total <= 180.0


def test_tool_length_derivation(model):
    """The tool length solves |shoulder - elbow| = a2 with the forearm horizontal along +y."""
    g = model.geometry
    tool = model.model.frames[model.tool_frame_id].placement
    length = tool.translation[0]
    elbow_y = PAPER_SINGULAR_POINT[1] - length - g.d6 - g.d4
    elbow_z = PAPER_SINGULAR_POINT[2] - g.a3
    assert math.hypot(elbow_y - g.a1, elbow_z - g.d1) == pytest.approx(g.a2, abs=1e-6)
    assert 0.25 < length < 0.26
    # the flange axis (link_6 x) is the tool's -z
    np.testing.assert_allclose(tool.rotation @ np.array([0, 0, -1.0]), [1, 0, 0], atol=1e-12)


def test_wrist_singularity_is_at_the_paper_point(model):
    seed = np.radians([90.0, -30.0, -30.0, 0.0, 10.0, 0.0])
    result = model.inverse(PAPER_SINGULAR_POINT, NOMINAL, seed)
    assert result.ok
    assert abs(result.q[4]) < 1e-4  # q5 = 0 to within 0.006 deg
    # put the wrist exactly at q5 = 0 (q4 + q6 unchanged) and look where the tool is
    q_singular = result.q.copy()
    q_singular[4] = 0.0
    position, rotation = model.forward(q_singular)
    assert np.linalg.norm(position - PAPER_SINGULAR_POINT) < 1e-3
    assert np.abs(rotation - NOMINAL).max() < 1e-4
    # it is a singular configuration of the Jacobian, inside every joint range
    singular_values = np.linalg.svd(model.jacobian(q_singular), compute_uv=False)
    assert singular_values.min() < 1e-9 * singular_values.max()
    assert np.all(q_singular >= model.lower) and np.all(q_singular <= model.upper)


def test_pinocchio_sees_the_tool_frame(model):
    assert model.model.frames[model.tool_frame_id].name == "tool"
    assert model.model.frames[model.tool_frame_id].type == pin.FrameType.BODY
