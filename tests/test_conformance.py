"""``sas-stack check-planner``: the rules as pure functions, then against real planners."""

import json
import sys
from pathlib import Path

import numpy as np

from sas_base import wire
from sas_base.messages import CartesianReference
from sas_stack.conformance import PlannerRecord, judge
from tests.stack_helpers import cli, free_port

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "planner" / "examples" / "external_planner.py"
BROKEN = ROOT / "tests" / "broken_planner.py"
DT = 0.002


def _line(n=200, speed=0.3, t_offset=0.0, last_at=None, velocity=True):
    """Payloads of a straight line at constant speed along x (a planner's stream)."""
    payloads = {}
    last_at = n - 1 if last_at is None else last_at
    for k in range(n):
        ref = CartesianReference(
            tick=k,
            t=k * DT + t_offset,
            position_tool_in_base=[0.5 + speed * k * DT, 0.8, 1.1],
            velocity_tool_in_base=[speed if velocity else 0.0, 0.0, 0.0],
            acceleration_tool_in_base=[0.0, 0.0, 0.0],
            oRtool=np.eye(3),
            angular_velocity=[0.0, 0.0, 0.0],
            angular_acceleration=[0.0, 0.0, 0.0],
        )
        payloads[k] = wire.encode_reference(ref, last=k == last_at)
    return payloads


def _record(payloads, **kwargs):
    defaults = dict(
        duplicates=0,
        out_of_order=0,
        dt=DT,
        alive_events=[(0, True)],
        first_reference_ns=1,
        last_reference_ns=2,
        robot_end_ns=3,
    )
    return PlannerRecord(payloads=payloads, **{**defaults, **kwargs})


def _broken(results):
    return {r.rule for r in results if not r.held}


def test_a_consistent_stream_keeps_every_rule():
    assert _broken(judge(_record(_line()))) == set()


def test_each_fault_breaks_its_rule_and_only_it():
    assert _broken(judge(_record(_line(t_offset=0.001)))) == {"tick and t"}
    assert _broken(judge(_record(_line(velocity=False)))) == {"v and a"}
    assert _broken(judge(_record(_line(last_at=150)))) == {"last flag"}
    gap = _line()
    del gap[77]
    assert _broken(judge(_record(gap))) == {"tick and t"}
    assert _broken(judge(_record(_line(), duplicates=3))) == {"tick and t"}
    assert _broken(judge(_record(_line(), late_references=4))) == {"window"}
    assert _broken(judge(_record(_line(), alive_events=[]))) == {"liveliness"}
    # gone before its last reference was out
    assert _broken(judge(_record(_line(), alive_events=[(0, True), (1, False)]))) == {"exit"}


def test_a_reflection_is_not_a_rotation():
    payloads = _line(n=10)
    ref = wire.decode_reference(payloads[5]).reference
    values = [
        *ref.position_tool_in_base,
        *ref.velocity_tool_in_base,
        *ref.acceleration_tool_in_base,
        *np.diag([1.0, 1.0, -1.0]).ravel(),  # orthonormal, det −1: a mirror
        *ref.angular_velocity,
        *ref.angular_acceleration,
    ]
    payloads[5] = wire.encode_reference_values(5, ref.t, values)
    assert "rotation" in _broken(judge(_record(payloads)))


def _check(tmp_path, planner, *args):
    """check-planner against ``planner``, with its ``args`` (``--`` ends them: the CLI's)."""
    own = list(args[: args.index("--")]) if "--" in args else list(args)
    cli_args = list(args[args.index("--") + 1 :]) if "--" in args else []
    command = " ".join([sys.executable, str(planner), "-c", "{config}", *own])
    return cli(
        "check-planner",
        *cli_args,
        "--command",
        command,
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--no-monitor",
        timeout=240,
    )


def test_the_example_planner_keeps_the_contract_while_the_hybrid_slows_the_path(tmp_path):
    """--time-scaling on, on a line the SAS alone stops on: the SAS falls behind the robot's
    tick, the example planner's window (counted from the robot's tick) still covers it."""
    from tests.test_hybrid_stack import LINE, SCENARIO

    scenario = tmp_path / "hybrid-line.toml"
    scenario.write_text(SCENARIO)
    line = ",".join(str(v) for point in LINE for v in point)
    # a window beyond the hybrid's plan (250 ticks) and the look-ahead (250): sas/info's
    # best_ticks in lockstep (with 250 only, the plan shrinks to what the window allows)
    planner = ["--line", line, "--speed", "0.3245", "--window", "600"]
    run = _check(tmp_path, EXAMPLE, *planner, "--", str(scenario), "--time-scaling", "on")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "every rule kept" in run.stdout
    (summary,) = (tmp_path / "runs").glob("*/summary.json")
    ts = json.loads(summary.read_text())["time_scaling"]
    assert ts["enabled"] and ts["scaled"] and ts["time_lost_s"] > 0
    assert json.loads(summary.read_text())["verdict"]["held"]


def test_the_example_planner_keeps_the_contract(tmp_path):
    run = _check(tmp_path, EXAMPLE)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "every rule kept" in run.stdout
    for rule in ("liveliness", "window", "tick and t", "rotation", "v and a", "last flag", "exit"):
        assert f"ok      {rule}" in run.stdout


def test_a_broken_planner_is_told_which_rules_it_broke(tmp_path):
    run = _check(tmp_path, BROKEN)
    assert run.returncode == 3, run.stdout + run.stderr
    assert "BROKEN: tick and t, v and a, last flag" in run.stdout
    assert "ok      liveliness" in run.stdout
