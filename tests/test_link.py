"""The real-time link: robot/info before start, a whole-trajectory burst in realtime, modes."""

import json
import subprocess
import sys
import time

import numpy as np
import psutil
import zenoh

from sas_base import wire
from sas_base.messages import JointCommand
from tests.stack_helpers import cli, free_port, options, outsider_config, run, start_node


def test_robot_info_answers_dt_bounds_and_the_link_rules_before_any_start():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    robot = subprocess.Popen(
        [sys.executable, "-m", "robot_sim.node", "--listen", endpoint, "--timing", "realtime"]
        + ["--rate", "250", "--bounds", "B1", "--deadline-policy", "rsi"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    session = zenoh.open(outsider_config(endpoint, mode="peer"))
    try:
        info = None
        deadline = time.monotonic() + 60
        while info is None and time.monotonic() < deadline:
            for reply in session.get("sas/robot/info", timeout=2.0):
                if reply.ok is not None:
                    info = json.loads(reply.ok.payload.to_bytes())
            time.sleep(0.1)
        assert info is not None, "robot/info never answered"
        assert info["ok"] and info["status"] == "idle" and info["contract"] == wire.VERSION == 3
        assert info["dt"] == 1 / 250 and info["timing"] == "realtime"
        assert info["velocity_bounds"]["upper"] == [8.0] * 6
        assert info["acceleration_bounds"]["lower"] == [-40.0] * 6
        assert len(info["joint_ranges"]["lower"]) == 6
        policy = info["deadline_policy"]
        assert (policy["name"], policy["max_total"]) == ("rsi", 100)
        assert info["queue_ticks"] >= 1
    finally:
        session.close()
        robot.terminate()
        robot.wait(10)


def test_a_whole_trajectory_burst_from_the_example_planner_runs_in_realtime(tmp_path):
    # the example planner sends all of paper-test1's references at once
    run_ = cli(
        "run",
        "paper-test1",
        "--mode",
        "realtime",
        "--planner",
        "external",
        "--planner-window",
        "100000",
        "--no-monitor",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--summary",
        str(tmp_path / "summary.json"),
        timeout=240,
    )
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert run_.returncode == 0, run_.stdout + run_.stderr
    assert summary["completed"] and summary["controller_stop"] is None
    assert summary["sas_service"]["late_references"] == 0
    # the host's share of the run, measured over the motion: one figure per CPU
    steal = summary["host_steal_percent"]
    assert len(steal) == psutil.cpu_count() and all(0 <= v <= 100 for v in steal.values())


def test_the_sync_link_still_answers_one_command_per_state(tmp_path):
    result = run(options(tmp_path, link="sync", monitor=False))
    assert result.exit_code == 0, result.summary.get("failure")
    assert result.summary["sas_service"]["link"] == "sync"
    assert result.summary["sas_service"]["lead_ticks"] == 0


def test_a_lead_sas_follows_a_robot_that_sends_only_per_tick_states(tmp_path):
    """A robot written from docs/wire.md alone sends no state bundles: the lead SAS still
    paces itself on its STATEs, within its lead, and answers every tick."""
    import numpy as np

    from sas_base import wire
    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel
    from sas_stack.config import load_scenario
    from sas_stack.run.simulate import references_of, run_preflight

    scenario = load_scenario("paper-test1")
    references = references_of(scenario)[:400]
    check = run_preflight(RobotModel(urdf_path()), scenario, references)
    q_start = (check.chosen or check.configured).q_start
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = outsider_config(endpoint, mode="peer")
    config.insert_json5("connect/endpoints", "[]")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    session = zenoh.open(config)
    commands: dict[int, tuple[int, float]] = {}  # tick -> (epoch, the robot's tick then)
    robot_tick = [0]

    def on_command(sample):
        decoded = wire.decode_command(sample.payload.to_bytes())
        commands.setdefault(decoded.command.tick, (decoded.epoch, robot_tick[0]))

    subscriber = session.declare_subscriber("lt/sas/command", on_command)
    log_path = tmp_path / "sas.log"
    sas = start_node(
        ["sas_service.node", "--connect", endpoint, "--mode", "peer"]
        + ["--prefix", "lt", "--lead", "50", "-v"],
        log_path,
        session,
        "lt/alive/sas_service",
    )
    try:
        last = len(references) - 1
        for i, reference in enumerate(references):  # the whole path at once
            session.put("lt/planner/reference", wire.encode_reference(reference, last=i == last))
        epoch, zero = 77, np.zeros(6)
        tick, status = 0, wire.RobotStatus.READY
        deadline = time.monotonic() + 60
        while tick <= last and time.monotonic() < deadline:
            robot_tick[0] = tick
            state = wire.RobotState(tick, tick * 0.002, status, q_start, zero, q_start, epoch=epoch)
            session.put("lt/robot/state", wire.encode_state(state))
            time.sleep(0.002)
            if tick in commands:  # its command came: the next tick (READY repeats until then)
                tick, status = tick + 1, wire.RobotStatus.RUNNING
    finally:
        subscriber.undeclare()
        session.close()
        sas.terminate()
        sas.wait(20)
    text = log_path.read_text()
    assert sorted(commands) == list(range(last + 1)), text[-2000:]
    assert {e for e, _ in commands.values()} == {epoch}
    # never more than its lead (50) and a burst (50 // 20) ahead of the states it was sent
    assert max(k - seen for k, (_, seen) in commands.items()) <= 50 + 2 + 1
    assert "state bundles" not in text  # it followed the per-tick states


def test_robot_sims_counters_start_over_with_each_motion():
    """A reset starts a new motion: the report's counters are that motion's own (issue 26)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = subprocess.Popen(
        [sys.executable, "-m", "robot_sim.node", "--listen", endpoint],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    session = zenoh.open(outsider_config(endpoint, mode="peer"))

    def control(op: dict) -> dict:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            request = wire.encode_json(op)
            for reply in session.get("sas/robot/control", payload=request, timeout=2.0):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes())
            time.sleep(0.1)
        raise AssertionError(f"robot/control never answered {op}")

    def counted(expected: int) -> dict:
        report = {}
        deadline = time.monotonic() + 10  # the channel is drained by the idle loop
        while time.monotonic() < deadline:
            report = control({"op": "report"})
            if report["rejected_payloads"] + report["stale_commands"] >= expected:
                break
            time.sleep(0.05)
        return report

    try:
        q = [0.6, 0.0, -0.07, 1.6, 0.9, -1.6]
        answer = control({"op": "reset", "q": q})
        assert answer["ok"], answer
        for _ in range(3):
            session.put("sas/sas/command", b"not a command")  # rejected and counted
        zero = np.zeros(6)
        stale = JointCommand(0, 0.0, np.array(q), zero, zero)
        session.put("sas/sas/command", wire.encode_command(stale, epoch=12345))  # another epoch
        first = counted(4)
        assert (first["rejected_payloads"], first["stale_commands"]) == (3, 1), first
        assert first["alarm_counts"] == {"rejected_payload": 3, "stale_command": 1}
        assert control({"op": "reset", "q": q})["ok"]  # the next motion
        second = control({"op": "report"})
        assert (second["rejected_payloads"], second["stale_commands"]) == (0, 0), second
        assert second["commands_received"] == 0 and second["alarm_counts"] == {}
    finally:
        session.close()
        robot.terminate()
        robot.wait(10)
