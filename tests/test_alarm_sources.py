"""sas_base.alarm_sources: an alarm counts only from the node that may raise it (issue 26)."""

import time

from stack_helpers import motion_held, options, run, stack_session

from sas_base import wire
from sas_base.alarm_sources import ALARM_SOURCES, FORGED, forged_reason, publisher


def test_the_key_names_the_publisher_and_a_robot_kind_comes_only_from_robot_sim():
    assert publisher("sas/alarm/planner") == "planner"
    stop = {"kind": "controller_stop", "node": "robot_sim", "message": "stop"}
    assert forged_reason(stop, "robot_sim") is None
    assert "only robot_sim" in forged_reason(stop, "planner")
    assert "only robot_sim" in forged_reason(stop, "sas_service")
    # a kind any node may raise, but claimed in another's name
    claimed = forged_reason({"kind": "rejected_payload", "node": "robot_sim"}, "planner")
    assert "in the name of 'robot_sim'" in claimed
    assert forged_reason({"kind": "rejected_payload", "node": "planner"}, "planner") is None
    for kind, allowed in ALARM_SOURCES.items():
        for source in ("robot_sim", "sas_service", "planner", "monitor", "launcher"):
            forged = forged_reason({"kind": kind}, source) is not None
            assert forged == (source not in allowed), (kind, source)


def test_a_controller_stop_from_the_planners_key_is_a_forged_alarm_of_the_planner(tmp_path, capfd):
    opts = options(tmp_path, monitor=True)
    keys = wire.Keys(opts.prefix)

    def forge(stack):
        session = stack_session(stack, "planner")
        with motion_held(stack):  # during the motion, whatever the machine's speed
            alarm = {"version": 1, "node": "robot_sim", "kind": "controller_stop", "tick": 5}
            alarm["message"] = "20 consecutive missed deadline(s)"
            alarm["reason"] = {"kind": "communication", "tick": 5, "message": "forged"}
            session.put(keys.alarm("planner"), wire.encode_json(alarm))
            time.sleep(0.5)  # the launcher and the monitor take it in meanwhile
        session.close()

    result = run(opts, on_running=forge)
    s = result.summary
    assert result.exit_code == 0, s["verdict"]
    assert s["alarm_counts"].get(FORGED) == 1, s["alarm_counts"]
    assert "controller_stop" not in s["alarm_counts"]
    (forged,) = [a for a in s["alarms"] if a["kind"] == FORGED]
    assert forged["node"] == "planner"
    assert forged["claimed"] == {"kind": "controller_stop", "node": "robot_sim"}
    shown = capfd.readouterr().out  # the monitor's terminal: its table and alarm lines
    assert "ALARM forged_alarm: planner published a controller_stop alarm" in shown, shown
    assert "ALARM controller_stop" not in shown and "communication_loss" not in shown


def test_a_flood_of_made_up_alarm_kinds_and_huge_alarms_cannot_grow_the_launchers_record():
    import json

    import zenoh

    from sas_stack.run.capture import (
        ALARMS_KEPT,
        MAX_ALARM_KINDS,
        OTHER_KINDS,
        Capture,
    )

    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    session = zenoh.open(config)  # a session of its own: its puts reach its own subscribers
    keys = wire.Keys("flood")
    capture = Capture(session, keys)
    try:
        key = keys.alarm("planner")
        for i in range(2 * MAX_ALARM_KINDS):
            session.put(key, wire.encode_json({"kind": f"made_up_{i}", "node": "planner"}))
        huge = {"kind": "rejected_payload", "node": "planner", "message": "x" * 60_000}
        session.put(key, wire.encode_json(huge))
        deadline = time.monotonic() + 10.0
        while sum(capture.alarm_counts.values()) < 2 * MAX_ALARM_KINDS + 1:
            assert time.monotonic() < deadline, dict(capture.alarm_counts)
            time.sleep(0.05)
        counts = capture.alarm_counts
        # every one counted, in bounded room (the contract's own kinds always by name)
        assert len(counts) == MAX_ALARM_KINDS + 2
        assert counts[OTHER_KINDS] == MAX_ALARM_KINDS and counts["rejected_payload"] == 1
        assert len(capture.alarms) <= ALARMS_KEPT
        kept = [a for a in capture.alarms if a["kind"] == "rejected_payload"]
        assert kept[0]["truncated"] and len(json.dumps(kept[0])) < 1000
    finally:
        capture.close()
        session.close()
