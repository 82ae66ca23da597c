"""``sas-service``: the SAS between the planner and the robot, over Zenoh.

For each robot state (tick k, status READY or RUNNING) it takes the planner's reference of
tick k (streamed ahead), runs one :class:`~sas_service.sas.SasCycle` step and publishes the
joint command (express, real-time priority, drop) and the telemetry (bulk). The SAS is
switched on or off at run time with a query on ``<prefix>/sas/enabled`` (payload ``on`` or
``off``; no payload reads it); ``<prefix>/sas/report`` answers with statistics.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

import zenoh

from sas_service.kinematics import RobotModel
from sas_service.sas import SasCycle, SasState
from sas_stack import node, wire
from sas_stack.config import ConfigError, load_scenario, urdf_path
from sas_stack.messages import CartesianReference
from sas_stack.trace import telemetry_of
from sas_stack.wire import RobotStatus

log = logging.getLogger("sas_service")
NAME = "sas_service"


class SasServiceNode:
    """Zenoh shell of the SAS core."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys, cycle: SasCycle,
                 reference_timeout: float) -> None:
        self.session, self.keys, self.cycle = session, keys, cycle
        self.reference_timeout = reference_timeout
        self.references: dict[int, tuple[CartesianReference, bool]] = {}
        self.states: queue.Queue[wire.RobotState] = queue.Queue()
        self.rejected = 0
        self.cycles = 0
        self.late_references = 0
        self.sas_state: SasState | None = None
        self.last_tick = -1
        self._lock = threading.Condition()
        control = dict(express=True, priority=zenoh.Priority.REAL_TIME,
                       congestion_control=zenoh.CongestionControl.DROP)
        self.command_pub = session.declare_publisher(keys.command, **control)
        self.telemetry_pub = session.declare_publisher(
            keys.telemetry, priority=zenoh.Priority.DATA,
            congestion_control=zenoh.CongestionControl.DROP)
        self.alarm_pub = session.declare_publisher(keys.alarm(NAME))
        self.subs = [
            session.declare_subscriber(keys.reference, self._on_reference),
            session.declare_subscriber(keys.state, self._on_state),
        ]
        self.queryables = [
            session.declare_queryable(keys.sas_enabled, self._on_enabled),
            session.declare_queryable(f"{keys.prefix}/sas/report", self._on_report),
        ]
        self.token = session.liveliness().declare_token(keys.alive(NAME))

    def alarm(self, kind: str, message: str, tick: int = -1) -> None:
        """Publish an alarm (JSON) and log it."""
        log.warning("ALARM %s: %s", kind, message)
        self.alarm_pub.put(wire.encode_json(
            {"node": NAME, "kind": kind, "tick": tick, "message": message}))

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.alarm("rejected_payload", reason)

    def _on_reference(self, sample: zenoh.Sample) -> None:
        decoded = wire.decode_reference(sample.payload.to_bytes())
        if isinstance(decoded, wire.Rejection):
            self._reject(decoded.reason)
            return
        with self._lock:
            self.references[decoded.reference.tick] = (decoded.reference, decoded.last)
            self._lock.notify_all()

    def _on_state(self, sample: zenoh.Sample) -> None:
        decoded = wire.decode_state(sample.payload.to_bytes())
        if isinstance(decoded, wire.Rejection):
            self._reject(decoded.reason)
            return
        self.states.put(decoded)

    def _on_enabled(self, query: zenoh.Query) -> None:
        request = query.payload.to_bytes().decode(errors="replace").strip() if query.payload else ""
        if request in ("on", "off"):
            self.cycle.enabled = request == "on"
            log.info("SAS switched %s", request)
        elif request:
            query.reply(query.key_expr, wire.encode_json(
                {"ok": False, "error": f"expected 'on' or 'off', got {request!r}"}))
            return
        query.reply(query.key_expr, wire.encode_json({"ok": True, "enabled": self.cycle.enabled}))

    def _on_report(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, wire.encode_json({
            "ok": True, "enabled": self.cycle.enabled, "cycles": self.cycles,
            "rejected_payloads": self.rejected, "late_references": self.late_references,
        }))

    def _reference(self, tick: int) -> tuple[CartesianReference, bool] | None:
        with self._lock:
            self._lock.wait_for(lambda: tick in self.references, self.reference_timeout)
            entry = self.references.pop(tick, None)
            for old in [k for k in self.references if k < tick]:
                del self.references[old]
        return entry

    def run(self, stop: node.StopFlag) -> None:
        """Serve states until stopped."""
        while not stop.is_set():
            try:
                state = self.states.get(timeout=0.05)
            except queue.Empty:
                continue
            if state.status not in (RobotStatus.READY, RobotStatus.RUNNING):
                continue
            if state.tick == 0 and state.status is RobotStatus.READY:
                self.sas_state = SasState.initial(state.q_command)  # a new motion
                self.last_tick = -1
            if self.sas_state is None or state.tick <= self.last_tick:
                continue
            entry = self._reference(state.tick)
            if entry is None:
                self.late_references += 1
                self.alarm("no_reference", f"no reference for tick {state.tick}", state.tick)
                continue
            ref, last = entry
            start = time.perf_counter_ns()
            out, self.sas_state = self.cycle.step(self.sas_state, ref)
            self.command_pub.put(wire.encode_command(out.command, last=last, alarm=out.alarm))
            elapsed = time.perf_counter_ns() - start
            self.telemetry_pub.put(wire.encode_telemetry(telemetry_of(out, elapsed)))
            self.last_tick = state.tick
            self.cycles += 1
            if out.alarm:
                self.alarm(out.status.value, f"SAS status {out.status.value}", state.tick)

    def close(self) -> None:
        """Undeclare everything."""
        for entity in [self.token, *self.queryables, *self.subs, self.command_pub,
                       self.telemetry_pub, self.alarm_pub]:
            entity.undeclare()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-service``."""
    p = node.parser("sas-service", "Singularity Avoidance System service")
    node.add_zenoh_arguments(p)
    p.add_argument("--scenario", default="paper-test1",
                   help="scenario whose SAS parameters and bounds to use")
    p.add_argument("--bounds", help="bound set of config/bounds.toml (overrides the scenario)")
    p.add_argument("--sas", default="on", help="on or off at start")
    p.add_argument("--reference-timeout", type=float, default=10.0,
                   help="how long to wait for the reference of a tick [s]")
    args = p.parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    if args.sas not in ("on", "off"):
        raise node.NodeError(f"--sas: got {args.sas!r}, allowed: ['on', 'off']")
    if not args.reference_timeout > 0:
        raise node.NodeError(f"--reference-timeout: must be > 0, got {args.reference_timeout}")
    try:
        scenario = load_scenario(args.scenario, bounds_name=args.bounds)
        keys = wire.Keys(args.prefix)
    except (ConfigError, ValueError) as exc:
        raise node.NodeError(str(exc)) from None
    config = node.zenoh_config(args)
    cycle = SasCycle(RobotModel(urdf_path()), scenario.params, enabled=args.sas == "on")
    stop = node.StopFlag()
    session = node.open_session(config)
    service = SasServiceNode(session, keys, cycle, args.reference_timeout)
    log.info("sas_service up: SAS %s, bounds %s", args.sas, scenario.bounds_name)
    try:
        service.run(stop)
    finally:
        service.close()
        session.close()
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
