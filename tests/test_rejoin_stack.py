"""A missed deadline survived, in the stack: stalls injected in the emulator (no realtime luck).

robot_sim drops the commands of COUNT ticks from TICK as late (``--inject-stall``) and runs
its deadline policy (franka: constant-acceleration extrapolation, a stop after 20 in a row).
The SAS service re-bases its next commands on what the robot executed (each STATE's
q_command) and rejoins its own trajectory: no bound broken, the run completes. In the sync
link it re-bases each reply; in the lead link the commands after the stall are already
queued: it replaces them (docs/wire.md, "Queued commands after a miss"), and the robot runs
a queued one planned before the miss only if it passes the checks.
"""

from pathlib import Path

import numpy as np
import pytest
from stack_helpers import options, run

from sas_base.trace import read_trace

CLOSEST = 930  # a few ticks before the closest point (tick 937) of both lines below


def table1_row(tmp_path: Path) -> str:
    """Table I's horizontal line, 3.5 mm above p̄, at 0.4 m/s with bounds B1."""
    text = (Path(__file__).parents[1] / "config" / "scenarios" / "paper-test1.toml").read_text()
    text = text.replace(
        "points = [[0.65, 0.83, 1.12], [-0.2, 0.83, 1.12]]",
        "points = [[0.65, 0.83, 1.0805], [-0.2, 0.83, 1.0805]]",
    ).replace('bounds = "paper"', 'bounds = "B1"')
    path = tmp_path / "table1-horizontal-B1.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("count", [1, 5, 10, 19])
@pytest.mark.parametrize("line", ["paper-test1", "table1"])
@pytest.mark.parametrize("link", ["sync", "lead"])
def test_a_stall_at_the_closest_point_is_survived(tmp_path, link, line, count):
    scenario = "paper-test1" if line == "paper-test1" else table1_row(tmp_path)
    opts = options(
        tmp_path, scenario=scenario, link=link, inject_stall=f"{CLOSEST}:{count}", monitor=False
    )
    result = run(opts)
    s = result.summary
    assert s["verdict"]["held"], s["verdict"]
    assert s["controller"]["stalled_commands"] == count
    assert s["deadline_misses"] == count
    assert s["controller"]["stale_plans_dropped"] == 0
    rejoin = s["sas_service"]["rejoin"]
    assert rejoin["episodes"] == 1 and rejoin["ticks"] > 0 and rejoin["infeasible"] == 0, rejoin
    # independently of the controller: backward differences of the executed commands, over
    # the ticks where the trace is continuous (the extrapolated ticks are not in it)
    trace = read_trace(result.run_dir / "trace.csv")
    ticks = trace["tick"].astype(int)
    q = np.stack([trace[f"q{j}"] for j in range(1, 7)], axis=1)
    dt = 0.002
    run_of_three = (ticks[2:] - ticks[:-2]) == 2
    qdd = (q[2:] - 2 * q[1:-1] + q[:-2]) / dt**2
    bounds = 100.0 if line == "paper-test1" else None
    if bounds is not None:
        assert np.max(np.abs(qdd[run_of_three])) <= bounds + 1e-6
    assert s["rejoin_max_position_error_m"] < 1e-3, s["rejoin_max_position_error_m"]
