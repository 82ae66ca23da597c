"""``sas-stack replay|plot|echo|topics|sas|export|view|check-planner``: tools around a run."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from sas_stack.cli.common import (
    EXIT_OK,
    EXIT_STACK_FAILURE,
    EXIT_VIOLATION,
    UsageError,
    checked_max_deviation,
    link_arguments,
    link_options,
    time_scaling_argument,
    writable,
)
from sas_stack.tools.view import ViewError, serve_recording, viewer

log = logging.getLogger("sas_stack")


def add_replay(sub) -> None:
    """``sas-stack replay``."""
    replay = sub.add_parser("replay", help="rebuild the Rerun recording of a run offline")
    replay.add_argument("path", type=Path, help="run folder (runs/<time>/) or trace CSV")
    replay.add_argument("--out", type=Path, help="recording to write (default: replay.rrd beside)")
    replay.set_defaults(handler=_run_replay)


def add_plot(sub) -> None:
    """``sas-stack plot``."""
    plot = sub.add_parser("plot", help="figures of a trace in the paper's style (PNG, SVG, PDF)")
    plot.add_argument("trace", type=Path, help="trace CSV")
    plot.add_argument("--out", type=Path, required=True, metavar="DIR", help="their folder")
    plot.add_argument("--bounds", help="bound set (default: the run's, else paper)")
    plot.add_argument(
        "--format",
        dest="fmt",
        choices=["png", "svg", "pdf"],
        default="png",
        help="png (200 dpi, default), svg or pdf",
    )
    plot.set_defaults(handler=_run_plot)


def add_bus(sub) -> None:
    """``echo``, ``topics`` and ``sas``: a running run's bus, with its observer identity."""
    from sas_stack.tools.bus import ECHO_KEYS

    def run_option(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--run",
            type=Path,
            metavar="RUN_DIR",
            help="the run folder (default: the newest under --runs-dir)",
        )
        p.add_argument("--runs-dir", type=Path, default=Path("runs"))
        p.add_argument("--prefix", default="sas", help="the run's key prefix (default sas)")

    echo = sub.add_parser("echo", help="print each sample of a key of a running run, decoded")
    echo.add_argument("key", help="below the prefix: " + ", ".join(ECHO_KEYS))
    echo.add_argument("--count", type=int, default=0, help="stop after N lines (0: Ctrl-C)")
    run_option(echo)
    echo.set_defaults(handler=_run_bus)
    topics = sub.add_parser("topics", help="the keys of a running run, with their rates")
    topics.add_argument("--seconds", type=float, default=2.0, help="listen this long [s]")
    run_option(topics)
    topics.set_defaults(handler=_run_bus)
    switch = sub.add_parser("sas", help="switch the SAS of a running run on or off (or read it)")
    switch.add_argument("state", nargs="?", choices=["on", "off"], help="nothing: read it")
    run_option(switch)
    switch.set_defaults(handler=_run_bus)


def add_export(sub) -> None:
    """``sas-stack export``."""
    export = sub.add_parser("export", help="a run as MCAP with ROS 2 message types (Foxglove)")
    export.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    export.add_argument("--mcap", type=Path, required=True, metavar="FILE", help="the output")
    export.set_defaults(handler=_run_export)


def add_view(sub) -> None:
    """``sas-stack view``."""
    view = sub.add_parser("view", help="open a finished run's recording (native or --web)")
    view.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    view.add_argument("--web", action="store_true", help="serve it to a browser (headless)")
    view.add_argument("--web-host", default="127.0.0.1", help="--web: address to bind")
    view.add_argument("--web-port", type=int, help="--web: HTTP port (default: a free one)")
    view.add_argument(
        "--grpc-port", type=int, help="--web: port of the relay feeding the page (default: free)"
    )
    view.set_defaults(handler=_run_view)


def add_check_planner(sub) -> None:
    """``sas-stack check-planner``."""
    check_planner = sub.add_parser(
        "check-planner",
        help="run the stack against your planner and check it keeps the wire contract",
    )
    check_planner.add_argument(
        "scenario",
        nargs="?",
        default="paper-test1",
        help="scenario giving bounds, dt and the start seed (default paper-test1)",
    )
    check_planner.add_argument(
        "--command",
        dest="planner_command",
        metavar="CMD",
        help="start the planner with this command line ({config} becomes its Zenoh config"
        " file); without it, start it yourself with the config printed",
    )
    check_planner.add_argument(
        "--mode", choices=["lockstep", "realtime"], default="lockstep", help="robot timing"
    )
    check_planner.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help="endpoint of the embedded router (default tcp/127.0.0.1:7447; tls/ with --keys)",
    )
    check_planner.add_argument(
        "--keys",
        type=Path,
        metavar="DIR",
        help="mutual TLS with the certificates of `sas-stack keys DIR` (the planner then uses"
        " DIR/planner.json5 or the run's planner config)",
    )
    check_planner.add_argument("--runs-dir", type=Path, default=Path("runs"))
    check_planner.add_argument("--no-monitor", action="store_true", help="without sas-monitor")
    time_scaling_argument(check_planner)
    link_arguments(check_planner)
    check_planner.set_defaults(handler=_run_check_planner)


def _run_bus(args: argparse.Namespace) -> int:
    from sas_base.node import StopFlag
    from sas_stack.tools import bus

    try:
        if args.command == "echo":
            bus.check_key(args.key)
            if args.count < 0:
                raise UsageError(f"--count: must be >= 0, got {args.count}")
        if args.command == "topics" and not 0 < args.seconds <= 3600:
            raise UsageError(f"--seconds: must be in (0, 3600], got {args.seconds}")
        session = bus.open_observer(bus.observer_config(args.run, args.runs_dir))
    except bus.BusError as exc:
        raise UsageError(str(exc)) from None
    try:
        if args.command == "echo":
            stop = StopFlag()
            bus.echo(
                session,
                args.prefix,
                args.key,
                lambda line: print(line, flush=True),
                args.count,
                stop,
                notice=lambda line: print(line, file=sys.stderr, flush=True),
            )
            return EXIT_OK
        if args.command == "topics":
            rows = bus.topics(session, args.prefix, args.seconds)
            if not rows:
                print(f"no traffic under {args.prefix}/ in {args.seconds:g} s (is the run going?)")
                return EXIT_OK
            print(f"{'key':40s} {'samples':>8s} {'rate [Hz]':>10s} {'bytes':>10s}")
            for key, count, rate, size in rows:
                print(f"{key:40s} {count:8d} {rate:10.1f} {size:10d}")
            return EXIT_OK
        try:
            answer = bus.switch(session, args.prefix, args.state)
        except bus.BusError as exc:
            raise UsageError(str(exc)) from None
        if not answer.get("ok"):
            raise UsageError(f"sas {args.state or ''}: {answer.get('error')}".replace("  ", " "))
        print(f"SAS {'on' if answer.get('enabled') else 'off'}")
        return EXIT_OK
    finally:
        session.close()


def _run_check_planner(args: argparse.Namespace) -> int:
    import shlex

    from sas_base.node import NodeError
    from sas_stack.run.launcher import run_stack
    from sas_stack.run.options import StackOptions
    from sas_stack.run.scheduling import pin_launcher
    from sas_stack.tools.conformance import format_report, judge, record_of

    command = None
    if args.planner_command is not None:
        try:
            command = shlex.split(args.planner_command)
        except ValueError as exc:
            raise UsageError(f"--command: {exc}") from None
        if not command:
            raise UsageError("--command: empty")
    options = StackOptions(
        scenario=args.scenario,
        timing=args.mode,
        planner="none",
        planner_command=command,
        time_scaling=args.time_scaling,
        max_deviation=checked_max_deviation(args),
        capture_bus=True,  # the references as the planner sent them: order, duplicates, time
        listen=[args.listen or f"{'tls' if args.keys else 'tcp'}/127.0.0.1:7447"],
        runs_dir=args.runs_dir,
        monitor=not args.no_monitor,
        keys_dir=args.keys,
        **link_options(args),
    )
    try:
        pin_launcher(options)
        result = run_stack(options)
    except NodeError as exc:
        raise UsageError(str(exc)) from None
    if result.capture is None:
        return result.exit_code
    summary = result.summary
    dt = float((summary.get("controller") or {}).get("dt") or 0.0) or 1.0 / 500
    judgement = judge(record_of(result.capture, dt, summary.get("sas_service") or {}))
    print("planner conformance (docs/wire.md):")
    print(format_report(judgement))
    held = bool((summary.get("verdict") or {}).get("held"))
    if judgement.cause is not None:
        print(f"BROKEN: {judgement.cause.rule}")
        return EXIT_VIOLATION
    if not held or summary.get("failure"):
        print(
            "every rule kept, but the run was NOT HELD: not the planner's doing (the stack's,"
            " or the path's); see the verdict above"
        )
        return EXIT_STACK_FAILURE
    print("every rule kept")
    return EXIT_OK


def _run_export(args: argparse.Namespace) -> int:
    from sas_stack.tools.export import ExportError, export_mcap

    writable(args.mcap, "--mcap")
    try:
        counts = export_mcap(args.run_dir, args.mcap)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    topics = ", ".join(f"{topic} {n}" for topic, n in counts.items())
    print(f"wrote {args.mcap}: {topics}")
    return EXIT_OK


def _run_view(args: argparse.Namespace) -> int:
    """Open a finished run's recording: the native viewer, or (``--web``) a served page."""
    rrd = args.run_dir / "recording.rrd"
    if not rrd.is_file():
        raise UsageError(f"view {args.run_dir}: no recording.rrd there (a run folder?)")
    try:
        if args.web:
            return serve_recording(rrd, args.web_host, args.web_port, args.grpc_port)
        return viewer([str(rrd)])
    except ViewError as exc:
        raise UsageError(str(exc)) from None


def _run_replay(args: argparse.Namespace) -> int:
    from monitor.recording.replay import ReplayError, replay

    out = args.out or (args.path if args.path.is_dir() else args.path.parent) / "replay.rrd"
    writable(out, "--out")
    try:
        ticks = replay(args.path, out)
    except ReplayError as exc:
        raise UsageError(str(exc)) from None
    print(f"recording of {ticks} ticks: {out}  (open it with: rerun {out})")
    return EXIT_OK


def _run_plot(args: argparse.Namespace) -> int:
    from monitor.recording.plot import plot_trace
    from monitor.recording.replay import ReplayError, load_run
    from sas_base.config import load_bounds

    try:
        columns, summary = load_run(args.trace)
    except ReplayError as exc:
        raise UsageError(str(exc)) from None
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: not a folder")
    bounds = load_bounds(args.bounds or summary.get("bounds", "paper"))
    title = f"(SAS {summary['sas']})" if "sas" in summary else ""
    stop = summary.get("controller_stop") or None  # marked where it happened
    for path in plot_trace(columns, bounds, args.out, title, stop, args.fmt):
        print(path)
    return EXIT_OK
