"""sas_service.shell.intake: the compiled clear-pass test never says less than check_pair."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from sas_base.messages import CartesianReference
from sas_base.reference_checks import check_pair, pair_tolerances
from sas_service.shell.intake import ReferenceIntake, pair_clear

DT = 0.002
FIELDS = (
    "position_tool_in_base",
    "velocity_tool_in_base",
    "acceleration_tool_in_base",
    "angular_velocity",
    "angular_acceleration",
)


def _pair(rng):
    """Two references a tick apart whose rates agree exactly (constant a and α)."""
    p, v, a = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    o_r = pin.exp3(rng.normal(size=3))
    omega, alpha = rng.normal(size=3), rng.normal(size=3)
    before = CartesianReference(1, DT, p, v, a, o_r, omega, alpha)
    # over the tick, ω grows by α dt; R turns by the mean ω (a base-frame rate)
    omega_after = omega + alpha * DT
    after = CartesianReference(
        2,
        2 * DT,
        p + (v + 0.5 * a * DT) * DT,
        v + a * DT,
        a,
        pin.exp3(0.5 * (omega + omega_after) * DT) @ o_r,
        omega_after,
        alpha,
    )
    return before, after


def _spoiled(rng, ref):
    """``ref`` with one field changed by a random amount, from harmless to gross."""
    field = FIELDS[rng.integers(len(FIELDS))]
    scale = 10.0 ** rng.uniform(-8, 0)
    if field == "position_tool_in_base":
        scale *= DT  # a position error of up to 2 mm: up to 1 m/s of Δp/dt
    return dataclasses.replace(ref, **{field: getattr(ref, field) + scale * rng.normal(size=3)})


@pytest.mark.parametrize("seed", range(4))
def test_the_intake_says_what_check_pair_says_on_seeded_pairs(seed):
    rng = np.random.default_rng(seed)
    tolerances = pair_tolerances()
    clear = faults = 0
    for _ in range(400):
        before, after = _pair(rng)
        if rng.uniform() < 0.8:
            after = _spoiled(rng, after)
        exact = check_pair(before, after, DT)
        fast = pair_clear(before.values(), after.values(), DT, tolerances)
        assert not (fast and exact is not None), f"passed what check_pair names: {exact}"
        intake = ReferenceIntake(DT)
        intake.add(before)
        assert intake.add(after) == exact
        clear += fast
        faults += exact is not None
    assert clear > 50 and faults > 50  # both sides of the tolerances were drawn


def test_a_half_turn_in_one_tick_goes_to_check_pair():
    rng = np.random.default_rng(7)
    before, after = _pair(rng)
    flipped = dataclasses.replace(after, oRtool=pin.exp3(np.array([0.0, 0.0, 3.1])) @ after.oRtool)
    assert not pair_clear(before.values(), flipped.values(), DT, pair_tolerances())
    intake = ReferenceIntake(DT)
    assert intake.add(before) is None
    fault = intake.add(flipped)
    assert fault is not None and fault.field == "omega" and fault == check_pair(before, flipped, DT)


def test_a_pair_arriving_out_of_order_is_checked_all_the_same():
    rng = np.random.default_rng(3)
    before, after = _pair(rng)
    after = dataclasses.replace(after, velocity_tool_in_base=after.velocity_tool_in_base + 1.0)
    intake = ReferenceIntake(DT)
    assert intake.add(after) is None  # its predecessor has not come yet
    fault = intake.add(before)
    assert fault is not None and fault == check_pair(before, after, DT)
    assert intake.first_fault(2) == fault
