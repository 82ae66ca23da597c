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
            str(keys / "robot_sim.json5"),
            "--supervised",
        ],
        stdout=sim_log,
        stderr=subprocess.STDOUT,
    )
    try:
        out, err = launcher.communicate(timeout=180)
    finally:
        sim.terminate()
        sim.wait(10)
        sim_log.close()
    assert launcher.returncode == 0, out + err
    s = json.loads(summary.read_text())
    assert s["completed"] and s["violations"] == [] and s["cycles"] > 1000
    assert s["access"]["authentication"] == "mutual TLS" and s["access"]["foreign_sessions"] == {}
    assert "robot_sim stopped" in (tmp_path / "robot_sim.log").read_text()
