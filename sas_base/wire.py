"""Wire contract of the stack: key expressions and fixed little-endian payload layouts.

Every binary payload starts with the same 20-byte header (``<HBBQd``):

| field | type | value |
| --- | --- | --- |
| magic | u16 | 0x5A53 |
| version | u8 | :data:`VERSION` |
| type | u8 | :class:`MessageType` |
| tick | u64 | cycle index |
| t | f64 | sim time [s] = tick · dt |

followed by the body of its type (``docs/wire.md`` lists every field). Decoding never raises:
it returns the message or a :class:`Rejection` naming why (size, magic, version, type,
non-finite value), which the nodes count and report as alarms. Alarms, reports and control
requests are UTF-8 JSON objects with a ``"version"`` field.

Size exception (about 680 lines): the whole contract a planner in another language
implements, in one module and in the order of docs/wire.md (header, keys, each body, bundles,
JSON), so that the two are checked against each other section by section.
"""

from __future__ import annotations

import enum
import json
import math
import struct
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from sas_base.messages import CartesianReference, JointCommand, float_list

MAGIC = 0x5A53
VERSION = 3  # 2: STATE carries the run epoch, COMMAND echoes it; 3: TELEMETRY carries s, ṡ
JSON_VERSION = 1  # JSON alarms, queries and answers (fields are only ever added)
HEADER = struct.Struct("<HBBQd")


class MessageType(enum.IntEnum):
    """Binary message types."""

    REFERENCE = 1
    STATE = 2
    COMMAND = 3
    TELEMETRY = 4


class RobotStatus(enum.IntEnum):
    """Controller state in :class:`RobotState`."""

    IDLE = 0  # waiting for a reset
    READY = 1  # reset done, waiting for the first command (= current pose)
    RUNNING = 2
    STOPPED = 3  # controlled stop after a violation or a communication loss
    FINISHED = 4  # the last command of the trajectory was executed


class Keys:
    """Key expressions under a ``prefix`` (default ``sas``)."""

    def __init__(self, prefix: str = "sas") -> None:
        if not prefix or any(c in prefix for c in "*$?#") or prefix.startswith("/"):
            raise ValueError(f"prefix: not a plain key expression: {prefix!r}")
        self.prefix = prefix
        self.reference = f"{prefix}/planner/reference"
        self.state = f"{prefix}/robot/state"
        self.command = f"{prefix}/sas/command"
        self.telemetry = f"{prefix}/sas/telemetry"
        # bundles: the same payloads, a few tens of ticks in one sample, for the monitor, the
        # launcher and other observers (:func:`split_bundle`); the control path never uses them
        self.state_bundle = f"{prefix}/robot/state_bundle"
        self.sas_bundle = f"{prefix}/sas/bundle"
        self.alarm_all = f"{prefix}/alarm/*"
        self.alive_all = f"{prefix}/alive/*"
        self.sas_enabled = f"{prefix}/sas/enabled"
        self.robot_control = f"{prefix}/robot/control"
        self.robot_info = f"{prefix}/robot/info"
        self.sas_info = f"{prefix}/sas/info"
        self.sas_record = f"{prefix}/sas/record"

    def alarm(self, node: str) -> str:
        """Alarms published by ``node``."""
        return f"{self.prefix}/alarm/{node}"

    def alive(self, node: str) -> str:
        """Liveliness token of ``node``."""
        return f"{self.prefix}/alive/{node}"


@dataclass(frozen=True)
class Rejection:
    """Why a payload was rejected.

    Attributes:
        reason: One line naming the field and the value.
        tick: The tick of its header, when the header was readable (a body that failed).
    """

    reason: str
    tick: int | None = None


_REFERENCE = struct.Struct("<I24d")  # flags, p(3) v(3) a(3) R(9, row-major) ω(3) α(3)
REFERENCE_VALUES = 24  # the floats of a reference
_STATE = struct.Struct("<IQ18d")  # status, epoch, q(6) measured, qd(6) measured, q(6) command
_COMMAND = struct.Struct("<IQ18d")  # flags, epoch, q(6) qd(6) qdd(6)
COMMAND_BODY_SIZE = _COMMAND.size
_TELEMETRY = struct.Struct("<IIIIIQ29d")
# sd_alarm, sas_status, lp_status, lp_case, lp_iterations, compute_ns,
# phi_hat(3) phi(3) phi_dot(3) phi_ddot(3) bounds(12: dphi_min dphi_max ddphi_min ddphi_max)
# q5_nominal, lp_objective, s (reference time [s]), rate (ṡ), rate_change (s̈ [1/s])
TELEMETRY_VALUES = 29  # the floats of a telemetry sample
FLAG_LAST = 1  # reference/command: last tick of the trajectory
FLAG_SAS_ALARM = 2  # command: the SAS raised its alarm flag this tick
FLAG_SEEN = 4  # command: bits 16-31 carry the tick (mod 2^16) of the newest STATE it knew
SEEN_SHIFT = 16

_BODIES = {
    MessageType.REFERENCE: _REFERENCE,
    MessageType.STATE: _STATE,
    MessageType.COMMAND: _COMMAND,
    MessageType.TELEMETRY: _TELEMETRY,
}
_TYPES = {int(kind): kind for kind in MessageType}

# versions a receiver accepts per type: those whose layout of that type is the current one
# (REFERENCE did not change in versions 2 and 3, so version-1 planners still work; STATE and
# COMMAND did not change in version 3; TELEMETRY grew by s and ṡ in version 3)
ACCEPTED_VERSIONS = {
    MessageType.REFERENCE: (1, 2, 3),
    MessageType.STATE: (2, 3),
    MessageType.COMMAND: (2, 3),
    MessageType.TELEMETRY: (3,),
}


# lead link (docs/wire.md): the SAS service's default lead, ticks computed ahead of the robot's
# latest STATE (1 s at 500 Hz). With 200 (0.4 s), 10-minute 500 Hz runs on a 2-core machine
# ended after 36-120 s when the SAS service ran slower than the robot for a second or two
DEFAULT_LEAD = 500
# a reference this many ticks beyond the SAS's cursor (the oldest tick it may still need) is
# dropped with a `reference_beyond_window` alarm: a planner's window is at most this long
# (65 s at 500 Hz), so a flood of far-future references cannot grow the SAS's memory
MAX_REFERENCES_AHEAD = 32_768

MAX_TICK = 2**40  # about 70 years at 500 Hz; a larger tick is a malformed payload


def _header(kind: MessageType, tick: int, t: float) -> bytes:
    return HEADER.pack(MAGIC, VERSION, int(kind), tick, t)


def peek_tick(payload: bytes, kind: MessageType) -> int | None:
    """The tick of a ``kind`` payload from its header alone (None: not one of that kind).

    No check of its body: for a reader that drops some payloads by tick before decoding them
    (the SAS, a reference beyond the window); a payload it keeps is decoded, and checked, then.
    """
    if len(payload) != HEADER.size + _BODIES[kind].size:
        return None
    magic, _version, mtype, tick, _t = HEADER.unpack_from(payload)
    return tick if magic == MAGIC and mtype == kind else None


def _split(payload: bytes, kind: MessageType) -> tuple[int, float, tuple] | Rejection:
    body = _BODIES[kind]
    expected = HEADER.size + body.size
    if len(payload) != expected:
        return Rejection(f"{kind.name.lower()}: {len(payload)} bytes, expected {expected}")
    magic, version, mtype, tick, t = HEADER.unpack_from(payload)
    if magic != MAGIC:
        return Rejection(f"{kind.name.lower()}: bad magic 0x{magic:04x}")
    if version not in ACCEPTED_VERSIONS[kind]:
        accepted = " or ".join(map(str, ACCEPTED_VERSIONS[kind]))
        return Rejection(f"{kind.name.lower()}: version {version}, expected {accepted}")
    if mtype != kind:
        return Rejection(f"{kind.name.lower()}: message type {mtype}, expected {int(kind)}")
    if tick > MAX_TICK:
        return Rejection(f"{kind.name.lower()}: tick {tick} beyond {MAX_TICK}")
    values = body.unpack_from(payload, HEADER.size)
    # a finite sum means finite values; the element-wise check only when it is not
    finite = math.isfinite(t) and math.isfinite(sum(values))
    if not finite and not (
        math.isfinite(t) and all(math.isfinite(v) for v in values if isinstance(v, float))
    ):
        return Rejection(f"{kind.name.lower()}: non-finite value at tick {tick}", tick)
    return tick, t, values


# ------------------------------------------------------------------ reference
def encode_reference(ref: CartesianReference, last: bool = False) -> bytes:
    """Payload of a Cartesian reference."""
    values = [
        *ref.position_tool_in_base.tolist(),  # (no concatenation: five NumPy calls fewer)
        *ref.velocity_tool_in_base.tolist(),
        *ref.acceleration_tool_in_base.tolist(),
        *ref.oRtool.ravel().tolist(),
        *ref.angular_velocity.tolist(),
        *ref.angular_acceleration.tolist(),
    ]
    return encode_reference_values(ref.tick, ref.t, values, last)


def encode_reference_values(
    tick: int, t: float, values: Sequence[float], last: bool = False
) -> bytes:
    """Payload of a reference given as its 24 floats (p, v, a, R row-major, ω, α).

    For a planner that samples plain floats: no message is built (:func:`encode_reference`
    packs a message's values with it).

    Raises:
        ValueError: Not 24 values.
    """
    if len(values) != REFERENCE_VALUES:
        raise ValueError(f"reference: expected {REFERENCE_VALUES} values, got {len(values)}")
    return _header(MessageType.REFERENCE, tick, t) + _REFERENCE.pack(
        FLAG_LAST if last else 0, *values
    )


@dataclass(frozen=True)
class WireReference:
    """A decoded reference and whether it is the last one."""

    reference: CartesianReference
    last: bool


def decode_reference(payload: bytes) -> WireReference | Rejection:
    """Decode a reference payload."""
    split = _split(payload, MessageType.REFERENCE)
    if isinstance(split, Rejection):
        return split
    tick, t, (flags, *v) = split
    try:
        ref = CartesianReference.from_checked_values(tick, t, v)
    except ValueError as exc:
        return Rejection(f"reference: {exc} (tick {tick})", tick)
    return WireReference(ref, bool(flags & FLAG_LAST))


# ------------------------------------------------------------------ state
@dataclass(frozen=True)
class RobotState:
    """State published by the robot emulator every tick.

    Attributes:
        tick: Cycle index.
        t: Sim time [s].
        status: Controller state.
        q: Measured joint positions [rad], (6,).
        qd: Measured joint velocities [rad/s], (6,).
        q_command: Last accepted command (or the reset pose) [rad], (6,).
        epoch: The run epoch, new at every reset (0 before the first); commands must echo it.
    """

    tick: int
    t: float
    status: RobotStatus
    q: np.ndarray
    qd: np.ndarray
    q_command: np.ndarray
    epoch: int = 0


def encode_state(state: RobotState) -> bytes:
    """Payload of a robot state."""
    return encode_state_values(
        state.tick, state.t, state.status, state.epoch, state.q, state.qd, state.q_command
    )


def encode_state_values(
    tick: int,
    t: float,
    status: RobotStatus,
    epoch: int,
    q: Sequence[float],
    qd: Sequence[float],
    q_command: Sequence[float],
) -> bytes:
    """Payload of a robot state from six floats (or an array) for each of q, q̇, q_command.

    The emulator's per-tick path: its measured joints come as lists, and no message is built.

    Raises:
        ValueError: A value is not finite (a state on the wire always is).
    """
    q, qd, q_command = float_list(q), float_list(qd), float_list(q_command)
    if not math.isfinite(t + sum(q) + sum(qd) + sum(q_command)):
        raise ValueError(f"state: non-finite value at tick {tick}: q {q}, qd {qd}")
    body = _STATE.pack(int(status), epoch, *q, *qd, *q_command)
    return _header(MessageType.STATE, tick, t) + body


def peek_state(payload: bytes) -> tuple[int, RobotStatus, int] | Rejection:
    """(tick, status, epoch) of a robot-state payload, checked as :func:`decode_state` does.

    It builds no message: for a reader of a state ring that needs only the newest state but
    must still notice (and count) a malformed older one.
    """
    split = _split(payload, MessageType.STATE)
    if isinstance(split, Rejection):
        return split
    tick, _t, (status, epoch, *_values) = split
    try:
        return tick, RobotStatus(status), epoch
    except ValueError:
        return Rejection(f"state: unknown status {status}")


def decode_state(payload: bytes) -> RobotState | Rejection:
    """Decode a robot-state payload."""
    split = _split(payload, MessageType.STATE)
    if isinstance(split, Rejection):
        return split
    tick, t, (status, epoch, *v) = split
    try:
        status = RobotStatus(status)
    except ValueError:
        return Rejection(f"state: unknown status {status}")
    q, qd, q_command = np.array(v[0:6]), np.array(v[6:12]), np.array(v[12:18])
    return RobotState(tick, t, status, q, qd, q_command, epoch)


# ------------------------------------------------------------------ command
def encode_command(
    command: JointCommand, epoch: int, last: bool = False, alarm: bool = False
) -> bytes:
    """Payload of a joint command for the run ``epoch`` (the one of the STATE it answers)."""
    return encode_command_values(
        command.tick,
        command.t,
        epoch,
        np.asarray(command.q, dtype=float).tolist(),
        np.asarray(command.qd, dtype=float).tolist(),
        np.asarray(command.qdd, dtype=float).tolist(),
        last,
        alarm,
    )


def encode_command_values(
    tick: int,
    t: float,
    epoch: int,
    q: Sequence[float],
    qd: Sequence[float],
    qdd: Sequence[float],
    last: bool = False,
    alarm: bool = False,
    seen: int | None = None,
) -> bytes:
    """:func:`encode_command` from six floats each of q, q̇, q̈ (a reply path on floats).

    ``seen``: the tick of the newest STATE the client knew when it planned the command
    (docs/wire.md, "Queued commands after a miss"); None: not said.
    """
    flags = (FLAG_LAST if last else 0) | (FLAG_SAS_ALARM if alarm else 0)
    if seen is not None:
        flags |= FLAG_SEEN | ((seen & 0xFFFF) << SEEN_SHIFT)
    body = _COMMAND.pack(flags, epoch, *q, *qd, *qdd)
    return _header(MessageType.COMMAND, tick, t) + body


def peek_command(payload: bytes) -> tuple[int, int] | Rejection:
    """(tick, epoch) of a joint-command payload, checked as :func:`decode_command` does.

    It builds no message: a few µs against tens, for a receiver that queues commands ahead
    (robot_sim in the lead link) and decodes each when its tick comes.
    """
    split = _split(payload, MessageType.COMMAND)
    if isinstance(split, Rejection):
        return split
    return split[0], split[2][1]


@dataclass(frozen=True)
class WireCommand:
    """A decoded command with its flags and the run epoch it echoes."""

    command: JointCommand
    last: bool
    alarm: bool
    epoch: int = 0


class CommandValues(NamedTuple):
    """A decoded command as plain floats (:func:`decode_command_values`).

    Attributes:
        tick: Cycle index.
        t: Sim time [s].
        q: Positions [rad], six floats.
        qd: Velocities [rad/s], six floats.
        qdd: Accelerations [rad/s²], six floats.
        last: The path's last command.
        alarm: The SAS's singularity flag.
        epoch: The run epoch it echoes.
        seen: The tick (mod 2^16) of the newest STATE the client knew, or None if not said.
    """

    tick: int
    t: float
    q: list[float]
    qd: list[float]
    qdd: list[float]
    last: bool
    alarm: bool
    epoch: int
    seen: int | None = None


def decode_command_values(payload: bytes) -> CommandValues | Rejection:
    """Decode a joint-command payload to plain floats, with :func:`decode_command`'s checks.

    For a receiver that checks and executes it on floats (robot_sim, each tick): no arrays.
    """
    split = _split(payload, MessageType.COMMAND)
    if isinstance(split, Rejection):
        return split
    tick, t, (flags, epoch, *v) = split
    return CommandValues(
        tick,
        t,
        v[0:6],
        v[6:12],
        v[12:18],
        bool(flags & FLAG_LAST),
        bool(flags & FLAG_SAS_ALARM),
        epoch,
        (flags >> SEEN_SHIFT) & 0xFFFF if flags & FLAG_SEEN else None,
    )


def decode_command(payload: bytes) -> WireCommand | Rejection:
    """Decode a joint-command payload."""
    values = decode_command_values(payload)
    if isinstance(values, Rejection):
        return values
    command = JointCommand.from_values(values.tick, values.t, [*values.q, *values.qd, *values.qdd])
    return WireCommand(command, values.last, values.alarm, values.epoch)


# ------------------------------------------------------------------ telemetry
@dataclass(frozen=True)
class Telemetry:
    """What the SAS reports each tick besides the command (codes: see docs/wire.md).

    Attributes:
        tick: Cycle index.
        t: Sim time [s].
        sd_alarm: SD output.
        sas_status: SasStatus value.
        lp_status: LpStatus value or "off".
        lp_case: WarmStartCase value or "off".
        lp_iterations: Simplex pivots.
        compute_ns: SAS compute time of the cycle [ns].
        phi_hat, phi, phi_dot, phi_ddot: (3,) each [rad, rad/s, rad/s²].
        bounds: (12,) Φ̇⁻, Φ̇⁺, Φ̈⁻, Φ̈⁺.
        q5_nominal: [rad].
        lp_objective: λ of the LP (NaN encoded as 0 when off).
        s: Where the command is on the path's own time line [s] (the reference time the
            SAS followed; ``t`` unless the hybrid slowed the path, docs/sas.md "Hybrid").
        rate: ṡ, the path speed as a share of the nominal (1 unless slowed).
        rate_change: s̈ [1/s] of the path clock the reference was scaled with.
    """

    tick: int
    t: float
    sd_alarm: bool
    sas_status: str
    lp_status: str
    lp_case: str
    lp_iterations: int
    compute_ns: int
    phi_hat: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    phi_ddot: np.ndarray
    bounds: np.ndarray
    q5_nominal: float
    lp_objective: float
    s: float = math.nan  # NaN: the tick's own time t
    rate: float = 1.0
    rate_change: float = 0.0

    def __post_init__(self) -> None:
        if math.isnan(self.s):
            object.__setattr__(self, "s", self.t)


SAS_STATUS_CODES = (
    "ok",
    "lp_relaxed",
    "lp_failed",
    "ik_failed",
    "branch_lost",
    "ik_discontinuous",
    "bound_stop",
    "stopping",
    "stopped",
    "range_stop",
    "reference_invalid",
    "reference_missing",
    "singular",
)
LP_STATUS_CODES = (
    "off",
    "optimal",
    "infeasible",
    "unbounded",
    "iteration_limit",
    "singular_basis",
    "relaxed",  # optimal, after the EBE raised negative right-hand sides to 0
)
LP_CASE_CODES = ("off", "optimal", "primal_feasible", "dual_feasible", "two_phase")


def encode_telemetry(tel: Telemetry) -> bytes:
    """Payload of a telemetry sample."""
    values = [
        *tel.phi_hat.tolist(),  # (lists: four NumPy calls fewer than one concatenation)
        *tel.phi.tolist(),
        *tel.phi_dot.tolist(),
        *tel.phi_ddot.tolist(),
        *tel.bounds.tolist(),
        float(tel.q5_nominal),
        float(tel.lp_objective),
        float(tel.s),
        float(tel.rate),
        float(tel.rate_change),
    ]
    return encode_telemetry_values(
        tel.tick,
        tel.t,
        tel.sd_alarm,
        tel.sas_status,
        tel.lp_status,
        tel.lp_case,
        tel.lp_iterations,
        tel.compute_ns,
        values,
    )


def encode_telemetry_values(
    tick: int,
    t: float,
    sd_alarm: bool,
    sas_status: str,
    lp_status: str,
    lp_case: str,
    lp_iterations: int,
    compute_ns: int,
    values: list[float],
) -> bytes:
    """Payload of a telemetry sample from plain values (the SAS service's per-tick path).

    ``values`` are the 28 floats of the body in their order (docs/wire.md): Φ̂, Φ, Φ̇, Φ̈, the
    12 bounds, q5 of the nominal pose, λ (a non-finite λ, the LP being off, is sent as 0),
    s [s], ṡ and s̈ [1/s].
    """
    if len(values) != TELEMETRY_VALUES:
        raise ValueError(f"telemetry: expected {TELEMETRY_VALUES} values, got {len(values)}")
    if not math.isfinite(values[25]):
        values = [*values[:25], 0.0, *values[26:]]
    body = _TELEMETRY.pack(
        int(sd_alarm),
        SAS_STATUS_CODES.index(sas_status),
        LP_STATUS_CODES.index(lp_status),
        LP_CASE_CODES.index(lp_case),
        lp_iterations,
        compute_ns,
        *values,
    )
    return _header(MessageType.TELEMETRY, tick, t) + body


def decode_telemetry(payload: bytes) -> Telemetry | Rejection:
    """Decode a telemetry payload."""
    split = _split(payload, MessageType.TELEMETRY)
    if isinstance(split, Rejection):
        return split
    tick, t, (sd, sas, lp, case, its, ns, *v) = split
    try:
        names = (SAS_STATUS_CODES[sas], LP_STATUS_CODES[lp], LP_CASE_CODES[case])
    except IndexError:
        return Rejection(f"telemetry: unknown status code at tick {tick}")
    path_s, rate = v[26], v[27]
    if not 0.0 < rate <= 1.0:
        return Rejection(f"telemetry: rate (ṡ) {rate!r} at tick {tick}, allowed (0, 1]")
    if not 0.0 <= path_s <= t + 1e-9:
        return Rejection(f"telemetry: s {path_s!r} s at tick {tick}, allowed [0, t = {t!r}]")
    a = np.array(v)
    return Telemetry(
        tick,
        t,
        bool(sd),
        *names,
        its,
        ns,
        a[0:3],
        a[3:6],
        a[6:9],
        a[9:12],
        a[12:24],
        float(a[24]),
        float(a[25]),
        float(a[26]),
        float(a[27]),
        float(a[28]),
    )


# ------------------------------------------------------------------ JSON messages
MAX_JSON_BYTES = 65536  # a control message or an alarm is small; anything larger is rejected


BUNDLE_MAX_AGE = 0.05  # [s] a bundle is sent once its oldest payload is this old
BUNDLE_MAX_PARTS = 64  # payloads in one bundle at most
BUNDLE_MAX_SIZE = 2**20  # [bytes] a larger bundle is rejected whole
STATE_BUNDLE_KINDS = (MessageType.STATE,)  # what a robot's state bundle carries


def split_bundle(
    payload: bytes, kinds: Collection[MessageType] | None = None
) -> tuple[dict[MessageType, list[bytes]], list[str]]:
    """The binary payloads a bundle carries, per type, in their order; and what was rejected.

    A bundle is whole payloads of any types laid end to end, each with its own header; each
    one's length follows from its type. This only cuts: each part is still to be decoded (the
    decoders check it). Cutting stops at the first part whose header is not ours or that the
    bundle truncates (one rejection names it); the parts before it are kept. With ``kinds``,
    the parts of any other type are left out, with one rejection per such type.
    """
    parts: dict[MessageType, list[bytes]] = {}
    if len(payload) > BUNDLE_MAX_SIZE:
        return parts, [f"bundle: {len(payload)} bytes, at most {BUNDLE_MAX_SIZE}"]
    offset, end = 0, len(payload)
    while offset < end:
        if end - offset < HEADER.size:
            return parts, [f"bundle: {end - offset} bytes left at byte {offset}, not a header"]
        magic, _version, mtype, _tick, _t = HEADER.unpack_from(payload, offset)
        if magic != MAGIC or mtype not in _TYPES:
            return parts, [f"bundle: no message at byte {offset} (magic {magic:#x}, type {mtype})"]
        kind = _TYPES[mtype]
        size = HEADER.size + _BODIES[kind].size
        if offset + size > end:
            return parts, [f"bundle: the {kind.name.lower()} at byte {offset} is cut short"]
        parts.setdefault(kind, []).append(payload[offset : offset + size])
        offset += size
    if kinds is None:
        return parts, []
    foreign = [kind for kind in parts if kind not in kinds]
    return (
        {kind: p for kind, p in parts.items() if kind in kinds},
        [f"bundle: carries a {kind.name.lower()}" for kind in foreign],
    )


def encode_json(obj: dict[str, Any]) -> bytes:
    """UTF-8 JSON payload with the contract version."""
    return json.dumps({"version": JSON_VERSION, **obj}).encode()


def decode_json(payload: bytes) -> dict[str, Any] | Rejection:
    """Decode a JSON payload (an object of this contract version)."""
    if len(payload) > MAX_JSON_BYTES:
        return Rejection(f"json: {len(payload)} bytes, more than {MAX_JSON_BYTES}")
    try:
        obj = json.loads(payload.decode())
    except (UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError is a ValueError
        return Rejection(f"json: {exc}")
    except RecursionError:
        return Rejection("json: nested too deeply")
    if not isinstance(obj, dict) or obj.get("version") != JSON_VERSION:
        return Rejection(f"json: not an object of version {JSON_VERSION}")
    return obj
