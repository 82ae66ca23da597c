"""``sas-planner``: streams Cartesian references ahead of the robot over Zenoh.

References are published a window ahead of the robot's current tick (default 0.5 s), so the
planner is never in the 2 ms critical path. It starts once the SAS service is alive (its
liveliness token), so no reference is published before anyone listens.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import zenoh

from planner.config import planner_spec
from planner.csv_replay import CsvReplay, ReplayError
from planner.planner import CartesianPlanner
from sas_base import node, wire
from sas_base.config import ConfigError, read_scenario, scenario_dt

log = logging.getLogger("planner")
NAME = "planner"
REFILL = 10  # references per batch: a steady stream with few wake-ups, no bursts


class PlannerNode:
    """Publishes ``source.reference(k)`` for k up to the robot's tick + ``window``."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys, source, window: int) -> None:
        self.session, self.keys, self.source, self.window = session, keys, source, window
        self.next_tick = 0
        self.robot_tick = 0
        self.consumer_alive = threading.Event()
        self._wake = threading.Event()
        self.pub = session.declare_publisher(
            keys.reference,
            priority=zenoh.Priority.DATA_HIGH,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self.state_sub = session.declare_subscriber(keys.state, self._on_state)
        self.alive_sub = session.liveliness().declare_subscriber(
            keys.alive("sas_service"), self._on_alive, history=True
        )
        self.token = session.liveliness().declare_token(keys.alive(NAME))

    def _on_state(self, sample: zenoh.Sample) -> None:
        state = wire.decode_state(sample.payload.to_bytes())
        if not isinstance(state, wire.Rejection):
            self.robot_tick = state.tick
            if state.tick + self.window >= self.next_tick + REFILL:  # small, regular batches
                self._wake.set()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.consumer_alive.set()
            self._wake.set()

    def run(self, stop: node.StopFlag) -> None:
        """Publish until every reference is out, then idle until stopped."""
        while not stop.is_set():
            self._wake.wait(0.05)
            self._wake.clear()
            if not self.consumer_alive.is_set():
                continue
            horizon = min(self.robot_tick + self.window, self.source.n_ticks - 1)
            while self.next_tick <= horizon and not stop.is_set():
                tick = self.next_tick
                last = tick == self.source.n_ticks - 1
                self.pub.put(wire.encode_reference(self.source.reference(tick), last=last))
                self.next_tick += 1
                if last:
                    log.info("all %d references published", self.source.n_ticks)

    def close(self) -> None:
        """Undeclare everything."""
        node.undeclare_all([self.token, self.alive_sub, self.state_sub, self.pub])


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-planner``."""
    p = node.parser("sas-planner", "Cartesian reference planner")
    node.add_zenoh_arguments(p)
    p.add_argument("--scenario", default="paper-test1", help="scenario to plan (line/polyline)")
    p.add_argument("--csv", type=Path, help="replay the references of this CSV file instead")
    p.add_argument("--window", type=float, default=0.5, help="look-ahead [s] (default 0.5)")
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
    if not 0.01 <= args.window <= 60:
        raise node.NodeError(f"--window: must be in [0.01, 60] s, got {args.window}")
    config = node.zenoh_config(args)
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    session = node.open_session(config)
    watch = node.supervise(args, session, keys.alive(node.LAUNCHER), lambda _reason: stop.set())
    planner = PlannerNode(session, keys, source, max(1, round(args.window / dt)))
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
