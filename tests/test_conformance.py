"""``sas-stack check-planner``: the rules as pure functions, then against real planners."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from sas_base import wire
from sas_base.messages import CartesianReference
from sas_stack.tools.conformance import PlannerRecord, format_report, judge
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


def _broken(judgement):
    return {r.rule for r in judgement.results if not r.held}


def test_a_consistent_stream_keeps_every_rule():
    judgement = judge(_record(_line()))
    assert _broken(judgement) == set() and judgement.cause is None


def test_each_fault_breaks_its_rule_and_only_it():
    assert _broken(judge(_record(_line(t_offset=0.001)))) == {"tick and t"}
    assert _broken(judge(_record(_line(velocity=False)))) == {"v and a"}
    assert _broken(judge(_record(_line(last_at=150)))) == {"last flag"}
    gap = _line()
    del gap[77]
    assert _broken(judge(_record(gap))) == {"tick and t"}
    assert judge(_record(gap)).cause.tick == 77
    assert _broken(judge(_record(_line(), duplicates=3))) == {"tick and t"}
    late = judge(_record(_line(), due_waits=4, due_wait_ticks=[30, 31]))
    assert _broken(late) == {"window"} and late.cause.tick == 30
    assert _broken(judge(_record(_line(), alive_events=[]))) == {"liveliness"}
    # gone before its last reference was out (and before the robot ended)
    assert _broken(judge(_record(_line(), alive_events=[(0, True), (1, False)]))) == {"exit"}


def test_the_cause_is_the_earliest_broken_rule_the_rest_are_consequences():
    early = _line(last_at=150)  # flagged at 150, then more: "last flag" at 150
    early[120] = _line(t_offset=0.001)[120]  # but t is wrong at 120 already
    judgement = judge(_record(early))
    assert judgement.cause.rule == "tick and t" and judgement.cause.tick == 120
    assert [r.rule for r in judgement.consequences] == ["last flag"]
    # a planner that left early: no last flag either, at the same tick; the exit is the cause
    cut = {k: v for k, v in _line().items() if k < 100}
    judgement = judge(_record(cut, alive_events=[(0, True), (1, False)]))
    assert judgement.cause.rule == "exit" and judgement.cause.tick == 100
    assert [r.rule for r in judgement.consequences] == ["last flag"]
    assert "consequences, not causes: last flag (at the end)" in format_report(judgement)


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


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_example_planner_keeps_the_contract_and_exits_when_the_robot_is_done(tmp_path, mode):
    run = _check(tmp_path, EXAMPLE, "--", "--mode", mode)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "every rule kept" in run.stdout
    for rule in ("liveliness", "window", "tick and t", "rotation", "v and a", "last flag", "exit"):
        assert f"ok      {rule}" in run.stdout
    (log,) = (tmp_path / "runs").glob("*/planner.log")
    text = log.read_text()
    assert "the robot is FINISHED: done" in text, text  # it left by itself
    assert "a window of" not in text  # sas/info answered: its best_ticks


# (break, expected cause) through the whole stack: each rule broken alone exits 3 naming it
LOCKSTEP_BREAKS = [
    ("v", "v and a"),
    ("a", "v and a"),
    ("t", "tick and t"),
    ("rotation", "rotation"),
    ("gap", "tick and t"),
    ("silence", "window"),
    ("short-window", "window"),
    ("last-early", "last flag"),
    ("early-exit", "exit"),
]
REALTIME_BREAKS = [("v", "v and a"), ("silence", "window"), ("early-exit", "exit")]


@pytest.mark.parametrize(
    ("mode", "broken", "rule"),
    [("lockstep", b, r) for b, r in LOCKSTEP_BREAKS]
    + [("realtime", b, r) for b, r in REALTIME_BREAKS],
)
def test_a_broken_planner_is_told_the_one_rule_it_broke(tmp_path, mode, broken, rule):
    run = _check(tmp_path, BROKEN, "--break", broken, "--", "--mode", mode)
    assert run.returncode == 3, run.stdout + run.stderr
    assert f"BROKEN: {rule}\n" in run.stdout, run.stdout
    assert f"cause: {rule} (" in run.stdout
    (summary,) = (tmp_path / "runs").glob("*/summary.json")
    s = json.loads(summary.read_text())
    # held: a flag one tick early ends the path one tick early; in lockstep the robot waits
    # out a silence (yet it waited with no command: the window rule is broken all the same)
    if broken != "last-early" and (broken, mode) != ("silence", "lockstep"):
        assert not s["verdict"]["held"], s["verdict"]
    if broken in ("v", "a", "t", "rotation"):  # the SAS's own checks stopped it
        assert s["verdict"]["kind"] == "reference_invalid", s["verdict"]
    if broken in ("gap", "early-exit"):
        assert s["verdict"]["kind"] == "reference_missing", s["verdict"]
    if broken == "early-exit":  # at once, not after the reference timeout
        assert "liveliness token went away" in json.dumps(s["verdict"])
