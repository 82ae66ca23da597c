"""The hybrid's clock, interpolation and plan (sas_service.core.time_scaling,
sas_service.core.hybrid)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sas_base import wire
from sas_base.config import load_bounds
from sas_base.messages import CartesianReference
from sas_service.core.errors import ParameterError
from sas_service.core.time_scaling import (
    PathClock,
    TimeScalingParams,
    clock_step,
    rate_change_room,
    reference_at,
)
from sas_stack.config import load_scenario, with_time_scaling
from sas_stack.lab import scan
from sas_stack.lab.csas import backward_differences
from sas_stack.run.simulate import references_of, simulate

DT = 0.002
# random line 20 of `scan random --seed 1`: the SAS alone stops at tick 590 (joint 4
# acceleration, B2); the hybrid holds it
LINE_START = (0.141215, 0.635579, 1.148435)
LINE_END = (-0.129109, 1.041027, 1.036470)


def _line_case(time_scaling: bool) -> scan.ScanCase:
    return scan.ScanCase(
        0, "random", LINE_START, LINE_END, 0.3245, "B2", "on", 0.0186, time_scaling
    )


def test_nominal_clock_gives_the_buffered_reference_itself():
    refs = {r.tick: r for r in references_of(load_scenario("paper-test1"))[:10]}
    assert reference_at(refs, PathClock(4.0), 4, DT) is refs[4]


def test_interpolated_reference_is_on_the_path_and_scaled():
    refs = {r.tick: r for r in references_of(load_scenario("paper-test1"))}
    a, b = refs[600], refs[601]
    ref = reference_at(refs, PathClock(600.25, 0.5, -1.0), 900, DT)
    assert ref.tick == 900 and ref.t == pytest.approx(900 * DT)
    # the line is straight: the interpolated point lies between the two, on it
    d = b.position_tool_in_base - a.position_tool_in_base
    off = ref.position_tool_in_base - a.position_tool_in_base
    assert np.linalg.norm(np.cross(d, off)) < 1e-12
    assert off @ d / (d @ d) == pytest.approx(0.25, abs=1e-3)
    v = 0.75 * a.velocity_tool_in_base + 0.25 * b.velocity_tool_in_base
    acc = 0.75 * a.acceleration_tool_in_base + 0.25 * b.acceleration_tool_in_base
    np.testing.assert_allclose(ref.velocity_tool_in_base, 0.5 * v)
    np.testing.assert_allclose(ref.acceleration_tool_in_base, 0.25 * acc - v)


def test_clock_stays_nominal_without_a_target_below_one():
    params = TimeScalingParams(enabled=True)
    clock = PathClock(7.0)
    for _ in range(100):
        clock = clock_step(clock, 1.0, (0.0, 0.0), params, DT)
    assert clock == PathClock(107.0)


def test_clock_law_keeps_its_bounds(rng):
    """Seeded draws: ṡ in [min_rate, 1], s̈ within the room and its bound, s never back."""
    params = TimeScalingParams(enabled=True, max_rate_change=3.0)
    clock = PathClock(0.0)
    for _ in range(5000):
        target = float(rng.uniform(-0.5, 1.5))
        low = float(rng.uniform(-5.0, 0.5))
        room = (low, low + float(rng.uniform(0.0, 6.0)))
        after = clock_step(clock, target, room, params, DT, last=10**6)
        assert params.min_rate <= after.rate <= 1.0
        assert abs(after.rate_change) <= params.max_rate_change + 1e-9
        if room[0] <= 0.0 <= room[1] or after.rate in (1.0, params.min_rate):
            pass  # the snap to 1 and the floor may leave the room by their small step
        elif max(room[0], -3.0) <= min(room[1], 3.0):  # else s̈ is kept, within its bound
            assert room[0] - 1e-9 <= after.rate_change <= room[1] + 1e-9
        assert after.s > clock.s
        clock = after


def test_rate_change_room_keeps_each_joint_within_its_share(rng):
    lower, upper = -np.full(6, 40.0), np.full(6, 40.0)
    for _ in range(500):
        qd = rng.uniform(-8, 8, 6)
        qdd = rng.uniform(-39, 39, 6)
        clock = PathClock(0.0, float(rng.uniform(0.1, 1.0)), float(rng.uniform(-2, 2)))
        low, high = rate_change_room(qd, qdd, clock, lower, upper, 0.5)
        assert low <= clock.rate_change <= high
        for change in (low, high):
            after = qdd + qd / clock.rate * (change - clock.rate_change)
            room_up, room_down = 0.5 * (upper - qdd), 0.5 * (qdd - lower)
            assert np.all(after - qdd <= room_up + 1e-9)
            assert np.all(qdd - after <= room_down + 1e-9)


def test_parameters_are_validated():
    with pytest.raises(ParameterError, match="time_scaling.min_rate"):
        TimeScalingParams(min_rate=0.0)
    with pytest.raises(ParameterError, match="time_scaling.rewind_ticks"):
        TimeScalingParams(rewind_ticks=300, plan_ticks=250)


def test_a_line_the_sas_alone_holds_is_not_slowed(model):
    """paper-test1: the same commands, bit for bit, with the hybrid on."""
    base = load_scenario("paper-test1")
    runs = []
    for on in (False, True):
        commands = []
        result = simulate(
            with_time_scaling(base, on),
            model,
            observers=[lambda ref, out, c=commands: c.append(out.command.q.copy())],
        )
        assert result.verdict.held
        runs.append(np.array(commands))
        assert result.summary["time_scaling"]["time_lost_s"] == 0.0
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_hybrid_holds_a_line_the_sas_alone_stops_on(model):
    scan._init_worker("paper-test1", "auto")
    base = scan._WORKER["base"]
    alone = simulate(scan.scenario_of(base, _line_case(False)), model)
    assert alone.verdict.kind == "bound_stop"
    scenario = scan.scenario_of(base, _line_case(True))
    commands, positions = [], []

    def keep(ref: CartesianReference, out) -> None:
        commands.append(out.command.q.copy())
        positions.append(ref.position_tool_in_base.copy())

    result = simulate(scenario, model, observers=[keep])
    assert result.verdict.held, result.verdict.line()
    ts = result.summary["time_scaling"]
    assert ts["scaled"] and 0.0 < ts["time_lost_s"] < 10.0 and ts["replays"] >= 1
    assert result.summary["max_deviation_deg"] <= 10.0
    # independently, from the commanded q: bounds by backward differences, and on the line
    q = np.array(commands)
    q_start = np.radians(result.summary["preflight"]["chosen"]["q_start_deg"])
    velocity, acceleration = backward_differences(q, q_start, DT)
    bounds = load_bounds("B2")
    assert np.all(velocity <= bounds.qd_upper + 1e-9) and np.all(velocity >= bounds.qd_lower - 1e-9)
    assert np.all(acceleration <= bounds.qdd_upper * 1.0001)
    assert np.all(acceleration >= bounds.qdd_lower * 1.0001)
    start, end = np.array(LINE_START), np.array(LINE_END)
    axis = (end - start) / np.linalg.norm(end - start)
    for qk in q[::25]:
        p, _ = model.forward(qk)
        off = p - start
        assert np.linalg.norm(off - (off @ axis) * axis) < 1e-6
    # and the commands ran the path in order, to its end
    along = [(p - start) @ axis for p in positions]
    assert np.diff(along).min() >= -1e-9, np.diff(along).min()
    assert along[-1] == pytest.approx(np.linalg.norm(end - start), abs=1e-6)


def test_telemetry_carries_the_path_clock_and_rejects_a_bad_rate():
    values = [0.0] * 25 + [1.0, 0.01, 0.7, -0.2]
    payload = wire.encode_telemetry_values(10, 0.02, False, "ok", "off", "off", 0, 5, values)
    tel = wire.decode_telemetry(payload)
    assert isinstance(tel, wire.Telemetry)
    assert (tel.s, tel.rate, tel.rate_change) == (0.01, 0.7, -0.2)
    bad = wire.encode_telemetry_values(
        10, 0.02, False, "ok", "off", "off", 0, 5, values[:27] + [1.5, 0.0]
    )
    rejected = wire.decode_telemetry(bad)
    assert isinstance(rejected, wire.Rejection) and "rate" in rejected.reason
    late = wire.encode_telemetry_values(
        10, 0.02, False, "ok", "off", "off", 0, 5, values[:26] + [0.5, 1.0, 0.0]
    )
    assert isinstance(wire.decode_telemetry(late), wire.Rejection)  # s beyond t


def test_the_configuration_section_is_validated_with_one_line(tmp_path):
    from sas_base.config import ConfigError

    text = open(load_scenario("paper-test1").source).read()
    good = tmp_path / "good.toml"
    good.write_text(text + "[sas.time_scaling]\nenabled = true\nmax_deviation_deg = 8.0\n")
    params = load_scenario(str(good)).params.time_scaling
    assert params.enabled and params.max_deviation_deg == 8.0
    bad = tmp_path / "bad.toml"
    bad.write_text(text + "[sas.time_scaling]\nmin_rate = 0.0\n")
    with pytest.raises(ConfigError, match=r"time_scaling.min_rate: need \(0.0, 1.0\], got 0.0"):
        load_scenario(str(bad))
    with pytest.raises(ConfigError) as refused:  # said where the value was set: the scenario
        load_scenario(str(bad))
    assert str(refused.value).startswith("[sas.time_scaling]: ")
    assert "sas.toml" not in str(refused.value)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(text + "[sas.time_scaling]\nbudget = 3\n")
    with pytest.raises(ConfigError, match="budget"):
        load_scenario(str(unknown))


def test_the_cli_takes_on_or_off_only():
    from tests.stack_helpers import cli

    done = cli("simulate", "paper-test1", "--time-scaling", "maybe")
    assert done.returncode == 2 and "--time-scaling" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["simulate", "paper-test1", "--time-scaling", "off", "--max-deviation", "3"], "add --"),
        (["simulate", "paper-test1", "--sas", "paper", "--max-deviation", "3"], "add --"),
        (["run", "paper-test1", "--sas", "off", "--max-deviation", "3"], "add --time-scaling"),
        (["simulate", "paper-test1", "--time-scaling", "on", "--max-deviation", "50"], "[0, 45]"),
        (["simulate", "paper-test1", "--time-scaling", "on", "--max-deviation", "nan"], "[0, 45]"),
        (["run", "paper-test1", "--max-deviation", "-1"], "[0, 45]"),
        (
            ["scan", "random", "--count", "1", "--out", "x.csv", "--time-scaling", "off"]
            + ["--max-deviation", "2"],
            "hybrid",
        ),
        (["paper", "fig7", "--max-deviation", "2"], "only table1 and fig9"),
        (["paper", "pareto", "--budgets", "0,50"], "--budgets"),
    ],
)
def test_the_budget_is_checked_in_one_line(args, says, tmp_path):
    from tests.stack_helpers import cli

    done = cli(*args, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert says in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert "Traceback" not in done.stderr


def test_a_budget_caps_the_deviation_and_zero_is_the_time_law_alone(model):
    scan._init_worker("paper-test1", "auto")
    base = scan._WORKER["base"]
    for budget in (0.0, 2.0):
        case = dataclasses.replace(_line_case(True), max_deviation_deg=budget)
        result = simulate(scan.scenario_of(base, case), model)
        assert result.verdict.held, result.verdict.line()
        assert result.summary["max_deviation_deg"] <= budget + 1e-9
        assert result.summary["time_scaling"]["time_lost_s"] > 0.0
