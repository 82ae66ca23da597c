"""Helpers for the tests that run the real stack (processes, Zenoh on loopback)."""

import socket
import subprocess
import sys
import time

import psutil
import zenoh

from sas_base.node import StopFlag
from sas_stack.launcher import StackOptions, run_stack


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def options(tmp_path, **kwargs) -> StackOptions:
    port = free_port()
    defaults = dict(
        scenario="paper-test1",
        listen=[f"tcp/127.0.0.1:{port}"],
        runs_dir=tmp_path / "runs",
        quiet=True,
    )
    return StackOptions(**{**defaults, **kwargs})


def run(opts, on_running=None):
    return run_stack(opts, StopFlag(install_signals=False), on_running)


def client_session(opts) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", f'["{opts.listen[0]}"]')
    return zenoh.open(config)


def cli(*args, timeout=120, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "sas_stack.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        **kwargs,
    )


def start_launcher(tmp_path, *extra):
    """``sas-stack run paper-test1`` as a user starts it; returns once the stack is alive."""
    port = free_port()
    launcher = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sas_stack.cli",
            "run",
            "paper-test1",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--runs-dir",
            str(tmp_path / "runs"),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    for line in launcher.stdout:
        if line.startswith("stack alive"):
            break
    return launcher, psutil.Process(launcher.pid).children()


def wait_for_motion(tmp_path, timeout=20.0):
    """The run folder, once robot_sim has been reset and the motion is under way."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for run_dir in (tmp_path / "runs").glob("*"):
            log = run_dir / "robot_sim.log"
            if log.exists() and "reset at" in log.read_text():
                time.sleep(0.5)
                return run_dir
        time.sleep(0.05)
    raise AssertionError("the motion never started")
