"""``sas-monitor``: live Rerun view of the stack and violation alarms.

It only listens: the four 500 Hz streams (states, commands, telemetry, references) go into
Zenoh ring channels (bounded, the oldest dropped, no Python in Zenoh's threads) that a worker
drains every 0.1 s; it decodes them, updates the alarms and logs to Rerun in batches (every
tick is recorded). States, commands and telemetry come in the nodes' bundles
(``robot/state_bundle``, ``sas/bundle``: the same payloads, about 25 ticks a sample), so the
monitor costs the control path's nodes and the router no per-tick sample. If it falls
behind, a channel drops its oldest samples and the monitor says so: visualization is
dropped, never control. It never publishes to the robot; its alarms are re-published on
``<prefix>/monitor/alarm`` (JSON) for other consumers.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from monitor.live.monitor import NAME, MonitorNode
from monitor.live.viewer import open_recording
from monitor.recording.alarms import AlarmTracker
from monitor.recording.recorder import MonitorRecorder
from monitor.recording.robot_visual import RobotVisual
from sas_base import node
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel

log = logging.getLogger("monitor")


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-monitor``."""
    p = node.parser("sas-monitor", "Rerun monitor of the SAS stack (listens only)")
    node.add_zenoh_arguments(p)
    p.add_argument("--out", type=Path, default=None, help="save the recording there (.rrd)")
    p.add_argument("--view", action="store_true", help="spawn the native Rerun viewer")
    p.add_argument("--serve-web", action="store_true", help="serve the web viewer (loopback)")
    p.add_argument("--web-host", default="127.0.0.1", help="--serve-web: the address to bind")
    p.add_argument("--web-port", type=int, help="--serve-web: HTTP port (default: a free one)")
    p.add_argument("--grpc-port", type=int, help="--serve-web: the relay's port (default: free)")
    p.add_argument("--bounds", default="paper", help="bound set of config/bounds.toml")
    p.add_argument("--rate", type=float, default=500.0, help="tick rate [Hz] (default 500)")
    p.add_argument("--warn", type=float, default=0.9, help="warn at this fraction of a bound")
    args = p.parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    if args.out is None and not args.view and not args.serve_web:
        args.out = Path(f"recording-{time.strftime('%Y%m%dT%H%M%S')}.rrd")
    if args.out is not None and not args.out.parent.resolve().is_dir():
        raise node.NodeError(f"--out {args.out}: folder {args.out.parent} does not exist")
    if not 0.0 < args.warn < 1.0:
        raise node.NodeError(f"--warn: must be in (0, 1), got {args.warn}")
    node.check_rate(args.rate)
    bounds, keys = node.bounds_and_keys(args.bounds, args.prefix)
    config = node.zenoh_config(args)
    model = RobotModel(urdf_path())
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    node.pin_cpus(node.parse_cpus(args.cpus))
    # first: a bad endpoint fails before any viewer starts
    session = node.open_session(config, io_priority=args.io_priority)
    watch = node.supervise(args, session, keys.alive(node.LAUNCHER), lambda _reason: stop.set())
    for option, port in (("--web-port", args.web_port), ("--grpc-port", args.grpc_port)):
        if port is not None and not 1 <= port <= 65535:
            raise node.NodeError(f"{option}: must be in [1, 65535], got {port}")
    rec = open_recording(
        args.out, args.view, args.serve_web, args.web_host, args.web_port, args.grpc_port
    )
    recorder = MonitorRecorder(
        rec, RobotVisual(model), bounds, 1.0 / args.rate, hold_telemetry=True
    )
    tracker = AlarmTracker(bounds, model.lower, model.upper, args.warn)
    monitor = MonitorNode(session, keys, recorder, tracker, 1.0 / args.rate, sys.stdout.isatty())
    log.info("monitor up: recording to %s", args.out or "viewer")
    try:
        monitor.run(stop)
    finally:
        if watch is not None:
            watch.close()
        monitor.close()
        node.close_session(session)
        print(f"\n{tracker.table()}", flush=True)  # first: a viewer gone must not hide it
        try:
            recorder.finish()
        except RuntimeError as exc:  # a viewer that went away: the file sink is written
            log.warning("the viewer did not take the end of the recording: %s", str(exc)[:200])
        log.info(
            "payloads: %d rejected, %d dropped while behind (visualization only)",
            monitor.rejected,
            monitor.dropped_total,
        )
        if args.out is not None:
            print(f"recording: {args.out}  (open it with: rerun {args.out})", flush=True)
        log.info("monitor stopped")
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
