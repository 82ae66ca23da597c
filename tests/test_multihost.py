"""The robot emulator on one host, the planner and the SAS on another: two network
namespaces joined by a veth pair, made (and removed) by the test. Needs root and iproute2."""

import json
import os
import shutil
import subprocess
import sys
import uuid

import pytest

SUBNET = "10.213.7"  # inside the test's own namespaces only

# A stray session on the PC's host: the launcher's own certificate (signed by the run's CA)
# dialling robot_sim's listener straight, until it has a transport; then it commands, asks
# for robot_sim's record and a reset, and prints what reached it.
STRAY = """
import json, sys, time, zenoh
config = zenoh.Config.from_json5(sys.argv[1])
deadline = time.monotonic() + 120
while time.monotonic() < deadline:
    try:
        session = zenoh.open(config)
    except zenoh.ZError:
        time.sleep(0.2)
        continue
    time.sleep(0.5)
    if list(session.info.transports()):
        break
    session.close()
else:
    print(json.dumps({"transports": 0}))
    sys.exit(0)
answers = []
for request in ({"op": "record"}, {"op": "reset", "q": [0.0] * 6}):
    answers += list(session.get("sas/robot/control", payload=json.dumps(request), timeout=1.0))
for _ in range(50):
    session.put("sas/sas/command", b"\\x00" * 64)
time.sleep(0.2)
print(json.dumps({"transports": len(list(session.info.transports())), "answers": len(answers)}))
session.close()
"""


def sh(*args):
    return subprocess.run(list(args), capture_output=True, text=True, timeout=30)


@pytest.fixture
def two_hosts():
    if shutil.which("ip") is None:
        pytest.skip("iproute2 ('ip') is not installed")
    if os.geteuid() != 0:
        pytest.skip("creating network namespaces needs root (CAP_NET_ADMIN)")
    tag = uuid.uuid4().hex[:6]
    sim_ns, ctl_ns = f"sas_sim_{tag}", f"sas_ctl_{tag}"
    created = []
    try:
        for ns in (sim_ns, ctl_ns):
            done = sh("ip", "netns", "add", ns)
            if done.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {done.stderr.strip()}")
            created.append(ns)
        steps = [
            ("ip", "link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}"),
            ("ip", "link", "set", f"va{tag}", "netns", sim_ns),
            ("ip", "link", "set", f"vb{tag}", "netns", ctl_ns),
            ("ip", "-n", sim_ns, "addr", "add", f"{SUBNET}.1/24", "dev", f"va{tag}"),
            ("ip", "-n", ctl_ns, "addr", "add", f"{SUBNET}.2/24", "dev", f"vb{tag}"),
            ("ip", "-n", sim_ns, "link", "set", f"va{tag}", "up"),
            ("ip", "-n", ctl_ns, "link", "set", f"vb{tag}", "up"),
            ("ip", "-n", sim_ns, "link", "set", "lo", "up"),
            ("ip", "-n", ctl_ns, "link", "set", "lo", "up"),
        ]
        for step in steps:
            done = sh(*step)
            if done.returncode != 0:
                pytest.skip(f"cannot set up the veth pair: {done.stderr.strip()}")
        yield sim_ns, ctl_ns
    finally:
        for ns in created:
            sh("ip", "netns", "del", ns)


def test_sim_on_one_host_planner_and_sas_on_another(two_hosts, tmp_path):
    """As the README's several-hosts section: mutual TLS with the certificates of
    ``sas-stack keys``, robot_sim on host A with its own listener for the SAS's control link."""
    sim_ns, ctl_ns = two_hosts
    endpoint, robot = f"tls/{SUBNET}.2:7447", f"tls/{SUBNET}.1:7448"
    keys = tmp_path / "keys"
    hosts = ["--host", f"{SUBNET}.1", "--host", f"{SUBNET}.2"]
    made = subprocess.run(
        [sys.executable, "-m", "sas_stack.cli", "keys", str(keys), *hosts]
        + ["--router", endpoint, "--robot", robot],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert made.returncode == 0, made.stderr
    # the robot host gets its bundle only: robot_sim's key and the CA's certificate
    assert {p.name for p in (keys / "robot").iterdir()} == {
        "ca.pem",
        "ids.json",
        "robot_sim.pem",
        "robot_sim.key",
        "robot_sim.json5",
    }
    assert [p.relative_to(keys).as_posix() for p in keys.rglob("ca.key")] == ["ca/ca.key"]
    from sas_stack.run.keys import tls_settings

    stray_config = {
        "mode": "peer",
        "connect": {"endpoints": [robot]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": tls_settings(keys / "pc", "launcher"),
    }
    stray = subprocess.Popen(
        ["ip", "netns", "exec", ctl_ns, sys.executable, "-c", STRAY, json.dumps(stray_config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    summary = tmp_path / "summary.json"
    launcher = subprocess.Popen(
        [
            "ip",
            "netns",
            "exec",
            ctl_ns,
            sys.executable,
            "-m",
            "sas_stack.cli",
            "run",
            "paper-test1",
            "--no-sim",
            "--keys",
            str(keys),
            "--listen",
            endpoint,
            "--robot-endpoint",
            robot,
            "--runs-dir",
            str(tmp_path / "runs"),
            "--summary",
            str(summary),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    first = launcher.stdout.readline()
    assert first.startswith("run folder"), first + launcher.stderr.read()
    sim_log = open(tmp_path / "robot_sim.log", "w")  # noqa: SIM115
    sim = subprocess.Popen(
        [
            "ip",
            "netns",
            "exec",
            sim_ns,
            sys.executable,
            "-m",
            "robot_sim.node",
            "-c",
            str(keys / "robot" / "robot_sim.json5"),
            "--supervised",
        ],
        stdout=sim_log,
        stderr=subprocess.STDOUT,
    )
    try:
        stray_out, stray_err = stray.communicate(timeout=150)
        out, err = launcher.communicate(timeout=180)
    finally:
        for process in (stray, sim):
            process.terminate()
            process.wait(10)
        sim_log.close()
    assert launcher.returncode == 0, out + err
    s = json.loads(summary.read_text())
    assert s["completed"] and s["violations"] == [] and s["cycles"] > 1000
    assert s["access"]["authentication"] == "mutual TLS" and s["access"]["foreign_sessions"] == {}
    assert "robot_sim stopped" in (tmp_path / "robot_sim.log").read_text()
    # the stray certificate reached robot_sim's listener and got nothing there
    assert json.loads(stray_out.strip().splitlines()[-1]) == {"transports": 1, "answers": 0}, (
        stray_out + stray_err
    )
    c = s["controller"]
    assert c["commands_received"] == s["cycles"] and c["rejected_payloads"] == 0
