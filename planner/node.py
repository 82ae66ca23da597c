"""``sas-planner``: streams Cartesian references ahead of the robot over Zenoh.

References are published a window ahead of the robot's current tick (default 2 s), so the
planner is never in the 2 ms critical path. It starts once the SAS service is alive (its
liveliness token), so no reference is published before anyone listens. With a window of
:data:`EAGER_WINDOW` ticks or more it follows the robot's tick by asking ``robot/info`` when
it wakes (every 50 ms at most), not by receiving the 500 Hz state stream, which cost it (and
the router forwarding it) about 4 % of a core for one sample in 25 used; a shorter window
subscribes to the states and wakes on each.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import zenoh

from planner.config import DEFAULT_WINDOW, default_window_ticks, planner_spec
from planner.csv_replay import CsvReplay, ReplayError
from planner.planner import CartesianPlanner
from sas_base import node, wire
from sas_base.config import ConfigError, read_scenario, scenario_dt

log = logging.getLogger("planner")
NAME = "planner"
EAGER_WINDOW = 50  # [ticks]: below it, every state wakes the planner at once
TICK_QUERY_TIMEOUT = 0.5  # [s] for the robot's answer to ``robot/info``


class PlannerNode:
    """Publishes ``source.reference(k)`` for k up to the robot's tick + ``window``."""

    def __init__(
        self, session: zenoh.Session, keys: wire.Keys, source, window: int, dt: float
    ) -> None:
        self.session, self.keys, self.source, self.window = session, keys, source, window
        self.dt = dt  # [s]
        self._values = getattr(source, "values", None)  # a planner's floats (a CSV has none)
        self.next_tick = 0
        self.robot_tick = 0
        self.consumer_alive = threading.Event()
        self._wake = threading.Event()
        self.pub = session.declare_publisher(
            keys.reference,
            priority=zenoh.Priority.DATA_HIGH,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        # a short window needs each state at once (a callback that wakes the loop); a long
        # one only the robot's tick now and then (asked of robot/info when it wakes)
        self.eager = window < EAGER_WINDOW
        self.state_sub = (
            session.declare_subscriber(keys.state, self._on_state) if self.eager else None
        )
        self.alive_sub = session.liveliness().declare_subscriber(
            keys.alive("sas_service"), self._on_alive, history=True
        )
        self.token = session.liveliness().declare_token(keys.alive(NAME))

    def _on_state(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        if len(payload) >= wire.HEADER.size:
            self.robot_tick = wire.HEADER.unpack_from(payload)[3]
            if self.robot_tick + self.window >= self.next_tick:
                self._wake.set()

    def _ask_tick(self) -> None:
        """The robot's current tick, from its ``robot/info`` answer (kept if none comes)."""
        try:
            replies = self.session.get(self.keys.robot_info, timeout=TICK_QUERY_TIMEOUT)
            for reply in replies:
                if reply.ok is None:
                    continue
                info = wire.decode_json(reply.ok.payload.to_bytes())
                tick = None if isinstance(info, wire.Rejection) else info.get("tick")
                if isinstance(tick, int) and not isinstance(tick, bool) and tick >= 0:
                    self.robot_tick = max(self.robot_tick, tick)
        except zenoh.ZError as exc:
            log.warning("could not ask %s for the robot's tick: %s", self.keys.robot_info, exc)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.consumer_alive.set()
            self._wake.set()

    def run(self, stop: node.StopFlag) -> None:
        """Publish until every reference is out, then idle until stopped."""
        # wake a few times per window, never more often than every 0.5 ms nor less than every
        # 50 ms: each wake-up puts a burst (25 references at 500 Hz) that Zenoh packs together
        period = min(0.05, max(5e-4, self.window * self.dt / 4))
        while not stop.is_set():
            self._wake.wait(period)
            self._wake.clear()
            if not self.consumer_alive.is_set():
                continue
            if not self.eager and self.next_tick < self.source.n_ticks:  # none once all are out
                self._ask_tick()
            horizon = min(self.robot_tick + self.window, self.source.n_ticks - 1)
            while self.next_tick <= horizon and not stop.is_set():
                tick = self.next_tick
                last = tick == self.source.n_ticks - 1
                self.pub.put(self._encode(tick, last))
                self.next_tick += 1
                if last:
                    log.info("all %d references published", self.source.n_ticks)

    def _encode(self, tick: int, last: bool) -> bytes:
        """The payload of reference ``tick``: from plain floats when the source samples them."""
        if self._values is None:
            return wire.encode_reference(self.source.reference(tick), last=last)
        t, floats = self._values(tick)
        return wire.encode_reference_values(tick, t, floats, last=last)

    def close(self) -> None:
        """Undeclare everything."""
        subs = [self.state_sub] if self.state_sub is not None else []
        node.undeclare_all([self.token, self.alive_sub, *subs, self.pub])


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-planner``."""
    p = node.parser("sas-planner", "Cartesian reference planner")
    node.add_zenoh_arguments(p)
    p.add_argument("--scenario", default="paper-test1", help="scenario to plan (line/polyline)")
    p.add_argument("--csv", type=Path, help="replay the references of this CSV file instead")
    p.add_argument(
        "--window",
        type=float,
        default=None,
        help=f"look-ahead [s] (default {DEFAULT_WINDOW}, and at least"
        f" {default_window_ticks(1.0)} ticks: twice the SAS service's default lead)",
    )
    p.add_argument(
        "--window-ticks",
        type=int,
        help="look-ahead in ticks instead of seconds (1 ... any: a larger one sends it all)",
    )
    args = p.parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    try:
        scenario = read_scenario(args.scenario)
        keys = wire.Keys(args.prefix)
        dt = scenario_dt(scenario)
        spec = planner_spec(scenario, dt)
        source = CsvReplay(args.csv, dt) if args.csv else CartesianPlanner(spec)
    except (ConfigError, ReplayError, ValueError) as exc:
        raise node.NodeError(str(exc)) from None
    if args.window is not None and not 0.01 <= args.window <= 60:
        raise node.NodeError(f"--window: must be in [0.01, 60] s, got {args.window}")
    if args.window_ticks is not None and args.window_ticks < 1:
        raise node.NodeError(f"--window-ticks: must be >= 1, got {args.window_ticks}")
    if args.window_ticks is not None:
        window = args.window_ticks
    elif args.window is not None:
        window = max(1, round(args.window / dt))
    else:
        window = default_window_ticks(dt)
    if window > wire.MAX_REFERENCES_AHEAD:  # the SAS would drop what lies beyond
        log.warning(
            "window of %d ticks: %d at most ahead of the robot (docs/wire.md), sent so",
            window,
            wire.MAX_REFERENCES_AHEAD,
        )
        window = wire.MAX_REFERENCES_AHEAD
    config = node.zenoh_config(args)
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    node.pin_cpus(node.parse_cpus(args.cpus))
    session = node.open_session(config, io_priority=args.io_priority)
    watch = node.supervise(args, session, keys.alive(node.LAUNCHER), lambda _reason: stop.set())
    planner = PlannerNode(session, keys, source, window, dt)
    log.info(
        "planner up: %d references (%s)", source.n_ticks, args.csv or f"scenario {scenario.name}"
    )
    try:
        planner.run(stop)
    finally:
        if watch is not None:
            watch.close()
        planner.close()
        node.close_session(session)
        log.info("planner stopped")
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
