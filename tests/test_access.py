"""Only the stack commands the robot: authentication, access control and run epochs.

The attacks come from real second Zenoh sessions on loopback, against the real processes of a
run; the verdicts come from robot_sim's own record and report.
"""

import argparse
import dataclasses
import json
import os
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from stack_helpers import (
    cli,
    free_port,
    latest_state,
    long_scenario,
    motion_held,
    motion_paused,
    options,
    outsider_config,
    run,
    simulated_and_stack_traces,
    stack_session,
)

from sas_base import wire
from sas_base.messages import JointCommand
from sas_base.node import zenoh_config
from sas_stack.run.access import ROLES, local_access, new_zid, owned_keys, router_acl, router_config
from sas_stack.run.capture import query
from sas_stack.run.keys import generate_keys


def test_each_key_is_granted_to_its_owner_only():
    acl = router_acl("sas", tls=False)
    assert acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    granted: dict[tuple[str, str], set[str]] = {}
    for policy in acl["policies"]:
        for rule_id in policy["rules"]:
            rule = rules[rule_id]
            if rule["flows"] != ["ingress"] or rule["permission"] != "allow":
                continue
            for message in rule["messages"]:
                for key in rule["key_exprs"]:
                    granted.setdefault((message, key), set()).update(policy["subjects"])
    assert granted[("put", "sas/sas/command")] == {"sas_service"}
    assert granted[("put", "sas/robot/state")] == {"robot_sim"}
    assert granted[("put", "sas/planner/reference")] == {"planner"}
    assert granted[("declare_queryable", "sas/robot/control")] == {"robot_sim"}
    # control queries come only from the launcher's own session; anyone may read the info
    queries = {key for (message, key) in granted if message == "query"}
    assert queries == {"sas/robot/info", "sas/sas/info", "sas/launcher/sas"}
    assert granted[("query", "sas/launcher/sas")] == {"observer"}  # the operator's switch
    assert granted[("declare_queryable", "sas/robot/info")] == {"robot_sim"}
    puts = {key for (message, key) in granted if message == "put"}
    owned = {key for o in owned_keys("sas").values() for key in o["put"]}
    assert puts == owned and "observer" not in set().union(*granted.values()) - {"observer"}


def test_run_credentials_are_private_and_every_config_is_valid_zenoh(tmp_path):
    access = local_access(tmp_path / "z", "sas", ["tcp/127.0.0.1:7447"], "tcp/127.0.0.1:7448")
    assert stat.S_IMODE((tmp_path / "z").stat().st_mode) == 0o700
    for path in (tmp_path / "z").iterdir():
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    for role in ROLES:
        zenoh.Config.from_file(str(access.node_configs[role]))  # raises if Zenoh refuses it
    robot = json.loads(access.node_configs["robot_sim"].read_text())
    assert robot["listen"]["endpoints"] == ["tcp/127.0.0.1:7448"]
    assert "robot_sim.dictionary" in robot["transport"]["auth"]["usrpwd"]["dictionary_file"]
    dictionary = (tmp_path / "z" / "robot_sim.dictionary").read_text()
    assert dictionary.startswith("sas_service:") and dictionary.count("\n") == 1
    for role in ("sas_service", "planner", "monitor", "observer"):
        assert json.loads(access.node_configs[role].read_text())["listen"]["endpoints"] == []
    assert len(set(access.zids.values())) == len(ROLES)
    assert all(new_zid()[0] != "0" for _ in range(200))  # Zenoh refuses a leading zero
    # no shared-memory transport anywhere: its lazy pool stalls the 2 ms loop (performance.md)
    for role in ROLES:
        config = zenoh.Config.from_file(str(access.node_configs[role]))
        assert config.get_json("transport/shared_memory/enabled") == "false", role
    router = router_config(access, ["tcp/127.0.0.1:0"])
    assert router.get_json("transport/shared_memory/enabled") == "false"
    bare = argparse.Namespace(
        config=None, rt_priority=0, io_priority=0, mode=None, connect=[], listen=[]
    )
    assert zenoh_config(bare).get_json("transport/shared_memory/enabled") == "false"


ROBOT = "tls/127.0.0.1:7448"


def test_keys_keeps_the_ca_apart_and_writes_one_bundle_per_host(tmp_path):
    keys = tmp_path / "k"
    written = generate_keys(keys, ["robot-host"], 30, ["tls/127.0.0.1:7447"], None)
    names = {str(p.relative_to(keys)) for p in written}
    assert {"ca/ca.key", "pc/launcher.pem", "pc/sas_service.key", "pc/planner.json5"} <= names
    assert {"robot/robot_sim.key", "robot/robot_sim.json5", "robot/ca.pem"} <= names
    # the CA's private key is in ca/ only; each bundle holds only its own host's node keys
    assert sorted(p.name for p in keys.rglob("ca.key")) == ["ca.key"]
    assert {p.name for p in (keys / "robot").glob("*.key")} == {"robot_sim.key"}
    assert "robot_sim.key" not in {p.name for p in (keys / "pc").glob("*.key")}
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((keys / "pc" / "planner.pem").read_bytes())
    assert cert.subject.rfc4514_string() == "CN=planner"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "robot-host" in san.get_values_for_type(x509.DNSName)
    for folder in (keys, keys / "ca", keys / "pc", keys / "robot"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert stat.S_IMODE((keys / "pc" / "planner.key").stat().st_mode) == 0o600
    again = cli("keys", str(keys))
    assert again.returncode == 2 and "already holds keys" in again.stderr
    bad = cli("keys", str(tmp_path / "other"), "--router", "tcp/127.0.0.1:7447")
    assert bad.returncode == 2 and "tls/HOST:PORT" in bad.stderr and "Traceback" not in bad.stderr
    # one host's bundle at a time, signed by the CA already there
    split = tmp_path / "split"
    assert cli("keys", str(split), "--bundle", "robot", "--robot", ROBOT).returncode == 0
    assert not (split / "pc").exists()
    assert cli("keys", str(split), "--bundle", "pc").returncode == 0
    assert (split / "pc" / "ca.pem").read_text() == (split / "robot" / "ca.pem").read_text()
    robot = json.loads((split / "robot" / "robot_sim.json5").read_text())
    sas = json.loads((split / "pc" / "sas_service.json5").read_text())
    subjects = {s["id"]: s for s in robot["access_control"]["subjects"]}
    assert subjects["sas_service"]["zids"] == [sas["id"]]  # the same ids across bundles
    assert robot["access_control"]["default_permission"] == "deny"
    # a bundle holding the CA's key is refused by --keys
    (split / "pc" / "ca.key").write_text((split / "ca" / "ca.key").read_text())
    done = cli("run", "paper-test1", "--keys", str(split), "--runs-dir", str(tmp_path / "r"))
    assert done.returncode == 2 and "CA's private key" in done.stderr, done.stderr


_PROBE = """
import sys, time, zenoh
try:
    session = zenoh.open(zenoh.Config.from_json5(sys.argv[1]))
except zenoh.ZError as exc:
    print("refused:", str(exc).splitlines()[0], flush=True)
    sys.exit(0)
time.sleep(float(sys.argv[2]))
print(len(list(session.info.transports())), flush=True)
session.close()
"""


_ARMED_PROBE = """
import sys, time, zenoh
config = zenoh.Config.from_json5(sys.argv[1])
print("armed", flush=True)
sys.stdin.readline()
try:
    session = zenoh.open(config)
except zenoh.ZError as exc:
    print("refused:", str(exc).splitlines()[0], flush=True)
    sys.exit(0)
time.sleep(0.4)
print(len(list(session.info.transports())), flush=True)
session.close()
"""


def _transports_after(config: zenoh.Config, wait: float = 0.5) -> int | str:
    """Transports an outsider session has after ``wait`` [s], or why it was refused.

    In a process of its own: what a refused handshake does to its thread cannot touch the test.
    """
    done = subprocess.run(
        [sys.executable, "-c", _PROBE, str(config), str(wait)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    out = done.stdout.strip()
    if done.returncode != 0 or not out:
        return f"probe died: exit {done.returncode}: {done.stderr.strip()[-300:]}"
    return out if out.startswith("refused") else int(out)


def test_an_outsider_without_credentials_reaches_nothing(tmp_path):
    simulated, trace, opts = simulated_and_stack_traces(tmp_path)
    seen = {}

    def attack(stack):
        with motion_held(stack):  # the probes (a process each) run while the motion waits
            probe(stack)

    def probe(stack):
        router, robot = opts.listen[0], stack.access.robot_endpoint
        targets = {"router": (router, "client"), "router_peer": (router, "peer")}
        targets["robot"] = (robot, "peer")
        threads = [
            threading.Thread(
                target=lambda n=name, t=target: seen.update(
                    {n: _transports_after(outsider_config(*t))}
                )
            )
            for name, target in targets.items()
        ]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        answer = query(stack.session, stack.keys.robot_info, b"") or {}
        seen["robot_after"] = answer.get("status")

    result = run(opts, on_running=attack)
    # the probes ran against the running stack, not one that had already ended
    assert seen.get("robot_after") in ("ready", "running"), seen
    assert isinstance(seen["router"], str)  # a client is refused at the handshake
    assert seen["router_peer"] == 0 and seen["robot"] == 0  # a peer never gets a transport
    assert result.exit_code == 0 and trace.read_text() == simulated.read_text()


def intruder(stack, role: str, keys: wire.Keys):
    """A session with ``role``'s stolen credentials, and the latest robot state it sees."""
    session = stack_session(stack, role)
    return session, latest_state(session, keys.state)


def test_an_insider_with_the_planners_credentials_cannot_command_reset_or_switch(tmp_path):
    """A stolen planner config: it may publish references, nothing else reaches a node."""
    simulated, trace, opts = simulated_and_stack_traces(tmp_path)
    keys = wire.Keys(opts.prefix)
    answers = {}

    def attack(stack):
        # the epoch and the tick, as the wire shows them to the planner
        session, state = intruder(stack, "planner", keys)
        with motion_held(stack):  # the motion waits until every attempt has been made
            attempts(session, state)

    def attempts(session, state):
        bump = np.array([0.05, 0, 0, 0, 0, 0])
        for k in range(state.tick + 20, state.tick + 220):
            command = JointCommand(k, k * 0.002, state.q_command + bump, [0] * 6, [0] * 6)
            session.put(keys.command, wire.encode_command(command, state.epoch))
            session.put(keys.state, wire.encode_state(state))
        for key, payload in (
            (keys.robot_control, wire.encode_json({"op": "reset", "q": [0.0] * 6})),
            (keys.robot_control, wire.encode_json({"op": "start"})),
            (keys.sas_enabled, b"off"),
        ):
            answers[payload] = list(session.get(key, payload=payload, timeout=1.0))
        token = session.liveliness().declare_token(keys.alive("robot_sim"))
        time.sleep(0.2)
        token.undeclare()
        session.close()

    result = run(opts, on_running=attack)
    s = result.summary
    assert result.exit_code == 0, s["verdict"]
    assert trace.read_text() == simulated.read_text()  # not one forged command executed
    assert s["controller"]["commands_received"] == 1314  # only the SAS's reached the robot
    assert s["controller"]["stale_commands"] == 0 and s["sas_service"]["enabled"] is True
    assert len(answers) == 3 and all(replies == [] for replies in answers.values())  # refused
    assert s["access"]["authentication"] == "user/password"
    assert s["access"]["foreign_sessions"] == {}  # an id the run admits is not foreign


def test_a_second_planner_from_a_copy_of_the_config_gets_nothing_into_the_motion(tmp_path, capfd):
    """The duplicate-config case: the planner's credentials, the config without its ``id``,
    streaming paper-test1 0.2 mm off ahead of the real planner. Not one of its references
    reaches the SAS (the router's access control binds the identity to the run's Zenoh ids),
    and the launcher's alarm is in the summary and in the monitor's end-of-run table."""
    from sas_stack.config import load_scenario
    from sas_stack.run.simulate import references_of

    simulated, trace, opts = simulated_and_stack_traces(tmp_path)
    opts.monitor = True
    keys = wire.Keys(opts.prefix)
    refs = references_of(load_scenario("paper-test1"))
    shifted = [
        wire.encode_reference(
            dataclasses.replace(r, position_tool_in_base=r.position_tool_in_base + [0, 2e-4, 0]),
            last=i == len(refs) - 1,
        )
        for i, r in enumerate(refs)
    ]
    seen = {}

    def duplicate(stack):
        session = stack_session(stack, "planner", insider=False)  # a copy without its id
        with motion_held(stack):  # its references go out first, for every tick of the path
            for payload in shifted:
                session.put(keys.reference, payload)
            seen["zid"] = str(session.info.zid())
            time.sleep(0.3)
        session.close()

    result = run(opts, on_running=duplicate)
    s = result.summary
    assert result.exit_code == 0, s["verdict"]
    assert trace.read_text() == simulated.read_text()  # the real planner's path, bit for bit
    assert s["sas_service"]["duplicate_references"] == 0  # none of the copy's arrived
    assert list(s["access"]["foreign_sessions"]) == [seen["zid"]]
    assert s["alarm_counts"]["foreign_session"] == 1
    table = capfd.readouterr().out.split("alarms:")[-1]  # the monitor's, as the run prints it
    assert "foreign_session" in table and seen["zid"] in table, table


def test_commands_of_another_epoch_are_rejected_counted_and_never_executed(tmp_path):
    """Even with the SAS's own credentials, a command must echo the current epoch."""
    simulated, trace, opts = simulated_and_stack_traces(tmp_path)
    keys = wire.Keys(opts.prefix)
    sent = {}

    def replay(stack):
        session, state = intruder(stack, "sas_service", keys)
        n = 0
        for epoch in (0, state.epoch + 1, state.epoch ^ 0xFFFF):  # earlier runs, orphans
            for k in range(state.tick + 30, state.tick + 130):
                command = JointCommand(k, k * 0.002, state.q_command, [0] * 6, [0] * 6)
                session.put(keys.command, wire.encode_command(command, epoch))
                n += 1
        sent["n"] = n
        time.sleep(0.3)
        session.close()

    result = run(opts, on_running=replay)
    s = result.summary
    assert result.exit_code == 0, s["verdict"]
    assert trace.read_text() == simulated.read_text()
    assert s["controller"]["stale_commands"] == sent["n"] == 300
    assert s["controller"]["alarm_counts"]["stale_command"] == 300  # counted exactly
    assert 1 <= s["alarm_counts"]["stale_command"] <= 300  # announced, rate-limited
    assert s["controller"]["epoch"] != 0


def _tls_peer(bundle, identity: str, endpoint: str, zid: str | None = None) -> dict:
    """A peer's Zenoh config dialling ``endpoint`` with ``identity``'s certificate."""
    from sas_stack.run.keys import tls_settings

    config = {
        "mode": "peer",
        "connect": {"endpoints": [endpoint]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": tls_settings(bundle, identity),
    }
    if zid is not None:
        config["id"] = zid
    return config


def test_robot_sims_listener_denies_every_certificate_but_the_sas_and_a_second_ca_everywhere(
    tmp_path,
):
    """The launcher's certificate, robot_sim's own and one freshly signed with the CA's key
    reach robot_sim's private listener (TLS lets a CA-signed certificate in) and get nothing:
    no command executed, no control, record or report answered. A second CA's certificate
    is refused at the handshake by the router and by robot_sim."""
    from sas_stack.run.keys import issue_certificate

    keys_dir = tmp_path / "keys"
    assert cli("keys", str(keys_dir)).returncode == 0
    fresh = tmp_path / "fresh"
    issue_certificate(keys_dir / "ca", "intruder", [], 1, fresh)
    (fresh / "ca.pem").write_text((keys_dir / "ca" / "ca.pem").read_text())
    stray = tmp_path / "stray"
    generate_keys(stray, [], 1, ["tls/127.0.0.1:7447"], None)
    opts = options(tmp_path, keys_dir=keys_dir, monitor=False)
    opts.listen[0] = opts.listen[0].replace("tcp/", "tls/")
    keys = wire.Keys(opts.prefix)
    reached: dict[str, object] = {}
    certificates = [
        ("launcher", keys_dir / "pc", "launcher"),
        ("robot_sim", keys_dir / "robot", "robot_sim"),
        ("fresh", fresh, "intruder"),
    ]

    def attack(stack):
        endpoint = stack.access.robot_endpoint
        probes = {}
        for name, at in [("stray@router", opts.listen[0]), ("stray@robot", endpoint)]:
            config = _tls_peer(stray / "pc", "sas_service", at)
            probes[name] = subprocess.Popen(
                [sys.executable, "-c", _ARMED_PROBE, json.dumps(config)],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
        # the motion waits (lockstep, the SAS frozen in slices) while the intruders try
        with motion_paused(stack):
            for name, bundle, identity in certificates:
                config = _tls_peer(bundle, identity, endpoint)
                session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
                deadline = time.monotonic() + 10.0
                while not list(session.info.transports()) and time.monotonic() < deadline:
                    time.sleep(0.05)
                transports = len(list(session.info.transports()))
                command = JointCommand(10**6, 0.0, [0] * 6, [0] * 6, [0] * 6)
                for _ in range(50):
                    session.put(keys.command, wire.encode_command(command, 1))
                answers = []
                for key, request in [
                    (keys.robot_control, {"op": "record"}),
                    (keys.robot_control, {"op": "reset", "q": [0.0] * 6}),
                    (keys.robot_info, None),
                ]:
                    payload = wire.encode_json(request) if request else b""
                    answers += list(session.get(key, payload=payload, timeout=0.5))
                time.sleep(0.1)
                session.close()
                reached[name] = (transports, len(answers))
            for probe in probes.values():  # a second CA's certificate, at both listeners
                assert probe.stdout.readline().strip() == "armed"
                probe.stdin.write("go\n")
                probe.stdin.flush()
            for name, probe in probes.items():
                out = probe.stdout.readline().strip()
                probe.wait(30)
                reached[name] = out if out.startswith("refused") else int(out)

    result = run(opts, on_running=attack)
    s = result.summary
    assert result.exit_code == 0, s["verdict"]
    assert s["access"]["authentication"] == "mutual TLS"
    for name, *_ in certificates:
        assert reached[name] == (1, 0), (name, reached)  # TLS lets it in; the ACL gives nothing
    for name in ("stray@router", "stray@robot"):
        assert reached[name] == 0 or str(reached[name]).startswith("refused"), reached
    c = s["controller"]
    assert c["stale_commands"] == 0 and c["rejected_payloads"] == 0
    assert c["commands_received"] == s["cycles"] == 1314


def test_run_config_gives_the_router_its_zenoh_config_and_bad_ones_are_one_line_errors(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    done = cli("run", "paper-test1", "--config", str(bad), "--runs-dir", str(tmp_path / "r"))
    assert done.returncode == 2 and "--config" in done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    port = free_port()
    good = tmp_path / "router.json5"
    good.write_text(json.dumps({"listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}}))
    opts = options(tmp_path, zenoh_config=good, monitor=False)
    opts.listen[0] = f"tcp/127.0.0.1:{port}"  # where the nodes dial: the config's listener
    result = run(opts)
    assert result.exit_code == 0 and result.summary["access"]["foreign_sessions"] == {}


def test_a_stolen_config_used_as_is_is_a_foreign_session_by_its_process(tmp_path):
    """A verbatim copy of a node's config (its own Zenoh id) gets in only when that node is
    not connected; the launcher then finds the process behind the link is not the node's."""
    opts = options(tmp_path, scenario=long_scenario(tmp_path, legs=2))
    seen = {}

    def steal(stack):
        with motion_paused(stack):
            stack.processes["monitor"].kill()  # passive: the run goes on without it
            stack.processes["monitor"].wait(10)
            config = zenoh.Config.from_file(str(stack.access.node_configs["monitor"]))
            deadline = time.monotonic() + 10.0
            session = None
            while session is None and time.monotonic() < deadline:
                try:  # Zenoh refuses the id until the dead monitor's link has expired
                    session = zenoh.open(config)
                except zenoh.ZError:
                    time.sleep(0.3)
            assert session is not None, "the monitor's id never came free"
            deadline = time.monotonic() + 10.0
            while not stack.links.foreign and time.monotonic() < deadline:
                time.sleep(0.05)
            seen["foreign"] = dict(stack.links.foreign)
            seen["pid"] = os.getpid()
            session.close()

    result = run(opts, on_running=steal)
    s = result.summary
    assert result.exit_code == 0, s["verdict"]  # the monitor's identity: an alarm, not a stop
    foreign = s["access"]["foreign_sessions"]
    assert list(foreign) == [
        json.loads(Path(s["access"]["config_dir"], "monitor.json5").read_text())["id"]
    ]
    assert seen["foreign"] == foreign
    alarms = [a for a in s["alarms"] if a["kind"] == "foreign_session"]
    assert len(alarms) == 1 and f"from process {seen['pid']}" in alarms[0]["message"]
    assert "not the monitor this launcher started" in alarms[0]["message"]


def test_a_control_path_identity_in_another_process_is_an_impostor():
    from sas_stack.run.sessions import Verdict, judge_link

    local = {"127.0.0.1"}
    started = {"planner": 100, "sas_service": 101}
    expected = {"planner", "sas_service", "robot_sim"}

    def owner(pid):
        return lambda host, port: pid

    def owned(pid, host, port):  # as psutil would say of the node's own tree
        return pid == mine

    mine = os.getpid()
    judged = judge_link(
        "planner", "tcp/127.0.0.1:5000", {"planner": mine}, expected, local, owner(mine), owned
    )
    assert judged.verdict is Verdict.OWN
    judged = judge_link("planner", "tcp/127.0.0.1:5000", started, expected, local, owner(mine))
    assert judged.verdict is Verdict.IMPOSTOR and f"process {mine}" in judged.message
    judged = judge_link("monitor", "tcp/127.0.0.1:5000", started, expected, local, owner(mine))
    assert judged.verdict is Verdict.IMPOSTOR and "this run has no monitor" in judged.message
    # another host, or a node started by hand: nothing to check it against
    assert (
        judge_link("planner", "tls/192.0.2.7:5000", started, expected, local).verdict
        is Verdict.UNCHECKED
    )
    assert (
        judge_link("robot_sim", "tcp/127.0.0.1:5000", started, expected, local).verdict
        is Verdict.UNCHECKED
    )
