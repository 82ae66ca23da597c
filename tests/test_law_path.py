"""The planned law's joint path (sas_service.core.law_path)."""

from __future__ import annotations

import numpy as np
import pytest

from sas_service.core.law_path import PHI_TICKS, PlanDeviation, between
from sas_service.core.time_scaling import PathClock, reference_at
from sas_stack.config import load_scenario
from sas_stack.run.simulate import references_of

DT = 0.002


@pytest.mark.parametrize("f", [0.1, 0.37, 0.5, 0.93])
def test_a_pose_between_two_references_is_the_clocks_own(f):
    refs = {r.tick: r for r in references_of(load_scenario("paper-test1"))[200:260]}
    for tick in (200, 231, 258):
        position, rotation = between(refs[tick].values(), refs[tick + 1].values(), f, DT)
        ref = reference_at(refs, PathClock(tick + f, 0.5), tick, DT)
        np.testing.assert_allclose(position, ref.position_tool_in_base, atol=1e-12)
        np.testing.assert_allclose(rotation, ref.oRtool, atol=1e-12)


def test_the_deviation_follows_the_plan_then_goes_on_to_phi_hat_without_a_kink():
    s = np.arange(100.0, 110.0)
    phi = np.outer(s - 100.0, [1e-3, -2e-3, 0.0])  # moving at (1, -2, 0) mrad a tick
    deviation = PlanDeviation.of(s, phi, np.array([0.05, -0.05, 0.01]))
    assert deviation.at(104.5) == pytest.approx([4.5e-3, -9e-3, 0.0])
    end, after = np.array(deviation.at(109.0)), np.array(deviation.at(109.0 + 1e-3))
    np.testing.assert_allclose((after - end) / 1e-3, [1e-3, -2e-3, 0.0], rtol=1e-2, atol=1e-7)
    far = deviation.at(109.0 + 20 * PHI_TICKS)
    assert far == pytest.approx([0.05, -0.05, 0.01], abs=1e-6)
