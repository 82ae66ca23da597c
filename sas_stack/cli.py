"""``sas-stack``: command-line entry point.

Exit codes: 0 success (every joint bound held), 3 a bound was broken or the run could not
complete, 2 bad input (one line on stderr saying what and where).
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import NoReturn

from sas_base.wire import DEFAULT_LEAD
from sas_service.core.errors import SasError
from sas_service.core.modes import COMPARISON_MODES, SAS_MODES, enabled

EXIT_OK, EXIT_BAD_INPUT, EXIT_VIOLATION, EXIT_STACK_FAILURE = 0, 2, 3, 4
log = logging.getLogger("sas_stack")


class UsageError(Exception):
    """Bad command-line input."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


def _time_scaling_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--time-scaling",
        choices=["on", "off"],
        help="the hybrid: the SAS may also slow the path down where no deviation within the"
        " budget holds it (default: [time_scaling] enabled of config/sas.toml, off)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sas-stack", description="Singularity Avoidance System stack")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="run a scenario in-process, tick by tick")
    sim.add_argument("scenario", help="built-in scenario name or path of a TOML file")
    sim.add_argument(
        "--sas",
        choices=list(SAS_MODES),
        default="on",
        help="on: the project's SAS (default); paper: the paper's, as written; off: plain IK",
    )
    sim.add_argument("--bounds", help="bound set of config/bounds.toml (overrides the scenario)")
    _time_scaling_argument(sim)
    sim.add_argument("--trace", type=Path, metavar="FILE.csv", help="write the per-tick trace")
    sim.add_argument("--summary", type=Path, metavar="FILE.json", help="write the summary")
    sim.add_argument(
        "--no-stop",
        action="store_true",
        help="keep computing past the first command the controller would reject (for"
        " comparisons; the verdict is the same)",
    )

    check = sub.add_parser(
        "check", help="pre-flight a scenario (path, IK branch, ranges), then a dry run"
    )
    check.add_argument("scenario", help="built-in scenario name or path of a TOML file")
    check.add_argument(
        "--sas",
        choices=list(SAS_MODES),
        default="on",
        help="on: the project's SAS (default); paper: the paper's, as written; off: plain IK",
    )
    check.add_argument("--bounds", help="bound set of config/bounds.toml (overrides the scenario)")
    _time_scaling_argument(check)

    run = sub.add_parser("run", help="run a scenario through the distributed stack")
    run.add_argument("scenario", help="built-in scenario name or path of a TOML file")
    run.add_argument(
        "--sas",
        choices=list(SAS_MODES),
        default="on",
        help="on: the project's SAS (default); paper: the paper's, as written; off: plain IK",
    )
    run.add_argument(
        "--mode",
        choices=["lockstep", "realtime"],
        default="lockstep",
        help="timing of the robot emulator's link (default lockstep)",
    )
    run.add_argument(
        "--planner",
        default="line",
        help="line (scenario path), csv:FILE (replay), external (the example in"
        " planner/examples/) or none (start your own)",
    )
    run.add_argument("--bounds", help="bound set of config/bounds.toml (overrides the scenario)")
    _time_scaling_argument(run)
    run.add_argument("--trace", type=Path, metavar="FILE.csv")
    run.add_argument("--summary", type=Path, metavar="FILE.json")
    run.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint of the embedded router (default tcp/127.0.0.1:7447)",
    )
    run.add_argument("--prefix", default="sas", help="key-expression prefix (default sas)")
    run.add_argument(
        "--keys",
        type=Path,
        metavar="DIR",
        help="mutual TLS with the certificates of `sas-stack keys DIR` (default: fresh"
        " user/password credentials per run, in the run folder)",
    )
    run.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="the router's Zenoh JSON5 config (its credentials and access control are added)",
    )
    run.add_argument(
        "--robot-endpoint",
        metavar="ENDPOINT",
        help="with --no-sim: robot_sim's own listener, dialled by the SAS service for the"
        " control loop (default: through the router)",
    )
    run.add_argument(
        "--no-sim",
        action="store_true",
        help="do not start sas-robot-sim: wait for one started elsewhere",
    )
    run.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders go")
    run.add_argument("--no-monitor", action="store_true", help="do not start sas-monitor")
    run.add_argument("--view", action="store_true", help="monitor: spawn the Rerun viewer")
    run.add_argument(
        "--serve-web",
        action="store_true",
        help="monitor: serve the web viewer (on --web-host, loopback by default; the URL is"
        " printed; the recording is written all the same)",
    )
    run.add_argument("--web-host", default="127.0.0.1", help="--serve-web: address to bind")
    run.add_argument(
        "--keep-serving",
        action="store_true",
        help="--serve-web: after the run, keep serving its recording until Ctrl-C",
    )
    run.add_argument("--web-port", type=int, help="--serve-web: HTTP port (default: a free one)")
    run.add_argument("--grpc-port", type=int, help="--serve-web: relay port (default: a free one)")
    _link_arguments(run)

    keys = sub.add_parser(
        "keys",
        help="make a CA (DIR/ca/) and one key bundle per host (DIR/robot/, DIR/pc/), mutual TLS",
    )
    keys.add_argument("dir", type=Path, help="folder to write (its bundles are never overwritten)")
    keys.add_argument(
        "--bundle",
        action="append",
        choices=["robot", "pc"],
        help="write only this host's bundle, signed by DIR/ca/ (repeatable; default both)",
    )
    keys.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME_OR_IP",
        help="a host the router or robot_sim is reached at (repeatable; localhost is included)",
    )
    keys.add_argument(
        "--router",
        action="append",
        metavar="ENDPOINT",
        help="where nodes reach the router (default tls/127.0.0.1:7447)",
    )
    keys.add_argument(
        "--robot",
        metavar="ENDPOINT",
        help="robot_sim's own listener, dialled by the SAS service (e.g. tls/192.0.2.1:7448)",
    )
    keys.add_argument("--days", type=int, default=365, help="validity [days] (default 365)")
    keys.add_argument("--prefix", default="sas", help="key-expression prefix (default sas)")

    paper = sub.add_parser(
        "paper", help="reproduce a table or figure of the paper beside its numbers"
    )
    paper.add_argument(
        "what", choices=["table1", "fig3-6", "fig7", "fig9"], help="which table or figure"
    )
    paper.add_argument(
        "--speeds",
        help="fig7/fig9: speeds [m/s] (default 0.4,0.1 for fig7, 0.4,0.3,0.2,0.1 for fig9)",
    )
    paper.add_argument(
        "--slopes", help="fig9: slopes m, 'inf' for the vertical (default: the paper's 10)"
    )
    paper.add_argument("--preview", action="store_true", help="fig9: also with the look-ahead")
    _time_scaling_argument(paper)
    paper.add_argument("--z-step", type=float, default=0.001, help="fig7: height step [m]")
    paper.add_argument(
        "--experiments", help="table1: only these rows, e.g. 5-B1,11-B2 (default: every row)"
    )
    paper.add_argument("--out", type=Path, default=Path("results"), help="folder for CSV and .md")
    paper.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    paper.add_argument("--no-progress", action="store_true", help="no progress bar")
    paper.add_argument(
        "--results",
        type=Path,
        metavar="FILE.md",
        help="also put the tables and PNGs into FILE's marked block (e.g. docs/results.md)",
    )

    scan = sub.add_parser(
        "scan", help="run a family of lines near the wrist singularity, verify every run"
    )
    scan.add_argument("family", choices=["fig7", "random"], help="Fig. 7 heights or random lines")
    scan.add_argument("--out", type=Path, required=True, metavar="FILE.csv", help="one row a run")
    scan.add_argument("--scenario", default="paper-test1", help="base scenario (orientation, SAS)")
    scan.add_argument("--speeds", default="0.4,0.1", help="fig7: speeds [m/s] (default 0.4,0.1)")
    scan.add_argument("--z-min", type=float, default=1.05, help="fig7: lowest height [m]")
    scan.add_argument("--z-max", type=float, default=1.12, help="fig7: highest height [m]")
    scan.add_argument("--z-step", type=float, default=0.001, help="fig7: height step [m]")
    scan.add_argument("--count", type=int, default=200, help="random: number of lines")
    scan.add_argument("--seed", type=int, default=1, help="random: seed")
    scan.add_argument(
        "--distance-mm", default="2,60", help="random: distance range from p̄ [mm] (default 2,60)"
    )
    scan.add_argument(
        "--speed-range", default="0.1,0.4", help="random: speed range [m/s] (default 0.1,0.4)"
    )
    scan.add_argument("--length", type=float, default=0.5, help="random: line length [m]")
    scan.add_argument("--bounds", default="paper", help="bound sets, comma-separated")
    scan.add_argument(
        "--sas",
        choices=[*SAS_MODES, *COMPARISON_MODES, "both", "all"],
        default="on",
        help="both: on and off; all: on, paper, preview and off",
    )
    scan.add_argument("--branch", help="start configuration: seed, auto or a branch name")
    _time_scaling_argument(scan)
    scan.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    scan.add_argument("--no-progress", action="store_true", help="no progress bar")

    replay = sub.add_parser("replay", help="rebuild the Rerun recording of a run offline")
    replay.add_argument("path", type=Path, help="run folder (runs/<time>/) or trace CSV")
    replay.add_argument("--out", type=Path, help="recording to write (default: replay.rrd beside)")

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

    bench = sub.add_parser("bench", help="time the SAS cycle and the LP on a scenario")
    bench.add_argument("--scenario", default="paper-test1")
    bench.add_argument("--repeat", type=int, default=3, help="runs of the scenario (default 3)")
    bench.add_argument("--json", type=Path, metavar="FILE", help="write the report as JSON")
    bench.add_argument(
        "--stack",
        action="store_true",
        help="benchmark the distributed stack in realtime instead of the core",
    )
    bench.add_argument("--seconds", type=float, default=20.0, help="--stack: duration [s]")
    bench.add_argument("--rate", type=float, default=500.0, help="--stack: tick rate [Hz]")
    bench.add_argument("--listen", default="tcp/127.0.0.1:7447", metavar="ENDPOINT")
    bench.add_argument("--no-monitor", action="store_true", help="--stack: without sas-monitor")
    bench.add_argument(
        "--no-floor",
        action="store_true",
        help="--stack --link sync: skip the host's floor (a bare Zenoh ping-pong run after)",
    )
    _link_arguments(bench)

    _bus_parsers(sub)
    export = sub.add_parser("export", help="a run as MCAP with ROS 2 message types (Foxglove)")
    export.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    export.add_argument("--mcap", type=Path, required=True, metavar="FILE", help="the output")
    view = sub.add_parser("view", help="open a finished run's recording (native or --web)")
    view.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    view.add_argument("--web", action="store_true", help="serve it to a browser (headless)")
    view.add_argument("--web-host", default="127.0.0.1", help="--web: address to bind")
    view.add_argument("--web-port", type=int, help="--web: HTTP port (default: a free one)")
    view.add_argument(
        "--grpc-port", type=int, help="--web: port of the relay feeding the page (default: free)"
    )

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
    _time_scaling_argument(check_planner)
    _link_arguments(check_planner)
    return parser


def _bus_parsers(sub) -> None:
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
    topics = sub.add_parser("topics", help="the keys of a running run, with their rates")
    topics.add_argument("--seconds", type=float, default=2.0, help="listen this long [s]")
    run_option(topics)
    switch = sub.add_parser("sas", help="switch the SAS of a running run on or off (or read it)")
    switch.add_argument("state", nargs="?", choices=["on", "off"], help="nothing: read it")
    run_option(switch)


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
    from sas_stack.run.launcher import StackOptions, pin_launcher, run_stack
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
        capture_bus=True,  # the references as the planner sent them: order, duplicates, time
        listen=[args.listen or f"{'tls' if args.keys else 'tcp'}/127.0.0.1:7447"],
        runs_dir=args.runs_dir,
        monitor=not args.no_monitor,
        keys_dir=args.keys,
        **_link_options(args),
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


def _link_arguments(p: argparse.ArgumentParser) -> None:
    """The real-time link's options (docs/wire.md, "Link modes" and "Missed deadlines")."""
    from robot_sim.core.controller import DEADLINE_POLICIES, DEFAULT_DEADLINE_POLICY

    p.add_argument(
        "--link",
        choices=["lead", "sync"],
        default="lead",
        help="lead: the SAS sends commands up to --lead ticks ahead, robot_sim queues them"
        " (default); sync: one reply per robot state, as a real controller's link",
    )
    p.add_argument(
        "--lead",
        type=int,
        default=DEFAULT_LEAD,
        help=f"lead link: ticks ahead (default {DEFAULT_LEAD})",
    )
    p.add_argument(
        "--deadline-policy",
        choices=sorted(DEADLINE_POLICIES),
        default=DEFAULT_DEADLINE_POLICY,
        help=f"realtime: what a missed deadline does (default {DEFAULT_DEADLINE_POLICY})",
    )
    p.add_argument(
        "--planner-window",
        type=int,
        metavar="TICKS",
        help="the planner's window: references sent ahead of the robot's tick (1 ... any;"
        " a window longer than the path sends it all at once)",
    )


def _link_options(args: argparse.Namespace) -> dict:
    if not 1 <= args.lead <= 1000:
        raise UsageError(f"--lead: must be in [1, 1000] ticks, got {args.lead}")
    if args.planner_window is not None and args.planner_window < 1:
        raise UsageError(f"--planner-window: must be >= 1 tick, got {args.planner_window}")
    return {
        "link": args.link,
        "lead": args.lead,
        "deadline_policy": args.deadline_policy,
        "planner_window": args.planner_window,
    }


def _writable(path: Path | None, option: str) -> None:
    """An output path must be writable before anything runs (not after a whole motion)."""
    if path is None:
        return
    folder = path.parent.resolve()
    if not folder.is_dir():
        raise UsageError(f"{option} {path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder, expected a file")
    if not os.access(path if path.exists() else folder, os.W_OK):
        raise UsageError(f"{option} {path}: not writable")


def _simulate_report(scenario, args, result) -> int:
    from sas_stack.run.simulate import count_lines

    s = result.summary
    if result.preflight is not None and not result.preflight.ok:
        print(f"{scenario.name}: the pre-flight refused the run, nothing moved")
        for line in result.preflight.lines():
            print(f"  {line}")
        print(result.verdict.line(), file=sys.stderr)
        return EXIT_VIOLATION
    qd = " ".join(f"{v:.2f}" for v in s["max_abs_qd"])
    qdd = " ".join(f"{v:.1f}" for v in s["max_abs_qdd"])
    ratio = s["max_bound_ratio"]
    print(
        f"{scenario.name}: SAS {args.sas}, bounds {scenario.bounds_name}, {s['cycles']} cycles\n"
        f"  max |qd|  per joint [rad/s]:   {qd}\n"
        f"  max |qdd| per joint [rad/s^2]: {qdd}\n"
        f"  worst ratio to bound: qd {max(ratio['qd']):.3f}, qdd {max(ratio['qdd']):.3f},"
        f" backward differences qd {max(ratio['qd_difference']):.3f},"
        f" qdd {max(ratio['qdd_difference']):.3f}\n"
        f"  max deviation {s['max_deviation_deg']:.3f} deg,"
        f" max position error {s['max_position_error_m']:.2e} m"
    )
    for line in count_lines(s):
        print(f"  {line}")
    if result.verdict.held:
        print(result.verdict.line())
        return EXIT_OK
    print(result.verdict.line(), file=sys.stderr)
    for violation in s["violations"]:
        print(
            f"VIOLATION joint {violation['joint']} {violation['kind']} {violation['value']:+.4f}"
            f" broke bound {violation['bound']:+.4f} at tick {violation['tick']}",
            file=sys.stderr,
        )
    return EXIT_VIOLATION


def _run_simulate(args: argparse.Namespace) -> int:
    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel
    from sas_stack.config import load_scenario, with_sas_mode
    from sas_stack.run.simulate import simulate

    _writable(args.trace, "--trace")
    _writable(args.summary, "--summary")
    scenario = with_sas_mode(load_scenario(args.scenario, bounds_name=args.bounds), args.sas)
    scenario = _with_time_scaling(scenario, args)
    model = RobotModel(urdf_path())
    result = simulate(
        scenario,
        model,
        sas_enabled=enabled(args.sas),
        trace_path=args.trace,
        stop_on_violation=not args.no_stop,
    )
    if args.summary:
        args.summary.write_text(json.dumps(result.summary, indent=2) + "\n")
    return _simulate_report(scenario, args, result)


def _with_time_scaling(scenario, args: argparse.Namespace):
    """``scenario`` with ``--time-scaling`` applied, if given."""
    from sas_stack.config import with_time_scaling

    if args.time_scaling is None:
        return scenario
    return with_time_scaling(scenario, args.time_scaling == "on")


def _run_check(args: argparse.Namespace) -> int:
    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel
    from sas_stack.config import load_scenario, with_sas_mode
    from sas_stack.run.simulate import references_of, run_preflight, simulate

    scenario = load_scenario(args.scenario, bounds_name=args.bounds)
    model = RobotModel(urdf_path())
    references = references_of(scenario)
    check = run_preflight(model, scenario, references)
    print(f"pre-flight of {scenario.name} ({len(references)} ticks):")
    for line in check.lines():
        print(f"  {line}")
    if not check.ok:
        print(check.reason.message, file=sys.stderr)
        return EXIT_VIOLATION
    print(f"dry run (SAS {args.sas}, bounds {scenario.bounds_name}):")
    scenario = _with_time_scaling(with_sas_mode(scenario, args.sas), args)
    result = simulate(scenario, model, sas_enabled=enabled(args.sas), references=references)
    return _simulate_report(scenario, args, result)


def _run_paper(args: argparse.Namespace) -> int:
    from sas_stack.lab import paper

    if not 1 <= args.jobs <= 64:
        raise UsageError(f"--jobs: must be in [1, 64], got {args.jobs}")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out}: not a folder")
    if args.results is not None:
        marker = f"<!-- sas-stack paper {args.what} -->"
        if not args.results.is_file() or marker not in args.results.read_text():
            raise UsageError(f"--results {args.results}: no file with a '{marker}' block")
    code = _paper_command(args)
    if args.results is not None:
        try:
            paper.update_results(args.results, args.what, args.out)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        print(f"updated {args.results}")
    return code


def _paper_command(args: argparse.Namespace) -> int:
    from sas_stack.lab import paper
    from sas_stack.lab.paper import run_fig7, run_table1

    started = time.monotonic()
    if args.time_scaling is not None and args.what not in ("table1", "fig9"):
        raise UsageError(
            f"--time-scaling: only table1 and fig9 have hybrid columns, not {args.what}"
        )
    if args.what == "fig9":
        speeds = _floats(args.speeds, "--speeds") if args.speeds else list(paper.FIG9_SPEEDS)
        slopes = _floats(args.slopes, "--slopes") if args.slopes else list(paper.FIG9_SLOPES)
        if not all(0 < v <= 2.0 for v in speeds):
            raise UsageError(f"--speeds: each in (0, 2] m/s, got {speeds}")
        modes = ["on", "paper", "off", "csas", *(["preview"] if args.preview else [])]
        results = paper.run_fig9(
            args.out,
            speeds,
            slopes,
            modes,
            args.jobs,
            not args.no_progress,
            hybrid=args.time_scaling == "on",
        )
        print((args.out / "fig9.md").read_text(), end="")
        runs = sum(r["runs"] for r in results)
        print(
            f"wrote {args.out / 'fig9.md'} and fig9.csv ({runs} runs,"
            f" {time.monotonic() - started:.0f} s)"
        )
        return EXIT_OK
    if args.what == "fig7":
        speeds = _floats(args.speeds or "0.4,0.1", "--speeds")
        if not all(0 < v <= 2.0 for v in speeds) or not 1e-4 <= args.z_step <= 0.07:
            raise UsageError("--speeds in (0, 2] m/s and --z-step in [1e-4, 0.07] m, please")
        run_fig7(args.out, speeds, (1.05, 1.12, args.z_step), args.jobs, not args.no_progress)
        print((args.out / "fig7.md").read_text(), end="")
        print(
            f"wrote {args.out / 'fig7.md'}, fig7.png and fig7_runs.csv"
            f" ({time.monotonic() - started:.0f} s)"
        )
        return EXIT_OK
    if args.what == "fig3-6":
        paper.run_fig3_6(args.out)
        print((args.out / "fig3_6.md").read_text(), end="")
        print(
            f"wrote {args.out / 'fig3_6.md'}, fig3_6.csv and fig3_joint4/6, fig4_alpha,"
            f" fig5_beta, fig6_gamma .png ({time.monotonic() - started:.0f} s)"
        )
        return EXIT_OK
    experiments = None
    if args.experiments is not None:
        experiments = [e.strip() for e in args.experiments.split(",") if e.strip()]
        try:
            paper.select_rows(experiments)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    table = run_table1(
        args.out,
        jobs=args.jobs,
        progress=not args.no_progress,
        experiments=experiments,
        hybrid=args.time_scaling == "on",
    )
    print((args.out / "table1.md").read_text(), end="")
    print(
        f"wrote {args.out / 'table1.csv'}, {args.out / 'table1.md'} and the runs' CSV"
        f" ({time.monotonic() - started:.0f} s)"
    )
    silent = [r for r in table if r["verdict"] == "held" and not r["independent_ok"]]
    return EXIT_VIOLATION if silent else EXIT_OK


def _run_keys(args: argparse.Namespace) -> int:
    from sas_stack.run.keys import generate_keys

    router = args.router or ["tls/127.0.0.1:7447"]
    bundles = args.bundle or ["robot", "pc"]
    written = generate_keys(
        args.dir, args.host, args.days, router, args.robot, args.prefix, bundles
    )
    print(f"wrote {len(written)} files to {args.dir} (private keys mode 0600):")
    for path in written:
        print(f"  {path.relative_to(args.dir)}")
    print(
        f"the CA's private key is in {args.dir / 'ca'}: keep it there, copy no host bundle with it"
    )
    if "robot" in bundles:
        print(
            f"robot host: copy {args.dir / 'robot'} only; sas-robot-sim -c "
            f"{(args.dir / 'robot' / 'robot_sim.json5').resolve()} --supervised"
        )
    if "pc" in bundles:
        print(f"run with: sas-stack run SCENARIO --keys {args.dir}")
    return EXIT_OK


def _run_stack(args: argparse.Namespace) -> int:
    from sas_stack.run.launcher import StackOptions, pin_launcher, run_stack

    _writable(args.trace, "--trace")
    _writable(args.summary, "--summary")
    if args.planner not in ("line", "external", "none") and not args.planner.startswith("csv:"):
        raise UsageError(
            f"--planner: got {args.planner!r}, allowed: line, csv:FILE, external, none"
        )
    if args.planner.startswith("csv:") and not Path(args.planner[4:]).is_file():
        raise UsageError(f"--planner {args.planner}: no such file")
    from sas_base.node import NodeError, StopFlag

    stop = StopFlag()
    options = StackOptions(
        scenario=args.scenario,
        sas=args.sas,
        time_scaling=args.time_scaling,
        timing=args.mode,
        planner=args.planner,
        bounds=args.bounds,
        trace=args.trace,
        summary=args.summary,
        listen=args.listen or [f"{'tls' if args.keys else 'tcp'}/127.0.0.1:7447"],
        prefix=args.prefix,
        start_sim=not args.no_sim,
        runs_dir=args.runs_dir,
        monitor=not args.no_monitor,
        view=args.view,
        serve_web=args.serve_web,
        web_host=args.web_host,
        web_port=_port(args.web_port, "--web-port"),
        grpc_port=_port(args.grpc_port, "--grpc-port"),
        keys_dir=args.keys,
        zenoh_config=args.config,
        robot_endpoint=args.robot_endpoint,
        **_link_options(args),
    )
    if args.keep_serving and (args.no_monitor or not args.serve_web):
        raise UsageError("--keep-serving: only with --serve-web (and the monitor)")
    try:
        pin_launcher(options)
        result = run_stack(options, stop)
    except NodeError as exc:
        raise UsageError(str(exc)) from None
    if result.unwritten:  # a full disk: one line naming what is missing
        print(
            f"error: not written in {result.run_dir}: {'; '.join(result.unwritten)}"
            " (the robot had stopped: records are written after the motion)",
            file=sys.stderr,
        )
    if args.keep_serving and (result.run_dir / "recording.rrd").is_file():
        _serve_recording(
            result.run_dir / "recording.rrd", args.web_host, args.web_port, args.grpc_port
        )
    return result.exit_code


def _port(port: int | None, option: str) -> int | None:
    if port is not None and not 1 <= port <= 65535:
        raise UsageError(f"{option}: must be in [1, 65535], got {port}")
    return port


def _run_export(args: argparse.Namespace) -> int:
    from sas_stack.tools.export import ExportError, export_mcap

    _writable(args.mcap, "--mcap")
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
    if args.web:
        return _serve_recording(rrd, args.web_host, args.web_port, args.grpc_port)
    return _viewer([str(rrd)])


def _viewer(arguments: list[str], quiet: bool = False) -> int:
    """Run the Rerun viewer of this environment with ``arguments`` until it ends or Ctrl-C.

    ``quiet``: only its warnings and errors (its INFO lines repeat the URL already printed),
    unless ``RUST_LOG`` says otherwise.
    """
    viewer = Path(sys.executable).parent / "rerun"
    if not viewer.is_file():
        viewer = Path(shutil.which("rerun") or "rerun")
    env = dict(os.environ)
    if quiet:
        env.setdefault("RUST_LOG", "warn")
    try:
        return subprocess.call([str(viewer), *arguments], env=env)
    except KeyboardInterrupt:
        return EXIT_OK
    except OSError as exc:
        raise UsageError(f"view: cannot start the Rerun viewer {viewer}: {exc.strerror}") from None


def _serve_recording(rrd: Path, host: str, port: int | None, grpc_port: int | None = None) -> int:
    """Serve ``rrd`` to a browser on ``host`` until Ctrl-C.

    ``port`` is the page's, ``grpc_port`` the relay's that feeds it the recording (free ones
    if None). The URL printed opens the recording; the page alone would open Rerun's welcome
    screen.
    """
    import socket
    from urllib.parse import quote

    def free() -> int:
        with socket.socket() as sock:
            sock.bind((host, 0))
            return sock.getsockname()[1]

    port = _port(port, "--web-port") or free()
    grpc_port = _port(grpc_port, "--grpc-port") or free()
    if port == grpc_port:
        raise UsageError(f"--web-port and --grpc-port: must differ, both are {port}")
    relay = f"rerun+http://{host}:{grpc_port}/proxy"
    print(f"serving {rrd} (Ctrl-C ends)", flush=True)
    print(f"web viewer: http://{host}:{port}/?url={quote(relay, safe='')}", flush=True)
    return _viewer(
        [
            "--serve-web",
            "--bind",
            host,
            "--web-viewer-port",
            str(port),
            "--port",
            str(grpc_port),
            str(rrd),
        ],
        quiet=True,
    )


def _floats(text: str, option: str, count: int | None = None) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not values or (count is not None and len(values) != count):
        raise UsageError(f"{option}: expected {count or 'some'} numbers, got {text!r}")
    return values


def _run_scan(args: argparse.Namespace) -> int:
    from sas_base.config import bound_set_names
    from sas_stack.config import load_scenario
    from sas_stack.lab import scan

    _writable(args.out, "--out")
    bounds = [b.strip() for b in args.bounds.split(",") if b.strip()]
    unknown = sorted(set(bounds) - set(bound_set_names()))
    if not bounds or unknown:
        raise UsageError(
            f"--bounds: unknown set {unknown or args.bounds!r} (allowed: {bound_set_names()})"
        )
    if not 1 <= args.jobs <= 64:
        raise UsageError(f"--jobs: must be in [1, 64], got {args.jobs}")
    if args.branch is not None and args.branch not in ("seed", "auto"):
        from sas_base.kinematics import Branch

        try:
            Branch.parse(args.branch)
        except ValueError as exc:
            raise UsageError(f"--branch: {exc}") from None
    load_scenario(args.scenario)  # a bad base scenario is an error here, not in the workers
    sas = {"both": ["on", "off"], "all": ["on", "paper", "preview", "off"]}.get(
        args.sas, [args.sas]
    )
    if args.family == "fig7":
        speeds = _floats(args.speeds, "--speeds")
        if not (args.z_step > 0 and args.z_min <= args.z_max):
            raise UsageError("--z-min/--z-max/--z-step: need z-min <= z-max and z-step > 0")
        n = int(round((args.z_max - args.z_min) / args.z_step)) + 1
        heights = [round(args.z_min + i * args.z_step, 9) for i in range(n)]
        cases = scan.fig7_cases(heights, speeds, bounds, sas)
    else:
        d_min, d_max = _floats(args.distance_mm, "--distance-mm", 2)
        v_min, v_max = _floats(args.speed_range, "--speed-range", 2)
        if not (0 <= d_min <= d_max and 0 < v_min <= v_max and args.count >= 1):
            raise UsageError(
                "--distance-mm/--speed-range/--count: need 0 <= min <= max, count >= 1"
            )
        cases = scan.random_cases(
            args.count,
            args.seed,
            (d_min / 1e3, d_max / 1e3),
            (v_min, v_max),
            bounds,
            sas,
            args.length,
        )
    if args.time_scaling is not None:
        on = args.time_scaling == "on"
        cases = [dataclasses.replace(case, time_scaling=on) for case in cases]
    rows = scan.run_scan(
        cases, args.out, args.scenario, args.branch, args.jobs, progress=not args.no_progress
    )
    for line in scan.report(rows):
        print(line)
    print(f"{len(rows)} runs: {args.out}")
    return EXIT_VIOLATION if any(r["silent"] for r in rows) else EXIT_OK


def _run_replay(args: argparse.Namespace) -> int:
    from monitor.recording.replay import ReplayError, replay

    out = args.out or (args.path if args.path.is_dir() else args.path.parent) / "replay.rrd"
    _writable(out, "--out")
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


def _run_bench(args: argparse.Namespace) -> int:
    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel
    from sas_stack.config import load_scenario
    from sas_stack.lab.bench import bench, format_report

    if args.repeat < 1:
        raise UsageError(f"--repeat: must be >= 1, got {args.repeat}")
    if args.stack:
        from sas_stack.lab.bench_stack import bench_stack

        if not 1.0 <= args.seconds <= 3600.0:
            raise UsageError(f"--seconds: must be in [1, 3600], got {args.seconds}")
        if not 50.0 <= args.rate <= 2000.0:
            raise UsageError(f"--rate: must be in [50, 2000] Hz, got {args.rate}")
        _writable(args.json, "--json")
        return bench_stack(
            args.seconds,
            args.rate,
            args.listen,
            args.json,
            monitor=not args.no_monitor,
            floor=not args.no_floor,
            **_link_options(args),
        )
    _writable(args.json, "--json")
    report = bench(load_scenario(args.scenario), RobotModel(urdf_path()), repeat=args.repeat)
    print(format_report(report))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    from sas_base.errors import SasBaseError

    # Ctrl-C ends every command, even one started in the background by a shell, which starts
    # it with SIGINT ignored (inherited by the Rerun viewer too: `view --web` then never ended)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        args = _parser().parse_args(argv)
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO,
            format="%(levelname)s %(name)s: %(message)s",
        )
        handler = {
            "simulate": _run_simulate,
            "check": _run_check,
            "scan": _run_scan,
            "run": _run_stack,
            "keys": _run_keys,
            "paper": _run_paper,
            "replay": _run_replay,
            "plot": _run_plot,
            "bench": _run_bench,
            "check-planner": _run_check_planner,
            "view": _run_view,
            "export": _run_export,
            "echo": _run_bus,
            "topics": _run_bus,
            "sas": _run_bus,
        }[args.command]
        return handler(args)
    except (UsageError, SasBaseError, SasError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        where = f"{exc.filename}: " if exc.filename else ""
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):  # not bad input: the machine's state
            print(f"error: {where}{exc.strerror} (the disk is full)", file=sys.stderr)
            return EXIT_STACK_FAILURE
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def entry() -> None:
    """Console script."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
