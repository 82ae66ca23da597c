"""The bus of a running run at your fingertips: ``sas-stack echo``, ``topics`` and ``sas``.

Every command here opens a session with the run's read-only ``observer`` identity (its config
in ``<run>/zenoh/observer.json5``, without its fixed Zenoh id, so that any number may watch)
and decodes the contract's payloads (docs/wire.md) to one line per sample: like
``ros2 topic echo`` or ``z_sub``. Only the launcher may query ``sas/enabled``; ``sas on|off``
asks the launcher (``<prefix>/launcher/sas``), which forwards the switch.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from sas_base import wire
from sas_base.node import zenoh_error

ECHO_KEYS = {  # key below the prefix → what it carries
    "planner/reference": "REFERENCE, one per tick",
    "robot/state": "STATE, one per tick",
    "sas/command": "COMMAND, one per tick",
    "sas/telemetry": "TELEMETRY, one per tick",
    "robot/state_bundle": "bundles of STATEs",
    "sas/bundle": "bundles of COMMANDs and TELEMETRYs",
    "alarm/*": "the nodes' alarms (JSON)",
    "monitor/alarm": "the monitor's alarms (JSON)",
    "alive/*": "liveliness tokens",
}


class BusError(Exception):
    """A run that cannot be reached, or a key that is not the contract's (one line)."""


def observer_config(run_dir: Path | None, runs_dir: Path = Path("runs")) -> Path:
    """The observer config of ``run_dir``, or of the newest run under ``runs_dir``."""
    if run_dir is None:
        runs = sorted(runs_dir.glob("*/zenoh/observer.json5")) if runs_dir.is_dir() else []
        if not runs:
            raise BusError(f"--run: no run under {runs_dir}/ (start one with sas-stack run)")
        return runs[-1]
    path = run_dir / "zenoh" / "observer.json5"
    if not path.is_file():
        raise BusError(f"--run {run_dir}: no zenoh/observer.json5 there (not a run folder)")
    return path


def open_observer(config_path: Path):
    """A Zenoh session with the observer's credentials, as one more watcher.

    Its id is a watcher's (:func:`sas_stack.run.access.watcher_zid`): many may watch at once, and
    the launcher counts them as watchers, not as foreign sessions.
    """
    import zenoh

    from sas_stack.run.access import watcher_zid

    try:
        data = json.loads(config_path.read_text())
    except (OSError, ValueError) as exc:
        raise BusError(f"{config_path}: {exc}") from None
    observer_id = data.get("id")
    if isinstance(observer_id, str) and observer_id:
        data["id"] = watcher_zid(observer_id)
    else:
        data.pop("id", None)
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(data)))
    except zenoh.ZError as exc:
        raise BusError(
            f"cannot reach the run of {config_path.parent.parent}: {zenoh_error(exc)}"
            " (has it ended?)"
        ) from None


def _deg(values) -> str:
    return "[" + ", ".join(f"{math.degrees(v):+.3f}" for v in values) + "]"


def _vec(values, digits: int = 4) -> str:
    return "[" + ", ".join(f"{v:+.{digits}f}" for v in values) + "]"


def describe(payload: bytes) -> str:
    """One line for a payload of the contract (angles in degrees, lengths in m)."""
    if payload[:1] == b"{":
        decoded = wire.decode_json(payload)
        if isinstance(decoded, wire.Rejection):
            return f"rejected: {decoded.reason}"
        return json.dumps(decoded, separators=(",", ":"))[:400]
    if len(payload) < wire.HEADER.size:
        return f"rejected: {len(payload)} bytes, shorter than a header"
    kind = wire.HEADER.unpack_from(payload)[2]
    if kind == wire.MessageType.REFERENCE:
        ref = wire.decode_reference(payload)
        if isinstance(ref, wire.Rejection):
            return f"rejected: {ref.reason}"
        r = ref.reference
        last = " LAST" if ref.last else ""
        return (
            f"REFERENCE tick {r.tick} t {r.t:.3f} s p {_vec(r.position_tool_in_base)} m"
            f" v {_vec(r.velocity_tool_in_base)} m/s{last}"
        )
    if kind == wire.MessageType.STATE:
        state = wire.decode_state(payload)
        if isinstance(state, wire.Rejection):
            return f"rejected: {state.reason}"
        return (
            f"STATE tick {state.tick} t {state.t:.3f} s {state.status.name} epoch {state.epoch}"
            f" q {_deg(state.q)} deg"
        )
    if kind == wire.MessageType.COMMAND:
        cmd = wire.decode_command(payload)
        if isinstance(cmd, wire.Rejection):
            return f"rejected: {cmd.reason}"
        c = cmd.command
        flags = (" LAST" if cmd.last else "") + (" SAS-ALARM" if cmd.alarm else "")
        return f"COMMAND tick {c.tick} t {c.t:.3f} s q {_deg(c.q)} deg q̇ {_deg(c.qd)} deg/s{flags}"
    if kind == wire.MessageType.TELEMETRY:
        tel = wire.decode_telemetry(payload)
        if isinstance(tel, wire.Rejection):
            return f"rejected: {tel.reason}"
        return (
            f"TELEMETRY tick {tel.tick} {tel.sas_status} lp {tel.lp_status}/{tel.lp_case}"
            f" Φ̂ {_deg(tel.phi_hat)} Φ {_deg(tel.phi)} deg ṡ {tel.rate:.3f}"
        )
    return f"rejected: message type {kind}"


def describe_sample(key: str, payload: bytes) -> list[str]:
    """The lines of one sample of ``key``: a bundle gives one per payload it holds."""
    if key.endswith("_bundle") or key.endswith("/bundle"):
        parts, rejected = wire.split_bundle(payload)
        lines = [describe(p) for kind in sorted(parts) for p in parts[kind]]
        return lines + [f"rejected: {reason}" for reason in rejected]
    return [describe(payload)]


def check_key(key: str) -> str:
    """``key`` below the prefix, if it is one :data:`ECHO_KEYS` names (else :class:`BusError`)."""
    if key not in ECHO_KEYS:
        known = ", ".join(ECHO_KEYS)
        raise BusError(f"echo {key!r}: not a key of the contract (one of: {known})")
    return key


ECHO_NOTICE = 3.0  # [s] of silence after which echo says it is still waiting


def echo(
    session,
    prefix: str,
    key: str,
    out: Callable[[str], None],
    count: int,
    stop,
    notice: Callable[[str], None] | None = None,
) -> int:
    """Print each sample of ``<prefix>/<key>`` until ``count`` lines (0: until ``stop``).

    ``notice`` is told once, after :data:`ECHO_NOTICE` s without a sample, that nothing came
    yet (a key nobody publishes now, e.g. robot/state before a motion starts).
    """
    import zenoh

    printed = [0]
    full = f"{prefix}/{key}"

    def on_sample(sample: zenoh.Sample) -> None:
        if key == "alive/*":
            alive = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
            lines = [f"{sample.key_expr} {alive}"]
        else:
            lines = describe_sample(str(sample.key_expr), sample.payload.to_bytes())
        for line in lines:
            if count and printed[0] >= count:
                stop.set()
                return
            out(line)
            printed[0] += 1
        if count and printed[0] >= count:
            stop.set()

    if key == "alive/*":
        sub = session.liveliness().declare_subscriber(full, on_sample, history=True)
    else:
        sub = session.declare_subscriber(full, on_sample)
    started, told = time.monotonic(), notice is None
    try:
        while not stop.wait(0.1):
            if not told and not printed[0] and time.monotonic() - started > ECHO_NOTICE:
                notice(f"echo: nothing on {full} yet; waiting (Ctrl-C ends)")
                told = True
    finally:
        sub.undeclare()
    return printed[0]


def topics(session, prefix: str, seconds: float) -> list[tuple[str, int, float, int]]:
    """(key, samples, rate [Hz], bytes) of every key with traffic during ``seconds``."""
    counts: Counter[str] = Counter()
    sizes: Counter[str] = Counter()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        counts[key] += 1
        sizes[key] += len(sample.payload.to_bytes())

    sub = session.declare_subscriber(f"{prefix}/**", on_sample)
    time.sleep(seconds)
    sub.undeclare()
    return [(k, counts[k], counts[k] / seconds, sizes[k]) for k in sorted(counts)]


def switch(session, prefix: str, value: str | None, timeout: float = 5.0) -> dict:
    """Ask the launcher to switch the SAS (``on``/``off``) or (None) say whether it is on."""
    from sas_stack.run.access import SWITCH_KEY

    payload = b"" if value is None else value.encode()
    for reply in session.get(f"{prefix}/{SWITCH_KEY}", payload=payload, timeout=timeout):
        if reply.ok is not None:
            answer = wire.decode_json(reply.ok.payload.to_bytes())
            if isinstance(answer, wire.Rejection):
                raise BusError(f"the launcher's answer: {answer.reason}")
            return answer
    raise BusError(f"no answer on {prefix}/{SWITCH_KEY}: is the run still going?")
