"""The wire contract: round trips and rejections, without Zenoh."""

import math
import struct

import numpy as np
import pytest

from sas_base import wire
from sas_base.messages import CartesianReference, JointCommand
from sas_base.wire import RobotState, RobotStatus, Telemetry


def reference(tick=7):
    return CartesianReference(
        tick=tick,
        t=tick * 0.002,
        position_tool_in_base=[0.1, 0.2, 0.3],
        velocity_tool_in_base=[0.4, 0.0, -0.1],
        acceleration_tool_in_base=[1.0, 2.0, 3.0],
        oRtool=np.eye(3),
        angular_velocity=[0.01, 0.02, 0.03],
        angular_acceleration=[0, 0, 1],
    )


def test_round_trips_are_exact():
    ref = reference()
    decoded = wire.decode_reference(wire.encode_reference(ref, last=True))
    assert decoded.last and decoded.reference.tick == 7
    for name in ("position_tool_in_base", "oRtool", "angular_acceleration"):
        np.testing.assert_array_equal(getattr(decoded.reference, name), getattr(ref, name))
    cmd = JointCommand(3, 0.006, [0.1] * 6, [1.0 / 3.0] * 6, [math.pi] * 6)
    back = wire.decode_command(wire.encode_command(cmd, 2**63 - 1, alarm=True))
    assert back.alarm and not back.last and back.epoch == 2**63 - 1
    np.testing.assert_array_equal(back.command.qd, cmd.qd)
    state = RobotState(
        5, 0.01, RobotStatus.RUNNING, np.arange(6.0), -np.arange(6.0), np.ones(6), epoch=42
    )
    back_state = wire.decode_state(wire.encode_state(state))
    assert back_state.status is RobotStatus.RUNNING and back_state.epoch == 42
    tel = Telemetry(
        1,
        0.002,
        True,
        "lp_relaxed",
        "optimal",
        "two_phase",
        3,
        1234,
        *(np.full(3, float(i)) for i in range(4)),
        np.arange(12.0),
        0.2,
        0.5,
    )
    back = wire.decode_telemetry(wire.encode_telemetry(tel))
    assert (back.sas_status, back.lp_case, back.compute_ns) == ("lp_relaxed", "two_phase", 1234)
    np.testing.assert_array_equal(back.bounds, np.arange(12.0))


def test_sizes_are_fixed_and_documented():
    assert wire.HEADER.size == 20
    assert len(wire.encode_reference(reference())) == 20 + 4 + 24 * 8
    cmd = JointCommand(0, 0.0, [0] * 6, [0] * 6, [0] * 6)
    assert len(wire.encode_command(cmd, 1)) == 20 + 4 + 8 + 18 * 8  # 176: docs/wire.md
    state = RobotState(0, 0.0, RobotStatus.IDLE, np.zeros(6), np.zeros(6), np.zeros(6))
    assert len(wire.encode_state(state)) == 20 + 4 + 8 + 18 * 8


def test_a_version_1_reference_is_still_accepted_but_not_a_version_1_command():
    old = wire.encode_reference(reference())
    old = old[:2] + bytes([1]) + old[3:]
    assert not isinstance(wire.decode_reference(old), wire.Rejection)
    cmd = wire.encode_command(JointCommand(0, 0.0, [0] * 6, [0] * 6, [0] * 6), 1)
    rejected = wire.decode_command(cmd[:2] + bytes([1]) + cmd[3:])
    assert isinstance(rejected, wire.Rejection) and "version 1, expected 2" in rejected.reason


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda b: b[:-1], "bytes, expected"),
        (lambda b: struct.pack("<H", 0x1234) + b[2:], "bad magic"),
        (lambda b: b[:2] + bytes([9]) + b[3:], "version 9"),
        (lambda b: b[:3] + bytes([2]) + b[4:], "message type 2"),
        (lambda b: b[:-8] + struct.pack("<d", float("nan")), "non-finite"),
        (lambda b: b[:-8] + struct.pack("<d", float("inf")), "non-finite"),
    ],
)
def test_bad_payloads_are_rejected_not_raised(mutate, reason):
    cmd = JointCommand(0, 0.0, [0.5] * 6, [0] * 6, [0] * 6)
    result = wire.decode_command(mutate(wire.encode_command(cmd, 7)))
    assert isinstance(result, wire.Rejection) and reason in result.reason


def test_json_messages():
    assert wire.decode_json(wire.encode_json({"op": "start"}))["op"] == "start"
    assert isinstance(wire.decode_json(b"\xff"), wire.Rejection)
    assert isinstance(wire.decode_json(b'{"version": 99}'), wire.Rejection)


@pytest.mark.parametrize(
    "rotation",
    [
        np.diag([1.0, 1.0, 1.0 + 1e-5]),  # a row slightly too long
        np.array([[1.0, 1e-5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),  # rows not orthogonal
        np.zeros((3, 3)),
    ],
)
def test_a_reference_without_a_rotation_is_rejected(rotation):
    payload = bytearray(wire.encode_reference(reference()))
    body = wire.HEADER.size + 4  # the rotation's nine doubles follow the flags and p, v, a
    struct.pack_into("<9d", payload, body + 9 * 8, *rotation.ravel())
    decoded = wire.decode_reference(bytes(payload))
    assert isinstance(decoded, wire.Rejection) and "rotation" in decoded.reason
    # a rotation to within 1e-7 passes
    near = np.eye(3) + 1e-8
    struct.pack_into("<9d", payload, body + 9 * 8, *near.ravel())
    assert not isinstance(wire.decode_reference(bytes(payload)), wire.Rejection)


def test_peek_command_checks_what_decode_command_checks():
    good = wire.encode_command(JointCommand(12, 0.024, [0.1] * 6, [0.2] * 6, [0.3] * 6), epoch=9)
    assert wire.peek_command(good) == (12, 9)
    nan = good[:-8] + np.float64("nan").tobytes()
    wrong_version = good[:2] + bytes([7]) + good[3:]
    for bad in (b"garbage", nan, wrong_version, good[:-1]):
        peeked, decoded = wire.peek_command(bad), wire.decode_command(bad)
        assert isinstance(peeked, wire.Rejection) and isinstance(decoded, wire.Rejection)
        assert peeked.reason == decoded.reason


def test_peek_state_checks_what_decode_state_checks():
    state = RobotState(5, 0.01, RobotStatus.READY, np.zeros(6), np.zeros(6), np.ones(6), epoch=3)
    good = wire.encode_state(state)
    assert wire.peek_state(good) == (5, RobotStatus.READY, 3)
    body = wire.HEADER.size
    unknown = good[:body] + struct.pack("<I", 99) + good[body + 4 :]
    for bad in (b"x" * 10, good[:-8] + np.float64("inf").tobytes(), unknown):
        peeked, decoded = wire.peek_state(bad), wire.decode_state(bad)
        assert isinstance(peeked, wire.Rejection) and isinstance(decoded, wire.Rejection)
        assert peeked.reason == decoded.reason


def test_the_float_paths_give_the_same_bytes_and_values():
    rng = np.random.default_rng(11)
    for _ in range(50):
        q, qd, q_command = rng.normal(size=(3, 6))
        state = RobotState(9, 0.018, RobotStatus.RUNNING, q, qd, q_command, epoch=77)
        from_lists = wire.encode_state_values(
            9, 0.018, RobotStatus.RUNNING, 77, q.tolist(), qd.tolist(), q_command.tolist()
        )
        assert from_lists == wire.encode_state(state)
        cmd = JointCommand(4, 0.008, *rng.normal(size=(3, 6)))
        payload = wire.encode_command(cmd, 5, last=True)
        values, decoded = wire.decode_command_values(payload), wire.decode_command(payload)
        assert (values.tick, values.t, values.last, values.alarm, values.epoch) == (
            decoded.command.tick,
            decoded.command.t,
            decoded.last,
            decoded.alarm,
            decoded.epoch,
        )
        for name in ("q", "qd", "qdd"):
            assert getattr(values, name) == getattr(decoded.command, name).tolist()
    bad = wire.encode_command(JointCommand(0, 0.0, [0.5] * 6, [0] * 6, [0] * 6), 7)[:-8]
    bad += struct.pack("<d", float("nan"))
    assert wire.decode_command_values(bad) == wire.decode_command(bad)  # the same rejection


def test_a_non_finite_state_is_never_encoded():
    nan = [0.0] * 5 + [float("nan")]
    with pytest.raises(ValueError, match="non-finite"):
        wire.encode_state_values(3, 0.006, RobotStatus.RUNNING, 1, nan, [0.0] * 6, [0.0] * 6)


def test_a_bundle_is_cut_into_its_payloads_and_a_bad_tail_is_named():
    rng = np.random.default_rng(5)
    made = {
        wire.MessageType.STATE: lambda k: wire.encode_state(
            RobotState(k, k * 0.002, RobotStatus.RUNNING, *rng.normal(size=(3, 6)), epoch=9)
        ),
        wire.MessageType.COMMAND: lambda k: wire.encode_command(
            JointCommand(k, k * 0.002, *rng.normal(size=(3, 6))), 9
        ),
        wire.MessageType.REFERENCE: lambda k: wire.encode_reference(reference(k)),
    }
    for _ in range(50):
        kinds = rng.choice(list(made), size=int(rng.integers(0, 70)))
        payloads = [(kind, made[kind](k)) for k, kind in enumerate(kinds)]
        parts, rejected = wire.split_bundle(b"".join(p for _, p in payloads))
        assert rejected == []
        for kind in made:
            assert parts.get(kind, []) == [p for k, p in payloads if k == kind]
        if payloads:  # cut short or followed by junk: the whole ones before are kept
            whole = b"".join(p for _, p in payloads)
            cut = int(rng.integers(1, len(payloads[-1][1])))
            parts, rejected = wire.split_bundle(whole[:-cut])
            assert sum(map(len, parts.values())) == len(payloads) - 1 and len(rejected) == 1
            parts, rejected = wire.split_bundle(whole + b"\x01\x02" * 20)
            assert sum(map(len, parts.values())) == len(payloads)
            assert rejected == [f"bundle: no message at byte {len(whole)} (magic 0x201, type 2)"]
    assert wire.split_bundle(b"") == ({}, [])
    too_big = wire.split_bundle(bytes(wire.BUNDLE_MAX_SIZE + 1))
    assert too_big[0] == {} and "at most" in too_big[1][0]


def test_a_command_says_which_state_its_client_knew_or_nothing():
    """COMMAND flag ``seen`` (docs/wire.md): the tick mod 2^16 of the newest STATE known."""
    q = [0.1] * 6
    zeros = [0.0] * 6
    plain = wire.decode_command_values(wire.encode_command_values(5, 0.01, 7, q, zeros, zeros))
    assert plain.seen is None
    for seen in (0, 930, 65535, 65536 + 12):
        payload = wire.encode_command_values(5, 0.01, 7, q, zeros, zeros, True, True, seen=seen)
        decoded = wire.decode_command_values(payload)
        assert (decoded.seen, decoded.last, decoded.alarm, decoded.epoch) == (
            seen & 0xFFFF,
            True,
            True,
            7,
        )
        assert not isinstance(wire.decode_command(payload), wire.Rejection)
