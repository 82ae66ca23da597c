import math

import numpy as np
import pytest

from sas_base.rotations import rpy_to_matrix
from sas_service.core.errors import ParameterError
from sas_service.core.modifier import ModifierParams, OrientationModifier, search_directions

NOMINAL = rpy_to_matrix(np.array([math.pi / 2, 0.0, math.pi / 2]))


def test_26_unit_directions():
    d = search_directions()
    assert d.shape == (26, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert len({tuple(np.sign(v)) for v in d}) == 26


def test_gain_eq8_and_its_extremes():
    p = ModifierParams()
    assert p.gain(0.4, 0.0) == pytest.approx((7 / 450 * 0.4 + 2 / 4500) / (17 / 1000))  # eq. (9)
    assert p.gain(0.0, 0.0) == pytest.approx((2 / 4500) / (17 / 1000))  # eq. (10)
    assert p.gain(0.4, 0.2) < p.gain(0.4, 0.1) < p.gain(0.4, 0.0)
    assert p.gain(0.4, -0.1) == p.gain(0.4, 0.1)


def test_parameters_are_validated():
    with pytest.raises(ParameterError, match="radius"):
        ModifierParams(radius=0.0)
    with pytest.raises(ParameterError, match="c1"):
        ModifierParams(c1=-1.0)


def test_best_direction_is_the_one_that_increases_q5_most(model):
    """Brute force over the 26 candidates with the full IK agrees with the OM."""
    om = OrientationModifier(model, ModifierParams())
    position = np.array([0.02, 0.83, 1.12])
    seed = np.radians([90.0, -30.0, -28.0, 10.0, 3.0, -10.0])
    q = model.inverse(position, NOMINAL, seed).q
    result = om(position, NOMINAL, q, speed=0.4)
    bends = [
        abs(model.inverse(position, NOMINAL @ rpy_to_matrix(1e-3 * d), q).q[4])
        for d in search_directions()
    ]
    assert result.direction == int(np.argmax(bends))
    assert max(bends) > abs(q[4])
    np.testing.assert_allclose(
        result.phi_hat, ModifierParams().gain(0.4, q[4]) * search_directions()[result.direction]
    )
    # the paper's path: rotating about the approach axis (γ) cannot move the wrist
    assert result.phi_hat[2] == 0.0
