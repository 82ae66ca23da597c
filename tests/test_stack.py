"""The distributed stack as users run it: real processes, real Zenoh sessions on loopback."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import psutil
import pytest
from stack_helpers import cli, free_port, options, run, stack_session

from planner.csv_replay import write_references
from planner.planner import CartesianPlanner
from sas_base import wire
from sas_base.messages import JointCommand
from sas_base.trace import read_trace
from sas_stack.config import load_scenario
from sas_stack.run.scheduling import HEAP_REUSE, host_cpu_times, node_environment, steal_percent


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    trace = tmp_path_factory.mktemp("sim") / "trace.csv"
    assert cli("simulate", "paper-test1", "--trace", str(trace)).returncode == 0
    return trace.read_text()


def test_lockstep_reproduces_simulate_bit_for_bit(tmp_path, simulated):
    trace = tmp_path / "stack.csv"
    result = run(options(tmp_path, trace=trace, summary=tmp_path / "s.json"))
    assert result.exit_code == 0, result.summary["failure"]
    assert trace.read_text() == simulated  # every column, every tick
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["completed"] and s["deadline_misses"] == 0 and s["latency_us"]["n"] == s["cycles"]
    assert set(s["exit_codes"].values()) == {0}
    # the servo loop lags the command: the measured tool is off the path, by less than 1 cm
    assert 1e-6 < s["max_tracking_error_m"] < 0.01
    for name in ("robot_sim", "sas_service", "planner"):
        assert (result.run_dir / f"{name}.log").stat().st_size > 0


def test_csv_replay_planner_gives_the_same_run(tmp_path, simulated):
    simulated_path = tmp_path / "simulated.csv"
    simulated_path.write_text(simulated)
    scenario = load_scenario("paper-test1")
    planner = CartesianPlanner(scenario.planner)
    csv_path = tmp_path / "refs.csv"
    write_references(csv_path, [planner.reference(k) for k in range(planner.n_ticks)])
    trace = tmp_path / "stack.csv"
    result = run(options(tmp_path, planner=f"csv:{csv_path}", trace=trace))
    assert result.exit_code == 0, result.summary["failure"]
    # the orientation goes through a quaternion in the CSV: equal to rounding, not to the bit.
    # The look-ahead's held target is a threshold (sas.HOLD_BAND) that rounding can tip: on
    # the few ticks where it does, the deviation's acceleration differs for a tick (measured:
    # 4 ticks, q4 within 4.3e-6 rad, q̈4 within 6.3 rad/s²), and the runs rejoin at once
    replayed, reference = read_trace(trace), read_trace(simulated_path)
    assert len(replayed["q4"]) == len(reference["q4"])
    for column in ["q4", "qd4", "qdd4", "q6", "alpha", "beta"]:
        differ = np.abs(replayed[column] - reference[column]) > 1e-7
        assert differ.sum() <= 10, (column, np.flatnonzero(differ))
    for column in ["q4", "q6", "alpha", "beta"]:  # positions [rad]
        np.testing.assert_allclose(replayed[column], reference[column], atol=1e-5)


def test_external_planner_using_only_the_wire_contract(tmp_path):
    result = run(options(tmp_path))
    external = run(options(tmp_path, planner="external"))
    assert external.exit_code == 0, external.summary["failure"]
    assert external.summary["violations"] == [] and result.summary["completed"]


def test_sas_off_stops_the_robot_at_joint_4_or_6(tmp_path):
    port = free_port()
    summary = tmp_path / "s.json"
    done = cli(
        "run",
        "paper-test1",
        "--sas",
        "off",
        "--listen",
        f"tcp/127.0.0.1:{port}",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--summary",
        str(summary),
    )
    assert done.returncode == 3, done.stderr
    stop = json.loads(summary.read_text())["controller_stop"]
    assert stop["kind"] == "violation" and stop["joint"] in (4, 6)
    assert f"CONTROLLER STOP: joint {stop['joint']}" in done.stderr
    assert "run folder:" in done.stdout


def test_watchdog_stops_within_25_ms_when_the_sas_service_is_killed(tmp_path):
    killed_at: list[int] = []

    def kill_service(stack):
        while stack.capture.state is None or stack.capture.state.tick < 150:
            time.sleep(0.005)
        killed_at.append(stack.capture.state.tick)
        stack.processes["sas_service"].send_signal(signal.SIGKILL)

    # the precondition is a healthy realtime link until the kill: on this shared 2-core machine
    # a run can miss 10 deadlines on its own first (docs/performance.md); then run it again
    for attempt in range(3):
        killed_at.clear()
        opts = options(tmp_path / str(attempt), timing="realtime", deadline_policy="ur")
        result = run(opts, on_running=kill_service)
        stop = result.summary.get("controller_stop") or {}
        if killed_at and stop.get("tick", 0) >= killed_at[0]:
            break
    s = result.summary
    assert result.exit_code == 4 and "sas_service exited with code -9" in s["failure"]
    stop = s["controller_stop"]
    # the robot ran out its queue of commands, then the "ur" policy stopped it after 20 ms
    assert stop["kind"] == "communication" and "policy ur" in stop["message"]
    assert "no command for 20 ms" in stop["message"]
    last = s["controller"]["last_command_tick"]
    assert (stop["tick"] - last) * s["controller"]["dt"] <= 0.025
    # every command it executed is in the trace (the SAS's telemetry died with it)
    rows = (result.run_dir / "trace.csv").read_text().splitlines()[1:]
    assert len(rows) == s["cycles"] == last + 1 and s["records"]["telemetry"] == "missing"


def test_bad_payloads_are_rejected_and_counted_while_the_run_goes_on(tmp_path):
    opts = options(tmp_path)
    keys = wire.Keys(opts.prefix)

    def inject(stack):
        # from the identities that own the keys (anyone else is stopped by the access control)
        sas, planner, robot = (
            stack_session(stack, r) for r in ("sas_service", "planner", "robot_sim")
        )
        good = wire.encode_command(JointCommand(100000, 200.0, [0] * 6, [0] * 6, [0] * 6), epoch=1)
        nan = good[:-8] + np.float64("nan").tobytes()
        wrong_version = good[:2] + bytes([7]) + good[3:]
        for payload in (b"garbage", nan, wrong_version):
            sas.put(keys.command, payload)  # the robot's controller must reject these
        for payload in (b"\x00" * 10, wrong_version):
            planner.put(keys.reference, payload)  # and the SAS service these
            robot.put(keys.state_bundle, payload)  # (the lead link reads the robot's bundles)
        time.sleep(0.5)
        for session in (sas, planner, robot):
            session.close()

    result = run(opts, on_running=inject)
    s = result.summary
    assert result.exit_code == 0, s["failure"]
    assert s["completed"] and s["violations"] == []
    assert s["controller"]["rejected_payloads"] == 3
    assert s["sas_service"]["rejected_payloads"] == 4
    kinds = [a["kind"] for a in s["alarms"]]
    assert kinds.count("rejected_payload") == 7


def test_a_users_malloc_settings_win_over_the_stacks():
    mine = {"MALLOC_TRIM_THRESHOLD_": "0", "OMP_NUM_THREADS": "8"}
    env = node_environment(mine, {"EXTRA": "x"})
    assert env["MALLOC_TRIM_THRESHOLD_"] == "0"  # the user's
    assert env["MALLOC_MMAP_THRESHOLD_"] == HEAP_REUSE["MALLOC_MMAP_THRESHOLD_"]
    assert env["OMP_NUM_THREADS"] == "1" and env["EXTRA"] == "x"  # the stack's, then extra


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (["-m", "robot_sim.node", "--mode", "banana"], "--mode: got 'banana', allowed"),
        (["-m", "robot_sim.node", "--timing", "fast"], "--timing: got 'fast'"),
        (["-m", "robot_sim.node", "--bounds", "B9"], "no bound set 'B9'"),
        (["-m", "robot_sim.node", "-c", "/nonexistent.json5"], "no such file"),
        (["-m", "sas_service.node", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["-m", "sas_service.node", "--sas", "maybe"], "--sas: got 'maybe'"),
        (["-m", "planner.node", "-e", "bogus"], "not a zenoh endpoint"),
        (["-m", "planner.node", "--csv", "/nonexistent.csv"], "cannot read"),
        (["-m", "sas_stack.cli", "run", "paper-test1", "--planner", "foo"], "--planner: got"),
        (["-m", "sas_stack.cli", "run", "nope"], "unknown scenario 'nope'"),
    ],
)
def test_bad_configuration_exits_2_with_one_line(command, message):
    done = subprocess.run([sys.executable, *command], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = [ln for ln in done.stderr.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], done.stderr
    assert "Traceback" not in done.stderr


def test_a_hung_service_ends_the_run_with_a_clear_stop_not_a_hang(tmp_path):
    def freeze_service(stack):
        while stack.capture.state is None or stack.capture.state.tick < 100:
            time.sleep(0.005)
        stack.processes["sas_service"].send_signal(signal.SIGSTOP)  # alive, but silent

    result = run(options(tmp_path, lockstep_timeout=1.0), on_running=freeze_service)
    stop = result.summary["controller_stop"]
    assert result.exit_code == 3
    assert stop["kind"] == "communication" and "within 1.0 s (lockstep)" in stop["message"]
    assert result.summary["exit_codes"]["sas_service"] == -9  # killed after the 2 s grace


def test_steal_is_the_share_of_each_cpus_time_given_to_others():
    before = [(1.0, 100.0), (0.0, 100.0)]
    after = [(3.0, 200.0), (0.5, 150.0)]  # cpu0: 2 s of 100 s stolen, cpu1: 0.5 s of 50 s
    assert steal_percent(before, after) == {"cpu0": 2.0, "cpu1": 1.0}
    assert steal_percent(before, before) == {}  # no time passed: no figure, not 0 / 0
    now = host_cpu_times()
    assert len(now) == psutil.cpu_count()  # this machine's, from /proc/stat
    assert all(0.0 <= steal <= total for steal, total in now)
