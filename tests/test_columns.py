"""The monitor's batch paths against its one-by-one paths: decoding, alarms, recording."""

import math
import struct

import numpy as np
import pytest
import rerun as rr

from monitor.recording.alarms import AlarmTracker
from monitor.recording.columns import decode_batch
from monitor.recording.recorder import MonitorRecorder
from monitor.recording.robot_visual import RobotVisual
from sas_base import wire
from sas_base.config import urdf_path
from sas_base.joint_bounds import JointBounds
from sas_base.kinematics import RobotModel
from sas_base.messages import JointCommand
from sas_base.wire import MessageType, RobotState, RobotStatus, Telemetry

DECODERS = {
    MessageType.STATE: wire.decode_state,
    MessageType.COMMAND: wire.decode_command,
    MessageType.REFERENCE: wire.decode_reference,
    MessageType.TELEMETRY: wire.decode_telemetry,
}


def _rotation(rng):
    r = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return r * np.sign(np.linalg.det(r))


def _valid(kind, tick, rng):
    v = rng.normal(size=24)
    if kind is MessageType.STATE:
        status = RobotStatus(int(rng.integers(0, 5)))
        return wire.encode_state(
            RobotState(tick, tick * 0.002, status, v[:6], v[6:12], v[12:18], 7)
        )
    if kind is MessageType.COMMAND:
        command = JointCommand(tick, tick * 0.002, v[:6], v[6:12], v[12:18])
        return wire.encode_command(command, 7, last=bool(tick % 5 == 0), alarm=bool(tick % 3 == 0))
    if kind is MessageType.REFERENCE:
        values = [*v[:9], *_rotation(rng).ravel(), *v[9:15]]
        return wire.encode_reference_values(tick, tick * 0.002, values, last=bool(tick % 7 == 0))
    telemetry = Telemetry(
        tick,
        tick * 0.002,
        bool(tick % 2),
        wire.SAS_STATUS_CODES[tick % len(wire.SAS_STATUS_CODES)],
        wire.LP_STATUS_CODES[tick % len(wire.LP_STATUS_CODES)],
        wire.LP_CASE_CODES[tick % len(wire.LP_CASE_CODES)],
        tick % 9,
        1000 * tick + 3,
        *(v[3 * i : 3 * i + 3] for i in range(4)),
        rng.normal(size=12),
        0.3,
        0.1,
    )
    return wire.encode_telemetry(telemetry)


def _mutate(payload, rng):
    """A payload broken (or not) in one of the ways the wire decoders check."""
    b = bytearray(payload)
    how = int(rng.integers(0, 9))
    if how == 0:
        return bytes(b[: int(rng.integers(0, len(b)))])  # truncated
    if how == 1:
        b[0] ^= 0xFF  # magic
    elif how == 2:
        b[2] = int(rng.choice([0, 1, 3, 9]))  # version
    elif how == 3:
        b[3] = int(rng.integers(0, 8))  # message type (may stay right)
    elif how == 4:
        struct.pack_into("<Q", b, 4, wire.MAX_TICK + int(rng.integers(1, 9)))  # tick
    elif how == 5:
        struct.pack_into("<d", b, 12, math.nan)  # t
    elif how == 6:  # one value (a float, or a code / flag / status word)
        offset = wire.HEADER.size + int(rng.integers(0, (len(b) - wire.HEADER.size) // 4)) * 4
        struct.pack_into("<I", b, offset, int(rng.integers(0, 2**32)))
    elif how == 7:  # a value of the last 8 bytes: a float
        struct.pack_into("<d", b, len(b) - 8, float(rng.choice([math.inf, -math.inf, 1e300])))
    return bytes(b)


@pytest.mark.parametrize("kind", list(DECODERS))
def test_a_batch_accepts_and_rejects_exactly_what_the_wire_decoder_does(kind):
    rng = np.random.default_rng(int(kind) * 1009)
    payloads = []
    for tick in range(600):
        payload = _valid(kind, tick, rng)
        payloads.append(_mutate(payload, rng) if rng.random() < 0.4 else payload)
    if kind is MessageType.REFERENCE:  # rotations near the decoder's 1e-6 boundary
        for scale in (1.0 + 0.49e-6, 1.0 + 0.51e-6, 1.0 + 0.4999999e-6):
            r = _rotation(rng) * math.sqrt(scale)
            payloads.append(
                wire.encode_reference_values(5, 0.01, [0.0] * 9 + [*r.ravel()] + [0.0] * 6)
            )
    scalar = [DECODERS[kind](p) for p in payloads]
    accepted = [
        p for p, d in zip(payloads, scalar, strict=True) if not isinstance(d, wire.Rejection)
    ]
    reasons = sorted(d.reason for d in scalar if isinstance(d, wire.Rejection))
    assert 50 < len(accepted) < len(payloads)  # both kinds of outcome are exercised

    batch = decode_batch(kind, payloads)
    assert sorted(batch.rejected) == reasons
    assert [row.tobytes() for row in batch.rows] == accepted  # the same rows, in order
    for row, payload in zip(batch.rows, accepted, strict=True):
        decoded = DECODERS[kind](payload)
        if kind is MessageType.STATE:
            assert row["tick"] == decoded.tick and RobotStatus(row["status"]) is decoded.status
            assert row["v"][:6].tolist() == decoded.q.tolist()
        elif kind is MessageType.COMMAND:
            assert row["v"][6:12].tolist() == decoded.command.qd.tolist()
            assert bool(row["flags"] & wire.FLAG_SAS_ALARM) == decoded.alarm
        elif kind is MessageType.REFERENCE:
            assert row["v"][:3].tolist() == decoded.reference.position_tool_in_base.tolist()


BOUNDS = JointBounds(
    qd_lower=-np.full(6, 2.0),
    qd_upper=np.full(6, 3.0),
    qdd_lower=-np.full(6, 20.0),
    qdd_upper=np.full(6, 10.0),
)


def _tracker():
    return AlarmTracker(BOUNDS, -np.full(6, 3.0), np.full(6, 3.0), warn_fraction=0.9)


def test_a_batch_of_commands_raises_the_alarms_of_one_by_one():
    rng = np.random.default_rng(3)
    n = 3000
    qd = rng.normal(size=(n, 6)) * 0.8
    qdd = rng.normal(size=(n, 6)) * 3.0
    bursts = rng.random(n) < 0.03  # excursions near and beyond the bounds
    qd[bursts] *= 4.0
    qdd[rng.random(n) < 0.03] *= 4.5
    qd[rng.integers(0, n, 5), rng.integers(0, 6, 5)] = math.nan
    flags = np.repeat(rng.random(n // 50) < 0.3, 50)
    ticks = np.arange(n, dtype=np.uint64)
    one, batched = _tracker(), _tracker()
    expected = []
    for i in range(n):
        expected += one.on_command(i, qd[i], qdd[i], bool(flags[i]))
    got, start = [], 0
    while start < n:
        stop = min(n, start + int(rng.integers(1, 120)))
        got += batched.on_commands(
            ticks[start:stop], qd[start:stop], qdd[start:stop], flags[start:stop]
        )
        start = stop
    assert len(expected) > 20
    assert [a.as_dict() for a in got] == [a.as_dict() for a in expected]
    for name in ("_level", "_armed", "counts", "worst_fraction", "worst_joint", "sas_alarm_active"):
        assert getattr(batched, name) == getattr(one, name), name


def _recorder(tmp_path, name):
    rec = rr.RecordingStream(name)
    rec.set_sinks(rr.FileSink(str(tmp_path / f"{name}.rrd")))
    calls = []
    send = rec.send_columns

    def capture(entity, indexes, columns):
        columns_list = columns._columns if hasattr(columns, "_columns") else columns
        calls.append(
            (
                entity,
                [(i.timeline_name(), i.as_arrow_array().to_pylist()) for i in indexes],
                [c.as_arrow_array().to_pylist() for c in columns_list],
            )
        )
        return send(entity, indexes=indexes, columns=columns)

    rec.send_columns = capture
    return MonitorRecorder(rec, RobotVisual(RobotModel(urdf_path())), BOUNDS, 0.002), calls


def test_the_recorder_sends_the_same_columns_from_batches_as_from_messages(tmp_path):
    rng = np.random.default_rng(11)
    kinds = [MessageType.STATE, MessageType.COMMAND, MessageType.TELEMETRY, MessageType.REFERENCE]
    payloads = {kind: [_valid(kind, tick, rng) for tick in range(400)] for kind in kinds}
    single, single_calls = _recorder(tmp_path, "single")
    batched, batched_calls = _recorder(tmp_path, "batched")
    for chunk in (slice(0, 150), slice(150, 400)):
        for payload in payloads[MessageType.STATE][chunk]:
            state = wire.decode_state(payload)
            single.add_joints(state.tick, state.q)
        for payload in payloads[MessageType.COMMAND][chunk]:
            single.add_command(wire.decode_command(payload).command)
        for payload in payloads[MessageType.TELEMETRY][chunk]:
            single.add_telemetry(wire.decode_telemetry(payload))
        for payload in payloads[MessageType.REFERENCE][chunk]:
            single.add_reference(wire.decode_reference(payload).reference)
        single.flush()
        rows = {kind: decode_batch(kind, payloads[kind][chunk]).rows for kind in kinds}
        batched.add_joint_rows(rows[MessageType.STATE]["tick"], rows[MessageType.STATE]["v"][:, :6])
        command = rows[MessageType.COMMAND]
        batched.add_commands(command["tick"], command["v"][:, 6:12], command["v"][:, 12:18])
        telemetry = rows[MessageType.TELEMETRY]
        v = telemetry["v"]
        batched.add_telemetry_columns(
            telemetry["tick"],
            *(v[:, 3 * i : 3 * i + 3] for i in (1, 0, 2, 3)),
            v[:, 12:24],
            *(telemetry[f] for f in ("sd", "sas", "case", "iterations", "compute_ns")),
        )
        reference = rows[MessageType.REFERENCE]
        batched.add_references(reference["tick"], reference["v"][:, :3])
        batched.flush()
    assert len(single_calls) > 30
    assert sorted(batched_calls, key=repr) == sorted(single_calls, key=repr)
    assert np.array_equal(np.array(batched.nominal_path), np.array(single.nominal_path))
    assert np.array_equal(np.array(batched.actual_path), np.array(single.actual_path))
