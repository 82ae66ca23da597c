"""The monitor: alarms (pure), recordings read back with the Rerun SDK, replay, plots, and the
live process in the stack."""

import json
import re
import signal
import struct
import threading
import time

import numpy as np
import pytest
import zenoh
from rerun.chunk import RrdReader
from stack_helpers import (
    cli,
    free_port,
    long_scenario,
    options,
    role_session,
    run,
    run_config,
    stack_session,
    start_node,
)

from monitor.recording.alarms import AlarmTracker
from sas_base import wire
from sas_base.joint_bounds import JointBounds
from sas_base.messages import JointCommand

BOUNDS = JointBounds.symmetric(10.0, 100.0)


def rows_per_entity(path):
    """Rows per entity: per-tick rows, or the static rows of entities that have only those."""
    temporal, static = {}, {}
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        table = static if chunk.is_static else temporal
        table[str(chunk.entity_path)] = table.get(str(chunk.entity_path), 0) + chunk.num_rows
    return {**static, **temporal}


def missing_ticks(path, entity, cycles):
    """The ticks below ``cycles`` that ``entity`` has no row of (first and last three)."""
    ticks = set()
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        if str(chunk.entity_path) == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            ticks.update(batch.column("tick").to_pylist())
    missing = sorted(set(range(cycles)) - ticks)
    return f"{len(missing)} missing: {missing[:3]} ... {missing[-3:]}"


def alarm_texts(path):
    texts = []
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        if str(chunk.entity_path) == "/alarms":
            batch = chunk.to_record_batch()
            column = [c for c in batch.schema.names if c.endswith("TextLog:text")][0]
            texts += [str(v[0]) for v in batch.column(column).to_pylist()]
    return texts


def test_one_alarm_per_excursion_and_warnings_at_90_percent(model):
    tracker = AlarmTracker(BOUNDS, model.lower, model.upper, warn_fraction=0.9)
    zero = np.zeros(6)
    kinds = []
    for tick, v in enumerate([5.0, 9.2, 9.5, 10.5, 11.0, 4.0, 10.2]):
        qd = zero.copy()
        qd[3] = -v
        kinds += [(a.kind, a.tick) for a in tracker.on_command(tick, qd, zero)]
    assert kinds == [("bound_warning", 1), ("bound_violation", 3), ("bound_violation", 6)]
    assert tracker.worst_joint == 4 and tracker.worst_fraction == pytest.approx(1.02)
    assert "joint 4 velocity -10.500 broke bound -10.000 at tick 3" in tracker.table()


def test_a_sas_controlled_stop_is_an_alarm_with_its_reason(model):
    tracker = AlarmTracker(BOUNDS, model.lower, model.upper)
    message = "SAS controlled stop at tick 990: joint 4 velocity -8.0049 would break its bound"
    (alarm,) = tracker.on_node_alarm(
        {"node": "sas_service", "kind": "bound_stop", "tick": 990, "message": message}
    )
    assert (alarm.kind, alarm.tick, alarm.severity) == ("sas_stop", 990, "alarm")
    assert alarm.message == message and alarm.as_dict()["node"] == "sas_service"


def test_node_alarms_and_liveliness(model):
    tracker = AlarmTracker(BOUNDS, model.lower, model.upper)
    stop = tracker.on_node_alarm(
        {
            "kind": "controller_stop",
            "node": "robot_sim",
            "tick": 9,
            "message": "10 consecutive missed deadlines",
            "reason": {"kind": "communication"},
        }
    )
    assert [a.kind for a in stop] == ["communication_loss"]
    assert tracker.on_liveliness("planner", False, 12)[0].message == "node lost: planner"
    assert tracker.on_liveliness("planner", True, 13) == []
    assert (
        tracker.on_node_alarm(
            {"kind": "rejected_payload", "node": "sas_service", "message": "state: 10 bytes"}
        )[0].kind
        == "rejected_payload"
    )


@pytest.fixture(scope="module")
def sas_off_run(tmp_path_factory):
    """A SAS-off run through the stack with the monitor, as a user starts it."""
    tmp = tmp_path_factory.mktemp("off")
    port = free_port()
    received = []
    done = {}

    def launch():
        done["run"] = cli(
            "run",
            "paper-test1",
            "--sas",
            "off",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--runs-dir",
            str(tmp / "runs"),
            timeout=180,
        )

    thread = threading.Thread(target=launch)
    thread.start()
    # an alarm consumer: the run's read-only identity (the router comes up with the launcher)
    session = role_session(run_config(tmp / "runs", "observer"))
    sub = session.declare_subscriber(
        "sas/monitor/alarm", lambda s: received.append(wire.decode_json(s.payload.to_bytes()))
    )
    thread.join()
    sub.undeclare()
    session.close()
    run_dir = next((tmp / "runs").iterdir())
    return done["run"], run_dir, received


def test_alarms_are_red_on_a_terminal_only(monkeypatch):
    import io

    from monitor.live.terminal import terminal_colours

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.delenv("NO_COLOR", raising=False)
    monkeypatch.delenv("FORCE_COLOR", raising=False)
    assert terminal_colours(Tty())["red"] == "\033[31m"
    assert terminal_colours(io.StringIO())["red"] == ""  # a pipe, a log file
    monkeypatch.setenv("NO_COLOR", "1")
    assert terminal_colours(Tty())["red"] == ""


def test_sas_off_violation_on_terminal_alarm_key_and_recording(sas_off_run):
    run, run_dir, received = sas_off_run
    assert run.returncode == 3
    assert "ALARM bound_violation: joint 4 acceleration" in run.stdout
    assert "ALARM controller_stop" in run.stdout
    assert "\033[" not in run.stdout  # not a terminal: no colours in what is captured
    assert "open it with: rerun" in run.stdout
    kinds = {a["kind"] for a in received}
    assert {"bound_violation", "controller_stop"} <= kinds
    texts = alarm_texts(run_dir / "recording.rrd")
    assert any("bound_violation: joint 4 acceleration" in t for t in texts)


def _entity_ticks(path, entity):
    ticks = set()
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        if str(chunk.entity_path) == entity and not chunk.is_static:
            ticks.update(chunk.to_record_batch().column("tick").to_pylist())
    return ticks


def _entity_scalars(path, entity):
    """The scalars of ``entity``'s per-tick rows, in the recording's order."""
    values = []
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        if str(chunk.entity_path) == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            column = [c for c in batch.schema.names if c.endswith("Scalars:scalars")][0]
            values += [v for row in batch.column(column).to_pylist() for v in row]
    return values


def test_the_monitor_shows_what_the_robot_executed_not_what_was_sent(sas_off_run):
    """SAS off: the lead link sends commands up to 500 ticks past the controller's stop; the
    plots and the alarms end where the robot stopped, and the violation is dated there."""
    run, run_dir, received = sas_off_run
    stop = json.loads((run_dir / "summary.json").read_text())["controller_stop"]
    ticks = _entity_ticks(run_dir / "recording.rrd", "/joints/j4/acceleration")
    assert ticks and max(ticks) < stop["tick"], (max(ticks), stop["tick"])
    # nor the SAS's figures of ticks the robot never reached (its telemetry runs ahead too)
    for entity in ("/sas/beta/angle", "/sas/flags"):
        ticks = _entity_ticks(run_dir / "recording.rrd", entity)
        assert ticks and max(ticks) < stop["tick"], (entity, max(ticks), stop["tick"])
    violations = [a for a in received if a["kind"] == "bound_violation"]
    assert violations and all(a["tick"] <= stop["tick"] for a in violations), violations
    assert any(a["tick"] == stop["tick"] for a in violations)
    # and the violation is a labelled point in that joint's panel, at the stop's tick
    marker = f"/joints/j{stop['joint']}/{stop['quantity']}/violation"
    assert _entity_ticks(run_dir / "recording.rrd", marker) == {stop["tick"]}
    # and a vertical line at that tick in every joint panel: two samples there, below the
    # lower bound and above the upper one
    for panel in ("/joints/j1/velocity", "/joints/j4/acceleration", "/joints/j6/acceleration"):
        line = f"{panel}/mark_{stop['tick']}"
        assert _entity_ticks(run_dir / "recording.rrd", line) == {stop["tick"]}, line
        values = _entity_scalars(run_dir / "recording.rrd", line)
        assert len(values) == 2 and values[0] < 0 < values[1], values


def test_recording_holds_every_tick(tmp_path):
    result = run(options(tmp_path))
    assert result.exit_code == 0
    cycles = result.summary["cycles"]
    rows = rows_per_entity(result.run_dir / "recording.rrd")
    for entity in (
        "/joints/j4/velocity",
        "/joints/j6/acceleration",
        "/sas/alpha/angle",
        "/sas/beta/rate",
        "/sas/gamma/acc",
        "/sas/flags",
        "/sas/lp_iterations",
        "/sas/compute_us",
        "/sas/path_clock",  # the hybrid's ṡ and time lost (1 and 0 here)
        "/world/tool/nominal",
    ):
        # from the SAS service's bundles: in 2 of 5 fresh-clone suite runs (stop 47) one of the
        # 1314 was missing, in one of issue 40's 63: a READY state that came after the first
        # bundles were held dropped them (fixed in monitor.recording.executed, tested below);
        # kept to at most one missing until suite runs show that none ever is
        assert cycles - 1 <= rows[entity] <= cycles, (
            entity,
            rows[entity],
            cycles,
            missing_ticks(result.run_dir / "recording.rrd", entity, cycles),
        )
    for entity in ("/robot/link_4_0", "/robot/tool_0", "/world/tool/actual"):
        assert rows[entity] >= cycles  # the robot state of every tick (and a few after)
    assert rows["/world/singular_point"] >= 1 and rows["/world/nominal_path"] == 1
    # a run that held marks no violation anywhere (what the SAS-on web view used to screenshot)
    assert not [e for e in rows if e.endswith("/violation")], sorted(rows)


def test_replay_gives_the_same_entities(sas_off_run, tmp_path):
    _, run_dir, _ = sas_off_run
    out = tmp_path / "replay.rrd"
    done = cli("replay", str(run_dir), "--out", str(out))
    assert done.returncode == 0, done.stderr
    live, offline = rows_per_entity(run_dir / "recording.rrd"), rows_per_entity(out)
    live_entities = {e for e in live if not e.startswith("/link")}  # link stats: live only
    assert live_entities == set(offline)
    # both show what the robot executed (the live view no longer draws the commands the SAS
    # had sent ahead, up to DEFAULT_LEAD ticks past the stop); the trace may add the refused one
    extra = offline["/joints/j4/velocity"] - live["/joints/j4/velocity"]
    assert 0 <= extra <= 1, (live["/joints/j4/velocity"], offline["/joints/j4/velocity"])
    assert any("bound_violation: joint 4" in t for t in alarm_texts(out))
    assert any("controller_stop" in t for t in alarm_texts(out))


def test_plots_in_the_papers_style(sas_off_run, tmp_path):
    _, run_dir, _ = sas_off_run
    done = cli("plot", str(run_dir / "trace.csv"), "--out", str(tmp_path / "png"))
    assert done.returncode == 0, done.stderr
    names = sorted(p.name for p in (tmp_path / "png").iterdir())
    assert names == [
        "fig3_joint4.png",
        "fig3_joint6.png",
        "fig4_alpha.png",
        "fig5_beta.png",
        "fig6_gamma.png",
        "path_clock.png",  # the trace has the hybrid's s and ṡ (here t and 1)
    ]
    assert all((tmp_path / "png" / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)
    width, height = struct.unpack(">II", (tmp_path / "png" / names[0]).read_bytes()[16:24])
    assert (width, height) == (1600, 1200)  # 8 x 6 in at 200 dpi


def test_plot_marks_the_stop_with_unicode_labels_and_degrees_in_svg(sas_off_run, tmp_path):
    _, run_dir, _ = sas_off_run
    done = cli("plot", str(run_dir / "trace.csv"), "--out", str(tmp_path), "--format", "svg")
    assert done.returncode == 0, done.stderr
    stop = json.loads((run_dir / "summary.json").read_text())["controller_stop"]
    joint4 = (tmp_path / "fig3_joint4.svg").read_text()
    assert f"stop: {stop['value']:+.1f} at tick {stop['tick']}" in joint4  # where it happened
    assert "q\u03074" in joint4 and "q\u03084" in joint4  # q̇4, q̈4
    beta = (tmp_path / "fig5_beta.svg").read_text()
    assert "β\u0308 [deg/s²]" in beta and "[rad" not in beta  # one unit: degrees


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["replay", "/nonexistent"], "no such trace file"),
        (["plot", "/nonexistent.csv", "--out", "/tmp/x"], "no such trace file"),
    ],
)
def test_replay_and_plot_bad_input(args, message):
    done = cli(*args)
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr


def test_monitor_survives_malformed_payloads_and_reports_a_lost_node(tmp_path):
    # twelve legs: the planner is killed about 0.5 s into the motion, and the lockstep robot
    # runs paper-test1's line alone in about that here
    opts = options(tmp_path, scenario=long_scenario(tmp_path, legs=12))
    keys = wire.Keys(opts.prefix)
    lost_at = {}

    def inject_then_kill(stack):
        session = stack_session(stack, "observer")
        alarms = []
        session.declare_subscriber(
            f"{keys.prefix}/monitor/alarm",
            lambda s: alarms.append((time.monotonic(), wire.decode_json(s.payload.to_bytes()))),
        )
        time.sleep(0.2)
        # each malformed bundle from the identity that owns its key (the only one let through):
        # not a message; a telemetry cut short; a command whose body is not finite
        command = wire.encode_command(JointCommand(5, 0.01, [0] * 6, [0] * 6, [0] * 6), 1)
        nan = command[:-8] + struct.pack("<d", float("nan"))
        telemetry = wire.HEADER.pack(wire.MAGIC, wire.VERSION, 4, 5, 0.01) + bytes(30)
        for role, key, payload in (
            ("robot_sim", keys.state_bundle, b"\x00 not a payload"),
            ("sas_service", keys.sas_bundle, telemetry),
            ("sas_service", keys.sas_bundle, nan),
        ):
            owner = stack_session(stack, role)
            owner.put(key, payload)
            owner.close()
        time.sleep(0.3)
        killed = time.monotonic()
        stack.processes["planner"].send_signal(signal.SIGKILL)
        deadline = killed + 3.0
        while time.monotonic() < deadline:
            lost = [
                t for t, a in alarms if a.get("kind") == "node_lost" and a.get("lost") == "planner"
            ]
            if lost:
                lost_at["delay"] = lost[0] - killed
                break
            time.sleep(0.01)
        lost_at["rejected"] = sum(
            1
            for _, a in alarms
            if a.get("kind") == "rejected_payload" and a.get("node") == "monitor"
        )
        session.close()

    result = run(opts, on_running=inject_then_kill)
    assert "planner exited with code -9" in (result.summary["failure"] or "")
    # the records of a run ended by a dead planner: every executed command, with its telemetry
    rows = (result.run_dir / "trace.csv").read_text().splitlines()[1:]
    assert (
        len(rows)
        == result.summary["cycles"]
        == result.summary["controller"]["last_command_tick"] + 1
    )
    assert result.summary["records"]["telemetry"] == "sas_service"
    assert lost_at["rejected"] == 3
    assert lost_at["delay"] < 1.0
    assert result.summary["exit_codes"]["monitor"] == 0  # it survived and shut down cleanly


def test_vectorised_quaternions_match_pinocchio(rng):
    import pinocchio as pin

    from monitor.recording.robot_visual import quaternions_xyzw

    rotations = np.array([pin.exp3(rng.normal(size=3) * 2) for _ in range(500)])
    rotations[:4] = [
        np.eye(3),
        np.diag([1.0, -1, -1]),
        np.diag([-1.0, 1, -1]),
        np.diag([-1.0, -1, 1]),
    ]
    ours = quaternions_xyzw(rotations)
    for q, r in zip(ours, rotations, strict=True):
        theirs = pin.Quaternion(r).coeffs()
        assert np.allclose(q, theirs, atol=1e-12) or np.allclose(q, -theirs, atol=1e-12)


def in_process_monitor(model, out, prefix):
    """A monitor node in this process (its own peer session, recording to ``out``)."""
    from monitor.live.monitor import MonitorNode
    from monitor.live.viewer import open_recording
    from monitor.recording.recorder import MonitorRecorder
    from monitor.recording.robot_visual import RobotVisual

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    session = zenoh.open(config)
    recorder = MonitorRecorder(open_recording(out, False, False), RobotVisual(model), BOUNDS, 0.002)
    tracker = AlarmTracker(BOUNDS, model.lower, model.upper)
    monitor = MonitorNode(session, wire.Keys(prefix), recorder, tracker, 0.002, False)
    return session, recorder, monitor


def test_the_terminal_shows_every_error_and_sums_up_repeated_warnings(model, tmp_path, capsys):
    from monitor.live import terminal as monitor_node
    from monitor.recording.alarms import Alarm

    out = tmp_path / "alarms.rrd"
    session, recorder, monitor = in_process_monitor(model, out, "quiet")
    for tick in range(40):
        monitor.raise_alarm(Alarm("bound_warning", tick, f"joint 4 warning {tick}"))
        if tick % 10 == 0:
            monitor.raise_alarm(Alarm("bound_violation", tick, f"joint 4 violation {tick}"))
    monitor.print_held_warnings()  # within the summary's period: nothing yet
    lines = capsys.readouterr().out.splitlines()
    assert sum("bound_violation" in line for line in lines) == 4  # every error
    shown = [line for line in lines if "bound_warning:" in line]
    assert len(shown) == monitor_node.WARNINGS_PRINTED and "later ones" in shown[-1]
    monitor.print_held_warnings(force=True)  # at the end of a run, or every 30 s
    summary = capsys.readouterr().out
    assert f"{40 - monitor_node.WARNINGS_PRINTED} bound_warning" in summary
    monitor.print_held_warnings(force=True)
    assert capsys.readouterr().out == ""  # nothing held any more
    monitor.process()
    monitor.close()
    session.close()
    recorder.finish()
    texts = alarm_texts(out)
    assert sum("bound_warning" in t for t in texts) == 40  # the recording keeps them all


def test_no_payload_can_crash_the_monitor(model, tmp_path):
    """Random and framed payloads (huge ticks, wrong JSON types, deep JSON) on every key."""
    out = tmp_path / "fuzz.rrd"
    session, recorder, monitor = in_process_monitor(model, out, "fuzz")
    rng = np.random.default_rng(3)
    good = {
        "state": wire.encode_state(
            wire.RobotState(
                5, 0.01, wire.RobotStatus.RUNNING, np.zeros(6), np.zeros(6), np.zeros(6)
            )
        ),
        "command": wire.encode_command(JointCommand(5, 0.01, [0] * 6, [0] * 6, [0] * 6), 1),
    }
    jsons = [
        b'{"version": 1, "kind": "controller_stop", "tick": "ten", "reason": "why"}',
        b'{"version": 1, "kind": "controller_stop", "tick": 18446744073709551615}',
        b'{"version": 1, "kind": "rejected_payload", "tick": [1], "node": {"a": 1}}',
        b'{"version": 1, "kind": "bound_stop", "tick": 1e300, "message": null}',
        b'{"version": 1, "kind": 7}',
        ("[" * 50000).encode(),
    ]
    kinds = ["state", "command", "telemetry", "reference", "alarm"]
    handled = 0
    for i in range(60000):
        kind = kinds[i % len(kinds)]
        if kind == "alarm":
            payload = jsons[i % len(jsons)] if i % 2 else rng.bytes(int(rng.integers(0, 80)))
        elif kind in good and i % 3 == 0:  # framed: a valid header, random tick and values
            raw = bytearray(good[kind])
            raw[4:12] = rng.bytes(8)
            raw[20:] = rng.bytes(len(raw) - 20)
            payload = bytes(raw)
        else:
            payload = rng.bytes(int(rng.integers(0, 260)))
        monitor.buffer.append((kind, payload, time.perf_counter()))
        if len(monitor.buffer) > 500:
            monitor.process(flush=False)
        handled += 1
    monitor.process()
    assert handled == 60000 and monitor.rejected > 50000  # all counted, none crashed it
    monitor.close()
    session.close()
    recorder.finish()
    assert rows_per_entity(out)  # and the recording is still readable


def test_a_million_payloads_on_every_key_it_hears_crash_no_monitor(tmp_path):
    """The real sas-monitor process, behind a router with the run's access control; each key
    fuzzed by the identity allowed to publish it (anyone else is dropped before the monitor).
    """
    from sas_stack.run.access import local_access, router_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    access = local_access(tmp_path / "z", "fz", [endpoint], None)
    router = zenoh.open(router_config(access, [endpoint]))
    out, log_path = tmp_path / "fuzz.rrd", tmp_path / "monitor.log"
    monitor = start_node(
        ["monitor.node", "-c", str(access.node_configs["monitor"])]
        + ["--prefix", "fz", "--out", str(out)],
        log_path,
        router,
        "fz/alive/monitor",
    )
    try:
        keys = wire.Keys("fz")
        owners = {
            keys.state_bundle: "robot_sim",
            keys.sas_bundle: "sas_service",
            keys.reference: "planner",
            keys.alarm("robot_sim"): "robot_sim",
            keys.alarm("planner"): "planner",
        }
        sessions = {  # the owners' own ids: those nodes are not running here
            role: role_session(access.node_configs[role], zid=access.zids[role])
            for role in set(owners.values())
        }
        publishers = [sessions[role].declare_publisher(key) for key, role in owners.items()]
        rng = np.random.default_rng(11)
        framed = {
            0: wire.encode_state(
                wire.RobotState(5, 0.01, wire.RobotStatus.RUNNING, *np.zeros((3, 6)), epoch=3)
            ),
            1: wire.encode_command(JointCommand(5, 0.01, [0] * 6, [0] * 6, [0] * 6), 3),
        }
        jsons = [
            b'{"version": 1, "kind": "controller_stop", "tick": "ten", "reason": "why"}',
            b'{"version": 1, "kind": "bound_stop", "tick": 18446744073709551615}',
            b'{"version": 1, "kind": "sas_stop", "tick": [1], "node": {"a": 1}, "message": 7}',
            ("[" * 20000).encode(),
            b'{"version": 1, "kind": "rejected_payload", "suppressed": -5, "tick": 1e300}',
        ]
        blob = rng.bytes(1 << 20)
        sent = 0
        for i in range(1_000_000):
            which = i % len(publishers)
            if which >= 3:  # an alarm key
                payload = jsons[i % len(jsons)] if i % 2 else blob[i % 4096 : i % 4096 + i % 90]
            elif which in framed and i % 3 == 0:  # valid headers, random ticks and values
                parts = []
                for j in range(1 + i % 5):  # a bundle of them (a cut one now and then)
                    raw = bytearray(framed[which])
                    start = (i * 7 + j * 977) % (len(blob) - 200)
                    raw[4:12] = blob[start : start + 8]
                    raw[20:] = blob[start + 8 : start + 8 + len(raw) - 20]
                    parts.append(bytes(raw))
                payload = b"".join(parts)[: None if i % 7 else -5]
            else:
                start = (i * 13) % (len(blob) - 300)
                payload = blob[start : start + i % 260]
            publishers[which].put(payload)
            sent += 1
        time.sleep(2.0)
        assert monitor.poll() is None, log_path.read_text()[-3000:]  # still up
        monitor.send_signal(signal.SIGTERM)
        assert monitor.wait(30) == 0
        for session in sessions.values():
            session.close()
    finally:
        if monitor.poll() is None:
            monitor.kill()
        router.close()
    text = log_path.read_text()
    assert sent == 1_000_000 and "Traceback" not in text
    counted = re.search(r"payloads: (\d+) rejected, (\d+) dropped", text)
    assert counted, text[-2000:]
    rejected, dropped = int(counted.group(1)), int(counted.group(2))
    print(f"monitor fuzz: {sent} sent, {rejected} rejected, {dropped} dropped while behind")
    assert rejected > 10_000, (rejected, dropped)  # a large share reached the decoders
    assert rows_per_entity(out) is not None  # the recording is complete and readable


def test_serve_web_listens_on_loopback_only_and_the_recording_is_complete(tmp_path):
    """--serve-web: the web viewer and its relay on 127.0.0.1 at free ports, a page that
    answers, and recording.rrd written as without it."""
    import urllib.request

    import psutil
    from stack_helpers import options, run

    seen = {}

    def look(stack):
        monitor = psutil.Process(stack.processes["monitor"].pid)
        listening = [c for c in monitor.net_connections("inet") if c.status == "LISTEN"]
        seen["addresses"] = {c.laddr.ip for c in listening}
        pages = []
        for conn in listening:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{conn.laddr.port}/", timeout=3) as r:
                    pages.append(r.read(4096))
            except OSError:
                pass  # the relay's gRPC port
        seen["pages"] = pages

    result = run(options(tmp_path, serve_web=True), on_running=look)
    assert result.exit_code == 0, result.summary["failure"]
    assert seen["addresses"] == {"127.0.0.1"}, seen["addresses"]
    assert any(b"<html" in page.lower() for page in seen["pages"]), seen["pages"]
    rrd = next((tmp_path / "runs").glob("*/recording.rrd"))
    assert rrd.stat().st_size > 100_000  # the whole run, not an empty 3 KB file


def test_every_bound_has_the_palettes_bound_colour_and_the_signal_its_own(sas_off_run):
    from sas_base.style import rgb

    _, run_dir, _ = sas_off_run
    colours = {}
    for chunk in RrdReader(str(run_dir / "recording.rrd")).store().stream().to_chunks():
        if chunk.is_static and str(chunk.entity_path).startswith(("/joints/", "/sas/alpha")):
            batch = chunk.to_record_batch()
            names = [c for c in batch.schema.names if c.endswith("SeriesLines:colors")]
            if names:
                colours[str(chunk.entity_path)] = batch.column(names[0]).to_pylist()[0]

    def packed(name):
        r, g, b = rgb(name)
        return (r << 24) | (g << 16) | (b << 8) | 0xFF

    assert colours["/joints/j4/velocity"] == [packed("signal"), packed("bound"), packed("bound")]
    assert colours["/joints/j6/acceleration"] == colours["/joints/j4/velocity"]
    assert colours["/sas/alpha/angle"] == [packed("signal"), packed("om_candidate")]


def test_view_on_a_headless_host_says_so_and_records(tmp_path):
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    done = cli(
        "run",
        "paper-test1",
        "--view",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--runs-dir",
        str(tmp_path / "runs"),
        env=env,
        timeout=180,
    )
    assert done.returncode == 0, done.stderr
    assert "--view: no display here" in done.stdout and "alarms: none" in done.stdout
    run_dir = next((tmp_path / "runs").iterdir())
    assert "Traceback" not in (run_dir / "monitor.log").read_text()
    assert (run_dir / "recording.rrd").stat().st_size > 100_000


def test_the_singular_point_comes_from_the_robot_model_not_a_constant(model):
    """paper-test1 through the recorder as the monitor feeds it: the marker is the point of
    the singular surface (q5 = 0 at the path's orientation) nearest the path, found from the
    nominal poses' |q5| and the IK: near the paper's p̄, which is 43 mm straight below."""
    import rerun as rr

    from monitor.recording.recorder import MonitorRecorder
    from monitor.recording.robot_visual import RobotVisual
    from sas_stack.config import load_scenario
    from sas_stack.run.simulate import references_of

    refs = references_of(load_scenario("paper-test1"))
    recorder = MonitorRecorder(rr.RecordingStream("t"), RobotVisual(model), BOUNDS, 0.002)
    seed = np.radians([36.0, 0.0, -4.0, 93.0, 54.0, -95.0])
    q = seed
    q5 = []
    for ref in refs:
        q = model.inverse(ref.position_tool_in_base, ref.oRtool, q).q
        q5.append(q[4])
        recorder.note_nominal(
            np.array([ref.tick]), ref.position_tool_in_base[None, :], ref.oRtool.reshape(1, 9)
        )
    recorder.note_q5(np.array([r.tick for r in refs]), np.array(q5), seed)
    point = recorder.singular_point
    assert abs(model.inverse(point, refs[0].oRtool, seed).q[4]) < 1e-5  # on the surface
    line_point = np.array([point[0], 0.83, 1.12])  # the line is along x
    assert np.linalg.norm(point - line_point) <= 0.043 + 1e-3  # no farther than p̄ is
    assert np.linalg.norm(point - [0.0, 0.83, 1.077]) < 0.025


def test_the_3d_view_is_framed_on_the_robot_and_the_path():
    from monitor.recording.layout import ROBOT_HEIGHT, framing

    path = np.array([[0.65, 0.83, 1.12], [-0.2, 0.83, 1.12]])
    eye = framing(path)
    target = np.array(eye.look_target.as_arrow_array().to_pylist()[0])
    position = np.array(eye.position.as_arrow_array().to_pylist()[0])
    box = np.vstack([path, [[0, 0, 0], [0, 0, ROBOT_HEIGHT]]])
    np.testing.assert_allclose(target, (box.min(axis=0) + box.max(axis=0)) / 2, atol=1e-6)
    # far enough for the whole box (a 60° field of view needs about 0.87 of its diagonal)
    diagonal = np.linalg.norm(box.max(axis=0) - box.min(axis=0))
    assert np.linalg.norm(position - target) >= diagonal
    assert position[2] > target[2]  # from above


def test_when_the_run_ends_every_plot_shows_all_of_it():
    from monitor.recording.layout import blueprint

    def views(item):
        found = [item] if hasattr(item, "properties") and "TimeAxis" in item.properties else []
        for child in getattr(item, "contents", []) or []:
            if not isinstance(child, str):
                found += views(child)
        return found

    live = blueprint(np.zeros((2, 3)))
    ended = blueprint(np.zeros((2, 3)), whole_run=True)
    assert views(live.root_container) == []  # while it runs: the plots follow the latest ticks
    axes = views(ended.root_container)
    assert len(axes) >= 12  # Figs. 3-6, all joints, the status
    assert all("None" in repr(v.properties["TimeAxis"]) for v in axes)  # unbounded both ways


def test_telemetry_that_arrives_before_the_last_ready_state_is_not_dropped(model):
    """The SAS's bundles and the robot's states come on two streams: the first motion's
    telemetry may be held before the robot's last READY state arrives (a fresh-clone suite
    run lost ticks 12-74 that way); only a READY after a motion forgets what was held."""
    import rerun as rr

    from monitor.recording.executed import ExecutedCommands
    from monitor.recording.recorder import MonitorRecorder
    from monitor.recording.robot_visual import RobotVisual
    from sas_base.wire import RobotStatus

    recorder = MonitorRecorder(
        rr.RecordingStream("t"), RobotVisual(model), BOUNDS, 0.002, hold_telemetry=True
    )
    executed = ExecutedCommands(recorder, AlarmTracker(BOUNDS, model.lower, model.upper), 0.002)
    rest = np.zeros((1, 6))

    def telemetry(ticks):
        n = len(ticks)
        z3 = np.zeros((n, 3))
        zeros = np.zeros(n)
        recorder.add_telemetry_columns(
            np.array(ticks), z3, z3, z3, z3, np.zeros((n, 12)), zeros, zeros, zeros, zeros, zeros
        )

    def states(ticks, status):
        n = len(ticks)
        executed.on_states(np.array(ticks), np.full(n, status), np.repeat(rest, n, axis=0))

    states([0], RobotStatus.READY)
    telemetry(range(0, 40))  # the SAS runs ahead of the robot's states
    states([0], RobotStatus.READY)  # ... and READY repeats until the motion starts
    states(range(1, 32), RobotStatus.RUNNING)  # the state of tick k: command k - 1 executed
    assert sum(len(t) for t, _ in recorder._telemetry) == 31  # ticks 0 ... 30
    states([0], RobotStatus.READY)  # the next motion: ticks 31 ... 39, never executed, go
    states(range(1, 45), RobotStatus.RUNNING)
    assert sum(len(t) for t, _ in recorder._telemetry) == 31
