"""The hybrid through the distributed stack: the same verdict and commands as ``simulate``."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from stack_helpers import line_scenario, options, run

from sas_stack.config import load_scenario, with_max_deviation, with_time_scaling
from sas_stack.run.simulate import simulate

# random line 20 of `scan random --seed 1` (18.6 mm from p̄, 0.32 m/s, B2): the SAS alone stops
# at tick 590, the hybrid holds it by slowing down
LINE = ((0.141215, 0.635579, 1.148435), (-0.129109, 1.041027, 1.036470))
SCENARIO = line_scenario(*LINE, 0.3245, "B2", "a line the SAS alone stops on, the hybrid holds")


@pytest.fixture(scope="module")
def line(tmp_path_factory):
    path = tmp_path_factory.mktemp("hybrid") / "hybrid-line.toml"
    path.write_text(SCENARIO)
    return path


def _trace(path):
    with open(path, newline="") as stream:
        rows = list(csv.reader(stream))
    return rows[0], rows[1:]


@pytest.mark.parametrize("timing", ["lockstep", "realtime"])
def test_the_stack_gives_the_hybrids_verdict_and_commands(tmp_path, model, line, timing):
    expected = simulate(
        with_time_scaling(load_scenario(str(line)), True), model, trace_path=tmp_path / "sim.csv"
    )
    assert expected.verdict.held and expected.summary["time_scaling"]["scaled"]
    result = run(
        options(
            tmp_path,
            scenario=str(line),
            time_scaling="on",
            timing=timing,
            deadline_policy="ur",
            monitor=False,
            trace=tmp_path / "stack.csv",
        )
    )
    s = result.summary
    if timing == "realtime" and s["verdict"]["kind"] == "communication":
        pytest.skip(f"the shared machine missed the realtime link: {s['verdict']['message']}")
    assert result.exit_code == 0, s["verdict"]
    assert s["verdict"]["held"] and s["cycles"] == expected.summary["cycles"]
    ts, sim_ts = s["time_scaling"], expected.summary["time_scaling"]
    assert ts["scaled"] and ts["slow_ticks"] == sim_ts["slow_ticks"]
    assert ts["time_lost_s"] == pytest.approx(sim_ts["time_lost_s"], abs=1e-9)
    assert ts["min_rate"] == pytest.approx(sim_ts["min_rate"], abs=1e-12)
    head, stack_rows = _trace(tmp_path / "stack.csv")
    _, sim_rows = _trace(tmp_path / "sim.csv")
    assert len(stack_rows) == len(sim_rows)
    commanded = [head.index(f"{name}{j}") for name in ("q", "qd", "qdd") for j in range(1, 7)]
    stack_q = np.array([[float(r[i]) for i in commanded] for r in stack_rows])
    sim_q = np.array([[float(r[i]) for i in commanded] for r in sim_rows])
    np.testing.assert_array_equal(stack_q, sim_q)  # the commands, bit for bit
    # the reference rebuilt from the telemetry's s: the same path, to rounding of s·dt/dt
    at = [head.index(c) for c in ("px", "py", "pz", "s", "rate")]
    stack_p = np.array([[float(r[i]) for i in at] for r in stack_rows])
    sim_p = np.array([[float(r[i]) for i in at] for r in sim_rows])
    np.testing.assert_allclose(stack_p, sim_p, rtol=0, atol=1e-12)


def test_the_budget_reaches_the_sas_service(tmp_path, model, line):
    """``--max-deviation 0`` through the stack: the time law alone, as ``simulate`` has it."""
    scenario = with_max_deviation(with_time_scaling(load_scenario(str(line)), True), 0.0)
    expected = simulate(scenario, model, trace_path=tmp_path / "sim.csv")
    assert expected.verdict.held and expected.summary["max_deviation_deg"] == 0.0
    result = run(
        options(
            tmp_path,
            scenario=str(line),
            time_scaling="on",
            max_deviation=0.0,
            monitor=False,
            trace=tmp_path / "stack.csv",
        )
    )
    s = result.summary
    assert result.exit_code == 0, s["verdict"]
    assert s["max_deviation_deg"] == 0.0 and s["cycles"] == expected.summary["cycles"]
    head, stack_rows = _trace(tmp_path / "stack.csv")
    _, sim_rows = _trace(tmp_path / "sim.csv")
    at = [head.index(f"q{j}") for j in range(1, 7)]
    stack_q = np.array([[float(r[i]) for i in at] for r in stack_rows])
    sim_q = np.array([[float(r[i]) for i in at] for r in sim_rows])
    np.testing.assert_array_equal(stack_q, sim_q)
