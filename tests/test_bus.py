"""``sas-stack echo``, ``topics`` and ``sas``: the bus of a running run, with its observer."""

import subprocess
import sys
import threading

import numpy as np
from stack_helpers import cli, long_scenario, options, run, stack_session

from sas_base import wire
from sas_base.messages import CartesianReference, JointCommand
from sas_stack.run.access import SWITCH_KEY
from sas_stack.tools import bus


def test_each_payload_of_the_contract_is_one_line_in_degrees():
    q = np.radians([10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
    state = wire.encode_state(wire.RobotState(7, 0.014, wire.RobotStatus.RUNNING, q, q, q, 5))
    assert bus.describe(state).startswith("STATE tick 7 t 0.014 s RUNNING epoch 5 q [+10.000")
    command = wire.encode_command(JointCommand(8, 0.016, q, q, q), 5, last=True)
    assert "COMMAND tick 8" in bus.describe(command) and bus.describe(command).endswith("LAST")
    ref = CartesianReference(
        3, 0.006, [0.5, 0.8, 1.1], [0.1, 0, 0], [0, 0, 0], np.eye(3), [0, 0, 0], [0, 0, 0]
    )
    assert bus.describe(wire.encode_reference(ref)).startswith("REFERENCE tick 3 t 0.006 s")
    assert bus.describe(b'{"version": 1, "kind": "x"}') == '{"version":1,"kind":"x"}'
    assert bus.describe(b"\x00" * 5).startswith("rejected:")
    lines = bus.describe_sample("sas/robot/state_bundle", state + state)
    assert len(lines) == 2 and all(line.startswith("STATE") for line in lines)


def test_echo_topics_and_the_run_time_switch_on_a_running_run(tmp_path):
    opts = options(
        tmp_path, scenario=long_scenario(tmp_path, legs=6), timing="realtime", monitor=False
    )
    seen = {}

    def operate(stack):
        where = ["--run", str(stack.run_dir)]
        seen["topics"] = cli("topics", "--seconds", "1", *where)
        seen["echo"] = cli("echo", "robot/state", "--count", "3", *where)
        # a key nobody publishes (no monitor in this run): echo says it is waiting
        silent = subprocess.Popen(
            [sys.executable, "-m", "sas_stack.cli", "echo", "monitor/alarm", *where],
            stderr=subprocess.PIPE,
            text=True,
        )
        guard = threading.Timer(60.0, silent.kill)  # a broken notice fails, never hangs
        guard.start()
        seen["silent"] = silent.stderr.readline()
        silent.kill()
        silent.wait()
        guard.cancel()
        seen["read"] = cli("sas", *where)
        seen["off"] = cli("sas", "off", *where)
        # any other identity is refused the switch by the access control: no answer
        planner = stack_session(stack, "planner")
        seen["planner"] = list(
            planner.get(f"{opts.prefix}/{SWITCH_KEY}", payload=b"on", timeout=1.0)
        )
        planner.close()

    result = run(opts, on_running=operate)
    topics = seen["topics"]
    assert topics.returncode == 0, topics.stderr
    rates = {line.split()[0]: float(line.split()[2]) for line in topics.stdout.splitlines()[1:]}
    assert 400 < rates["sas/robot/state"] < 600, topics.stdout  # 500 Hz, give or take
    echo = seen["echo"]
    assert echo.returncode == 0 and len(echo.stdout.splitlines()) == 3, echo.stdout + echo.stderr
    assert all(line.startswith("STATE tick ") for line in echo.stdout.splitlines())
    assert seen["silent"].startswith("echo: nothing on sas/monitor/alarm yet"), seen["silent"]
    assert seen["read"].stdout.strip() == "SAS on"
    assert seen["off"].returncode == 0 and seen["off"].stdout.strip() == "SAS off"
    assert seen["planner"] == []
    assert result.summary["sas_service"]["enabled"] is False  # the switch reached the SAS
    # the tools watch as watchers of the observer's identity: no foreign_session alarm
    access = result.summary["access"]
    assert access["watchers"] >= 5 and access["foreign_sessions"] == {}, access
    assert not [a for a in result.summary["alarms"] if a["kind"] == "foreign_session"]


def test_bus_commands_without_a_run_are_one_line(tmp_path):
    done = cli("echo", "robot/state", "--runs-dir", str(tmp_path))
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "no run under" in done.stderr
    done = cli("echo", "not/a/key", "--runs-dir", str(tmp_path))
    assert done.returncode == 2 and "not a key of the contract" in done.stderr
