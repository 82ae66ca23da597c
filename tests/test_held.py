"""The monitor's held telemetry (``monitor.recording.held``): rows wait for their tick to run."""

import numpy as np

from monitor.recording.held import TELEMETRY_HELD, HeldTelemetry


def _rows(first: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    ticks = np.arange(first, first + count)
    return ticks, np.column_stack([ticks, ticks * 0.5]).astype(float)


def _held(held: HeldTelemetry) -> int:
    return sum(len(t) for t, _ in held._held)


def test_rows_come_back_once_their_tick_ran_and_never_before():
    held = HeldTelemetry()
    assert held.add(*_rows(0, 25)) == []
    out = held.release(9)
    assert [t.tolist() for t, _ in out] == [list(range(10))]
    later = held.add(*_rows(25, 25))  # ticks 25-49: none ran yet
    assert later == [] and _held(held) == 40
    out = held.release(30)
    assert np.concatenate([t for t, _ in out]).tolist() == list(range(10, 31))
    # rows of a tick that ran before they came are released at once
    assert [t.tolist() for t, _ in held.add(*_rows(5, 3))] == [[5, 6, 7]]


def test_a_robot_that_never_runs_leaves_the_bound_held_not_half_of_it():
    held = HeldTelemetry()
    for k in range(200):  # 10,000 rows in bundles of 50: the newest 5,000 stay
        held.add(*_rows(50 * k, 50))
    assert _held(held) == TELEMETRY_HELD and held._held_rows == TELEMETRY_HELD
    assert min(t.min() for t, _ in held._held) == 10_000 - TELEMETRY_HELD


def test_the_count_held_is_exact_and_bounded_over_seeded_draws():
    rng = np.random.default_rng(7)
    held, tick, executed = HeldTelemetry(), 0, -1
    for _ in range(2_000):
        count = int(rng.integers(1, 60))
        held.add(*_rows(tick, count))
        tick += count
        if rng.random() < 0.3:  # the robot runs on, now and then
            executed = min(tick, executed + int(rng.integers(0, 200)))
            held.release(executed)
        assert held._held_rows == _held(held)  # the count is what is held
        assert _held(held) <= max(TELEMETRY_HELD, count)  # the newest bundle always stays
