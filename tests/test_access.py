"""Only the stack commands the robot: authentication, access control and run epochs.

The attacks come from real second Zenoh sessions on loopback, against the real processes of a
run; the verdicts come from robot_sim's own record and report.
"""

import dataclasses
import json
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from stack_helpers import (
    cli,
    free_port,
    latest_state,
    motion_held,
    options,
    outsider_config,
    run,
    simulated_and_stack_traces,
    stack_session,
)

from sas_base import wire
from sas_base.messages import JointCommand
from sas_stack.access import ROLES, local_access, new_zid, owned_keys, router_acl
from sas_stack.keys import generate_keys
from sas_stack.launcher import query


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


def test_keys_makes_a_ca_and_one_certificate_per_node_and_refuses_to_overwrite(tmp_path):
    written = generate_keys(tmp_path / "k", ["robot-host"], 30, ["tls/127.0.0.1:7447"], None)
    names = {p.name for p in written}
    assert {"ca.pem", "launcher.pem", "sas_service.key", "planner.json5"} <= names
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((tmp_path / "k" / "planner.pem").read_bytes())
    assert cert.subject.rfc4514_string() == "CN=planner"
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "robot-host" in san.get_values_for_type(x509.DNSName)
    assert stat.S_IMODE((tmp_path / "k" / "planner.key").stat().st_mode) == 0o600
    again = cli("keys", str(tmp_path / "k"))
    assert again.returncode == 2 and "already holds keys" in again.stderr
    bad = cli("keys", str(tmp_path / "other"), "--router", "tcp/127.0.0.1:7447")
    assert bad.returncode == 2 and "tls/HOST:PORT" in bad.stderr and "Traceback" not in bad.stderr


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
    from sas_stack.simulate import references_of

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


@pytest.mark.parametrize("role", ["planner", "monitor"])
def test_mutual_tls_run_holds_and_other_identities_cannot_reach_robot_sim(tmp_path, role):
    keys_dir = tmp_path / "keys"
    assert cli("keys", str(keys_dir)).returncode == 0
    opts = options(tmp_path, keys_dir=keys_dir, monitor=False)
    opts.listen[0] = opts.listen[0].replace("tcp/", "tls/")
    keys = wire.Keys(opts.prefix)
    reached = {}

    def attack(stack):
        # the motion waits (lockstep, the SAS frozen) while the intruder connects and sends
        with motion_held(stack):
            # a CA-signed certificate of another role, dialling robot_sim's private listener
            config = json.loads(stack.access.node_configs[role].read_text())
            config.pop("id")
            config["mode"] = "peer"
            config["connect"] = {"endpoints": [stack.access.robot_endpoint]}
            session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
            deadline = time.monotonic() + 5.0
            while not list(session.info.transports()) and time.monotonic() < deadline:
                time.sleep(0.05)
            reached["transports"] = len(list(session.info.transports()))
            command = JointCommand(10**6, 0.0, [0] * 6, [0] * 6, [0] * 6)
            for _ in range(50):
                session.put(keys.command, wire.encode_command(command, 1))
            time.sleep(0.2)
            session.close()

    result = run(opts, on_running=attack)
    s = result.summary
    assert result.exit_code == 0, s["verdict"]
    assert s["access"]["authentication"] == "mutual TLS"
    assert reached["transports"] == 1  # TLS lets a CA-signed certificate in...
    c = s["controller"]
    assert c["stale_commands"] == 0 and c["rejected_payloads"] == 0  # ...its ACL drops it all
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
