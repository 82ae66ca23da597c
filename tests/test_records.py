"""Records on every outcome: ``trace.csv`` and ``summary.json`` hold every command robot_sim
executed, whatever ended the run (a node killed or frozen, Ctrl-C, a full disk), and say what
is missing. The faults are injected into the real processes of a run; the rows are checked
against robot_sim's own count of the commands it executed."""

import json
import os
import shutil
import signal
import subprocess
import time
import uuid

import numpy as np
import psutil
import pytest
from stack_helpers import (
    cli,
    free_port,
    long_scenario,
    options,
    run,
    start_launcher,
    wait_for_motion,
)

from sas_base import wire
from sas_base.trace import read_trace
from sas_stack.run.scheduling import HEAP_REUSE
from sas_stack.tools.bus import open_observer


def executed_rows(result) -> dict[str, np.ndarray]:
    """The run's trace, after checking it has one row per command robot_sim executed."""
    s = result.summary
    trace = read_trace(result.run_dir / "trace.csv")
    assert len(trace["tick"]) == s["cycles"] >= 100, (len(trace["tick"]), s["cycles"])
    last = s["controller"]["last_command_tick"]
    assert trace["tick"][-1] == last and list(trace["tick"]) == list(range(last + 1))
    return trace


def on_motion(action):
    """``on_running`` that waits for tick 200 of the motion, then does ``action(stack)``."""

    def act(stack):
        while stack.capture.state is None or stack.capture.state.tick < 200:
            time.sleep(0.005)
        action(stack)

    return act


def test_a_killed_sas_leaves_every_executed_command_in_the_trace(tmp_path):
    opts = options(tmp_path, monitor=False)
    result = run(opts, on_motion(lambda s: s.processes["sas_service"].send_signal(signal.SIGKILL)))
    s = result.summary
    assert result.exit_code == 4 and "sas_service exited with code -9" in s["failure"]
    trace = executed_rows(result)
    # its telemetry died with it; the references are the line planner's, known in advance
    assert s["records"] == {
        "commands": "robot_sim",
        "references": "planner path (known in advance)",
        "telemetry": "missing",
    }
    assert s["record_missing"] == {"references": 0, "telemetry": s["cycles"]}
    assert np.isfinite(trace["px"]).all() and np.isnan(trace["alpha"]).all()
    # lockstep: the robot waits for the dead SAS; the launcher brakes it, saying why
    stop = s["controller_stop"]
    assert stop["kind"] == "shutdown" and "sas_service exited with code -9" in stop["message"]


def test_a_sas_frozen_for_two_seconds_in_realtime_gives_its_records_when_it_thaws(tmp_path):
    def freeze(stack):
        stack.processes["sas_service"].send_signal(signal.SIGSTOP)
        time.sleep(2.0)  # longer than a Zenoh lease: its links expire
        stack.processes["sas_service"].send_signal(signal.SIGCONT)

    result = run(options(tmp_path, timing="realtime", monitor=False), on_motion(freeze))
    s = result.summary
    assert result.exit_code in (3, 4) and s["controller_stop"]["kind"] == "communication"
    executed_rows(result)
    assert s["records"] == {
        "commands": "robot_sim",
        "references": "sas_service",
        "telemetry": "sas_service",
    }
    assert s["record_missing"] == {"references": 0, "telemetry": 0}


def test_ctrl_c_brakes_the_robot_and_keeps_the_record(tmp_path):
    """Ctrl-C in a terminal: SIGINT to the whole foreground process group."""
    launcher, children = start_launcher(
        tmp_path, "--mode", "realtime", scenario=long_scenario(tmp_path, legs=6)
    )
    assert len(children) == 4  # simulator, SAS service, planner, monitor
    for child in children:  # each node reuses its heap and runs its math on one thread
        env = child.environ()
        assert env["MALLOC_MMAP_THRESHOLD_"] == HEAP_REUSE["MALLOC_MMAP_THRESHOLD_"]
        assert env["OPENBLAS_NUM_THREADS"] == "1"
    run_dir = wait_for_motion(tmp_path)
    watcher = open_observer(run_dir / "zenoh" / "observer.json5")
    states = watcher.declare_subscriber("sas/robot/state_bundle")
    deadline = time.monotonic() + 60.0
    tick = 0
    while tick < 200:  # well under way (its bundles carry the robot's states)
        assert time.monotonic() < deadline and launcher.poll() is None
        sample = states.try_recv()
        if sample is None:
            time.sleep(0.01)
            continue
        parts = wire.split_bundle(sample.payload.to_bytes(), wire.STATE_BUNDLE_KINDS)[0]
        for payload in parts.get(wire.MessageType.STATE, []):
            tick = max(tick, wire.HEADER.unpack_from(payload)[3])
    watcher.close()
    os.killpg(os.getpgid(launcher.pid), signal.SIGINT)
    out, err = launcher.communicate(timeout=60)
    assert launcher.returncode == 4 and "interrupted" in out, err
    s = json.loads((run_dir / "summary.json").read_text())
    stop = s["controller_stop"]
    assert stop["kind"] == "shutdown" and "operator interrupt" in stop["message"]
    assert s["records"]["commands"] == "robot_sim" and s["records"]["telemetry"] == "sas_service"
    trace = read_trace(run_dir / "trace.csv")
    assert len(trace["tick"]) == s["cycles"] == s["controller"]["last_command_tick"] + 1 > 100
    assert s["record_missing"] == {"references": 0, "telemetry": 0}
    # every process stopped, each by the launcher's SIGTERM within its grace, saying so
    gone, alive = psutil.wait_procs(children, timeout=0)
    assert not alive
    assert set(s["exit_codes"].values()) == {0}
    for name in ("robot_sim", "sas_service", "planner", "monitor"):
        assert f"{name} stopped" in (run_dir / f"{name}.log").read_text()


@pytest.fixture
def small_disk(tmp_path):
    """A 640 KiB file system of its own (tmpfs), removed after the test; needs root."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root and mount(8)")
    where = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    where.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=640k,mode=0700", "tmpfs", str(where)],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {done.stderr.strip()}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


def test_a_disk_that_fills_during_the_run_is_one_line_naming_the_files_exit_4(small_disk):
    # the monitor's recording fills the 640 KiB during the motion; the robot finishes it
    done = cli(
        "run",
        "paper-test1",
        "--runs-dir",
        str(small_disk / "runs"),
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
    )
    assert done.returncode == 4, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "No space left on device" in lines[0] and "trace.csv (its 1314 rows)" in lines[0]
    assert "summary.json" in lines[0]
    run_dir = next((small_disk / "runs").iterdir())
    assert not (run_dir / "trace.csv").exists()  # no truncated trace passes for a whole one
    assert "every joint bound, range and the path held" in done.stdout  # judged all the same
    assert "robot_sim stopped" in (run_dir / "robot_sim.log").read_text()
    assert "Traceback" not in (run_dir / "monitor.log").read_text()


def test_a_full_disk_at_start_is_one_line_naming_the_file_and_nothing_moves(small_disk):
    (small_disk / "filler").write_bytes(b"\0" * (640 * 1024 - 4096))
    done = cli("run", "paper-test1", "--runs-dir", str(small_disk / "runs"))
    assert done.returncode == 4, done.stderr
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("error: ")
    assert "No space left on device" in done.stderr and "/zenoh/" in done.stderr
    assert "stack alive" not in done.stdout
