"""Helpers for the tests that run the real stack (processes, Zenoh on loopback)."""

import contextlib
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import zenoh

from sas_base.node import StopFlag
from sas_stack.run.access import ZID_BOUND_ROLES, new_zid
from sas_stack.run.launcher import run_stack
from sas_stack.run.options import StackOptions

# per role, a Zenoh id every test stack admits beside the node's own: the sessions a test
# starts on purpose as that role (to inject faults) use it; any other copy gets nothing
INSIDERS = {role: new_zid() for role in ZID_BOUND_ROLES}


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
        extra_zids={role: [zid] for role, zid in INSIDERS.items()},
    )
    return StackOptions(**{**defaults, **kwargs})


def run(opts, on_running=None):
    return run_stack(opts, StopFlag(install_signals=False), on_running)


def outsider_config(endpoint: str, mode: str = "client") -> zenoh.Config:
    """A session that knows the wire contract and the endpoint, but has no credentials."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", "[]")
    return config


def role_session(config_path: Path, timeout: float = 30.0, zid: str | None = None) -> zenoh.Session:
    """A second session with the credentials of one of a run's identities.

    Its Zenoh id (or ``zid``: an insider the run admits) and listeners are replaced (they
    belong to the real node); it is a client of the router. Waits for the file and the router.
    """
    deadline = time.monotonic() + timeout
    while True:
        try:
            data = json.loads(config_path.read_text())
            data.pop("id", None)
            if zid is not None:
                data["id"] = zid
            data["listen"] = {"endpoints": []}
            data["mode"] = "client"  # through the router, like any planner a user writes
            data["connect"] = {"endpoints": data["connect"]["endpoints"][:1]}
            return zenoh.open(zenoh.Config.from_json5(json.dumps(data)))
        except (OSError, ValueError, zenoh.ZError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def stack_session(stack, role: str, insider: bool = True) -> zenoh.Session:
    """A second session with the credentials of ``role`` in the running ``stack``.

    ``insider``: with the id the test stacks admit (:data:`INSIDERS`); else a copy of the
    config without its id (a stolen or duplicated config), which the access control ignores.
    """
    zid = INSIDERS.get(role) if insider else None
    return role_session(stack.access.node_configs[role], zid=zid)


def run_config(runs_dir: Path, role: str, timeout: float = 30.0) -> Path:
    """The Zenoh config of ``role`` in the (only) run folder under ``runs_dir``, once written."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = list(runs_dir.glob(f"*/zenoh/{role}.json5"))
        if found:
            return found[0]
        time.sleep(0.1)
    raise TimeoutError(f"no {role}.json5 under {runs_dir}")


def start_node(
    args: list[str], log_path: Path, session: zenoh.Session, alive_key: str, timeout: float = 60.0
) -> subprocess.Popen:
    """``python -m *args``, its output in ``log_path``; returns once ``alive_key`` is seen.

    A node that exits or is not alive within ``timeout`` [s] is killed, and its log is the
    assertion's message.
    """
    with open(log_path, "w") as log_file:
        process = subprocess.Popen(
            [sys.executable, "-m", *args], stdout=log_file, stderr=subprocess.STDOUT
        )
    deadline = time.monotonic() + timeout
    while not list(session.liveliness().get(alive_key, timeout=1.0)):
        if time.monotonic() >= deadline or process.poll() is not None:
            process.kill()
            process.wait(10)
            raise AssertionError(log_path.read_text())
    return process


def cli(*args, timeout=120, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "sas_stack.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        **kwargs,
    )


def cli_run(tmp_path, *extra, scenario: str = "paper-test1"):
    """``sas-stack run`` to the end, on a free port, into ``tmp_path/runs``: (result, run folder).

    Asserts it exited 0 (its output in the message otherwise).
    """
    done = cli(
        "run",
        scenario,
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--runs-dir",
        str(tmp_path / "runs"),
        *extra,
        timeout=180,
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return done, next((tmp_path / "runs").iterdir())


def long_scenario(tmp_path, legs: int = 6) -> str:
    """paper-test1's line travelled ``legs`` times, back and forth (a few seconds per leg)."""
    path = tmp_path / "long.toml"
    text = (Path(__file__).parents[1] / "config" / "scenarios" / "paper-test1.toml").read_text()
    ends = ["[0.65, 0.83, 1.12]", "[-0.2, 0.83, 1.12]"]
    points = ", ".join(ends[i % 2] for i in range(legs + 1))
    text = text.replace('kind = "line"', 'kind = "polyline"').replace(
        f"points = [{ends[0]}, {ends[1]}]", f"points = [{points}]"
    )
    path.write_text(text)
    return str(path)


def start_launcher(tmp_path, *extra, scenario: str = "paper-test1"):
    """``sas-stack run <scenario>`` as a user starts it; returns once the stack is alive."""
    port = free_port()
    launcher = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sas_stack.cli",
            "run",
            scenario,
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--runs-dir",
            str(tmp_path / "runs"),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        process_group=0,  # a job of its own, as a shell starts it: Ctrl-C is killpg(SIGINT)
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


def simulated_and_stack_traces(tmp_path, **kwargs):
    """paper-test1's trace from ``simulate`` and options for a run writing its own trace.

    Returns:
        (simulated trace path, stack trace path, options without the monitor).
    """
    scenario = kwargs.pop("scenario", "paper-test1")
    simulated = tmp_path / "sim.csv"
    done = cli("simulate", scenario, "--trace", str(simulated))
    assert done.returncode == 0, done.stderr
    trace = tmp_path / "stack.csv"
    opts = options(tmp_path, trace=trace, monitor=False, scenario=scenario, **kwargs)
    return simulated, trace, opts


def latest_state(session: zenoh.Session, key: str, after: int = 20):
    """The robot state as any subscriber sees it on the wire, once ``after`` have arrived."""
    from sas_base import wire

    states = []
    sub = session.declare_subscriber(
        key, lambda s: states.append(wire.decode_state(s.payload.to_bytes()))
    )
    while len(states) < after:
        time.sleep(0.01)
    sub.undeclare()
    return states[-1]


@contextlib.contextmanager
def motion_held(stack):
    """Freeze the SAS service: in lockstep, robot_sim waits for its next command meanwhile."""
    stack.processes["sas_service"].send_signal(signal.SIGSTOP)
    try:
        yield
    finally:
        stack.processes["sas_service"].send_signal(signal.SIGCONT)


@contextlib.contextmanager
def motion_paused(stack, slice_s: float = 0.4, breath_s: float = 0.02):
    """Hold the motion for as long as the block takes, however long (lockstep).

    The SAS service is frozen in slices shorter than a Zenoh lease, with a short breath
    between them, so no link expires: the motion advances a few ticks per breath at most.
    """
    done = threading.Event()
    sas = stack.processes["sas_service"]

    def toggle():
        while not done.is_set():
            sas.send_signal(signal.SIGSTOP)
            done.wait(slice_s)
            sas.send_signal(signal.SIGCONT)
            if not done.is_set():
                time.sleep(breath_s)

    thread = threading.Thread(target=toggle, daemon=True, name="motion-paused")
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
        sas.send_signal(signal.SIGCONT)


def line_scenario(start, end, speed: float, bounds: str, description: str) -> str:
    """A scenario file's text: a straight line at ``speed`` with paper-test1's orientation."""
    points = [[float(v) for v in start], [float(v) for v in end]]
    return f"""description = "{description}"
bounds = "{bounds}"
[path]
kind = "line"
points = {points}
[time_law]
speed = {speed}
acceleration = 2.0
jerk = 20.0
dwell = 0.1
[orientation]
rpy_deg = [90.0, 0.0, 90.0]
[robot]
initial_q_deg = [36.0, 0.0, -4.0, 93.0, 54.0, -95.0]
branch = "auto"
"""
