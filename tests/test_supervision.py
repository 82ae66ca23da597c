"""Supervision and robustness of the stack: real processes, real Zenoh on loopback."""

import json
import random
import signal
import time

import psutil
from rerun.chunk import RrdReader
from stack_helpers import (
    long_scenario,
    options,
    run,
    simulated_and_stack_traces,
    stack_session,
    start_launcher,
    wait_for_motion,
)

from sas_base import wire


def test_a_frozen_launcher_brakes_the_robot_and_every_node_exits(tmp_path):
    """SIGSTOP: no parent-death signal, the router freezes; the links' lease (2 s) expires.

    A frozen router holds up nothing of the control path (the observers' streams are dropped,
    never waited for), so the motion must last longer than the lease for a brake to be seen.
    """
    launcher, children = start_launcher(tmp_path, scenario=long_scenario(tmp_path))
    wait_for_motion(tmp_path)
    launcher.send_signal(signal.SIGSTOP)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            running = [p for p in children if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
            if not running:
                break
            time.sleep(0.1)
        assert not running, [" ".join(p.cmdline()[1:4]) for p in running]
    finally:
        launcher.send_signal(signal.SIGCONT)
        launcher.kill()
        launcher.wait(10)
    run_dir = next((tmp_path / "runs").iterdir())
    sim_log = (run_dir / "robot_sim.log").read_text()
    assert "the launcher's liveliness token went away" in sim_log
    # the robot braked: by its own supervision, or first by the SAS, which lost the planner's
    # token with the router (a controlled stop, then the motion's end at rest)
    sas_log = (run_dir / "sas_service.log").read_text()
    braked_by_sas = "ALARM reference_missing" in sas_log and "trajectory finished" in sim_log
    assert "stopped the motion in a controlled way" in sim_log or braked_by_sas, sim_log


def test_a_killed_launcher_leaves_no_process_and_a_braked_robot(tmp_path):
    # lockstep, on a motion of twelve legs: still under way when the launcher is killed (the
    # lockstep robot runs paper-test1's line alone in about half a second here)
    launcher, children = start_launcher(tmp_path, scenario=long_scenario(tmp_path, legs=12))
    assert len(children) == 4
    wait_for_motion(tmp_path)
    launcher.send_signal(signal.SIGKILL)
    launcher.wait(timeout=5)
    gone, alive = psutil.wait_procs(children, timeout=5)
    assert not alive, [p.name() for p in alive]  # no orphan can join a later run
    run_dir = next((tmp_path / "runs").iterdir())
    sim_log = (run_dir / "robot_sim.log").read_text()
    # braked to a stop: on the parent-death SIGTERM or on the launcher's lost token, first wins
    assert "stopped the motion in a controlled way" in sim_log, sim_log[-2000:]
    assert "shutdown requested" in sim_log or "launcher's liveliness token went away" in sim_log
    assert "robot_sim stopped" in sim_log
    for name in ("sas_service", "planner", "monitor"):
        assert f"{name} stopped" in (run_dir / f"{name}.log").read_text()


def test_sigterm_brakes_the_robot_in_lockstep_even_while_it_waits(tmp_path):
    result = {}

    def freeze_then_term(stack):
        while stack.capture.state is None or stack.capture.state.tick < 100:
            time.sleep(0.005)
        stack.processes["sas_service"].send_signal(signal.SIGSTOP)  # robot_sim now waits
        time.sleep(0.2)
        start = time.monotonic()
        stack.processes["robot_sim"].send_signal(signal.SIGTERM)
        result["code"] = stack.processes["robot_sim"].wait(5)
        result["seconds"] = time.monotonic() - start
        stack.processes["sas_service"].send_signal(signal.SIGCONT)

    outcome = run(options(tmp_path, lockstep_timeout=10.0, monitor=False), freeze_then_term)
    assert result["code"] == 0 and result["seconds"] < 2.0  # not the 10 s lockstep timeout
    sim_log = (outcome.run_dir / "robot_sim.log").read_text()
    assert "controlled stop: shutdown requested (signal)" in sim_log
    # the launcher saw the controlled stop (from robot_sim's own alarm), or robot_sim's exit
    # first (a node of the control path gone): exit 3 or 4, and the verdict says why
    assert outcome.exit_code in (3, 4)
    verdict = outcome.summary["verdict"]
    assert verdict["kind"] == "shutdown" and "shutdown requested" in verdict["message"]


def test_the_monitor_dying_is_an_alarm_the_run_goes_on_and_its_recording_reads(tmp_path):
    seen = [(time.monotonic(), 0)]  # (wall time, robot tick) as the motion goes

    def kill_monitor(stack):
        # killed 2 s into the motion, whatever the speed of the lockstep robot: the recording
        # must then hold the data up to 1.5 s before (paper-test1's line alone lasts about 1 s
        # in lockstep or less, so the motion is the line travelled eight times)
        give_up = time.monotonic() + 60
        while time.monotonic() < give_up:
            tick = stack.capture.state.tick if stack.capture.state else 0
            seen.append((time.monotonic(), tick))
            started = [t for t, k in seen if k > 0]
            if started and seen[-1][0] - started[0] >= 2.0:
                break
            time.sleep(0.005)
        stack.processes["monitor"].send_signal(signal.SIGKILL)

    # twenty legs: the lockstep robot runs a leg in 0.2-0.5 s here, so the motion outlasts
    # the 2 s before the kill with room (eight legs, 9,801 ticks, were once done in under 2 s
    # on a quiet machine, and four often)
    result = run(options(tmp_path, scenario=long_scenario(tmp_path, legs=20)), kill_monitor)
    assert result.exit_code == 0, result.summary["failure"]
    s = result.summary
    killed_at, tick_at_kill = seen[-1]
    assert s["completed"] and s["verdict"]["held"]
    assert s["cycles"] > tick_at_kill > 0, "the motion ended before the monitor was killed"
    assert [a["kind"] for a in s["alarms"]].count("monitor_lost") == 1
    # the killed monitor's recording opens, with the data up to at most 1.5 s before the kill
    # (it sends to Rerun every 0.5 s, and Rerun's file sink batches on top of that)
    tick_before = max(tick for t, tick in seen if t <= killed_at - 1.5)
    assert tick_before > 0, seen[:: max(1, len(seen) // 20)]
    recorded = 0
    store = RrdReader(str(result.run_dir / "recording.rrd")).stream().collect()  # no footer
    for chunk in store.stream().to_chunks():
        if str(chunk.entity_path) == "/joints/j4/velocity" and not chunk.is_static:
            batch = chunk.to_record_batch()
            recorded = max(recorded, max(batch.column("tick").to_pylist()))
    assert recorded >= tick_before, (recorded, tick_before)


def test_every_malformed_query_gets_an_answer(tmp_path):
    opts = options(tmp_path, monitor=False)
    keys = wire.Keys(opts.prefix)
    counts = {}

    def fuzz(stack):
        session = stack.session  # the launcher's own: the only identity allowed to query
        rng = random.Random(7)
        payloads = [
            b"",
            b"{",
            b"[]",
            b"null",
            b'{"version": 1}',
            b'{"version": 1, "op": 3}',
            b'{"version": 1, "op": "reset", "q": "abc"}',
            b'{"version": 1, "op": "reset", "q": {"a": 1}}',
            b'{"version": 1, "op": "reset", "q": [10, 10, 10, 10, 10, 10]}',
            b'{"version": 1, "op": "reset", "q": [true, 0, 0, 0, 0, 0]}',
            b'{"version": 1, "op": ["start"]}',
            ("[" * 100000).encode(),
            b"\xff\xfe",
            b" off\n",
        ]
        payloads += [bytes(rng.randrange(256) for _ in range(rng.randrange(64))) for _ in range(80)]
        for key in (keys.robot_control, keys.sas_enabled, f"{keys.prefix}/sas/report"):
            answered = 0
            for payload in payloads:
                replies = list(session.get(key, payload=payload, timeout=2.0))
                oks = [r.ok for r in replies if r.ok is not None]
                if len(oks) == 1:
                    answer = json.loads(oks[0].payload.to_bytes())
                    assert isinstance(answer.get("ok"), bool)
                    answered += 1
            counts[key] = (answered, len(payloads))

    result = run(opts, on_running=fuzz)
    for key, (answered, sent) in counts.items():
        assert answered == sent, key
    # none of it moved the robot or switched the SAS: the run is the same as ever
    assert result.exit_code == 0 and result.summary["verdict"]["held"]


def test_nodes_listen_on_loopback_only(tmp_path):
    listening = {}

    def inspect(stack):
        for name, process in stack.processes.items():
            sockets = psutil.Process(process.pid).net_connections(kind="inet")
            listening[name] = {c.laddr.ip for c in sockets if c.status == psutil.CONN_LISTEN}

    result = run(options(tmp_path), on_running=inspect)
    assert result.exit_code == 0
    assert set(listening) == {"robot_sim", "sas_service", "planner", "monitor"}
    # only robot_sim listens (the SAS's private link), on loopback; the others only dial
    assert listening == {
        "robot_sim": {"127.0.0.1"},
        "sas_service": set(),
        "planner": set(),
        "monitor": set(),
    }


def test_the_trace_is_what_the_robot_executed_not_the_first_payload_on_the_bus(tmp_path):
    simulated, trace, opts = simulated_and_stack_traces(tmp_path)
    keys = wire.Keys(opts.prefix)

    def pre_empt(stack):
        session = stack_session(stack, "sas_service")  # the only identity let through
        while stack.capture.state is None or stack.capture.state.tick < 50:
            time.sleep(0.002)
        for tick in range(100, 1314):  # a well-framed header, a truncated body: malformed
            session.put(keys.command, wire.HEADER.pack(wire.MAGIC, wire.VERSION, 3, tick, 0.0))
        session.close()

    result = run(opts, on_running=pre_empt)
    assert result.exit_code == 0, result.summary["verdict"]
    assert result.summary["record"] == "robot_sim"
    assert result.summary["controller"]["rejected_payloads"] == 1214  # every one counted
    assert trace.read_text() == simulated.read_text()  # all 1,314 rows, bit for bit
    # the flood of alarms is rate-limited at its source and counted: the summary stays small
    assert result.summary["controller"]["alarm_counts"]["rejected_payload"] == 1214
    assert 20 <= result.summary["alarm_counts"]["rejected_payload"] <= 1214
    kept = [a for a in result.summary["alarms"] if a["kind"] == "rejected_payload"]
    assert 20 <= len(kept) <= 100


def _loopback_sessions():
    import socket

    import zenoh

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    configs = []
    for role in ("listen", "connect"):
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5(f"{role}/endpoints", json.dumps([endpoint]))
        configs.append(config)
    first = zenoh.open(configs[0])
    return first, zenoh.open(configs[1])


def test_supervision_confirms_a_lost_token_before_stopping():
    """A DELETE of the launcher's token stops a node only if the launcher no longer answers.

    The "launcher" session undeclares its token and declares it again at once: the watch
    asks for it, finds it and keeps running. Undeclared for good, the watch fires within
    the confirmation's timeout.
    """
    from sas_base.node import CONFIRM_DELAY, CONFIRM_TIMEOUT, LauncherWatch

    launcher, supervised = _loopback_sessions()
    try:
        key = "test/alive/launcher"
        token = launcher.liveliness().declare_token(key)
        lost = []
        watch = LauncherWatch(supervised, key, lost.append, grace=5.0)
        time.sleep(0.5)
        token.undeclare()
        token = launcher.liveliness().declare_token(key)  # back within the confirmation delay
        time.sleep(CONFIRM_DELAY + CONFIRM_TIMEOUT + 0.5)
        assert lost == []
        token.undeclare()
        deadline = time.monotonic() + CONFIRM_DELAY + CONFIRM_TIMEOUT + 3.0
        while not lost and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lost == ["the launcher's liveliness token went away"]
        watch.close()
    finally:
        supervised.close()
        launcher.close()
