"""``sas-stack simulate``, ``check``, ``run``, ``keys``: a scenario in-process or as the stack."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from sas_service.core.modes import enabled
from sas_stack.cli.common import (
    EXIT_OK,
    EXIT_VIOLATION,
    UsageError,
    apply_time_scaling,
    checked_max_deviation,
    checked_port,
    link_arguments,
    link_options,
    sas_arguments,
    time_scaling_argument,
    writable,
)

log = logging.getLogger("sas_stack")


def add_simulate(sub) -> None:
    """``sas-stack simulate``."""
    sim = sub.add_parser("simulate", help="run a scenario in-process, tick by tick")
    sim.add_argument("scenario", help="built-in scenario name or path of a TOML file")
    sas_arguments(sim)
    time_scaling_argument(sim)
    sim.add_argument("--trace", type=Path, metavar="FILE.csv", help="write the per-tick trace")
    sim.add_argument("--summary", type=Path, metavar="FILE.json", help="write the summary")
    sim.add_argument(
        "--no-stop",
        action="store_true",
        help="keep computing past the first command the controller would reject (for"
        " comparisons; the verdict is the same)",
    )
    sim.set_defaults(handler=_run_simulate)


def add_check(sub) -> None:
    """``sas-stack check``."""
    check = sub.add_parser(
        "check", help="pre-flight a scenario (path, IK branch, ranges), then a dry run"
    )
    check.add_argument("scenario", help="built-in scenario name or path of a TOML file")
    sas_arguments(check)
    time_scaling_argument(check)
    check.set_defaults(handler=_run_check)


def add_run(sub) -> None:
    """``sas-stack run``."""
    run = sub.add_parser("run", help="run a scenario through the distributed stack")
    run.add_argument("scenario", help="built-in scenario name or path of a TOML file")
    sas_arguments(run, bounds=False)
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
    time_scaling_argument(run)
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
    link_arguments(run)
    run.set_defaults(handler=_run_stack)


def add_keys(sub) -> None:
    """``sas-stack keys``."""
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
    keys.set_defaults(handler=_run_keys)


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

    writable(args.trace, "--trace")
    writable(args.summary, "--summary")
    scenario = with_sas_mode(load_scenario(args.scenario, bounds_name=args.bounds), args.sas)
    scenario = apply_time_scaling(scenario, args)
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
    scenario = apply_time_scaling(with_sas_mode(scenario, args.sas), args)
    result = simulate(scenario, model, sas_enabled=enabled(args.sas), references=references)
    return _simulate_report(scenario, args, result)


def _run_stack(args: argparse.Namespace) -> int:
    from sas_stack.run.launcher import run_stack
    from sas_stack.run.options import StackOptions
    from sas_stack.run.scheduling import pin_launcher

    writable(args.trace, "--trace")
    writable(args.summary, "--summary")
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
        max_deviation=checked_max_deviation(args),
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
        web_port=checked_port(args.web_port, "--web-port"),
        grpc_port=checked_port(args.grpc_port, "--grpc-port"),
        keys_dir=args.keys,
        zenoh_config=args.config,
        robot_endpoint=args.robot_endpoint,
        **link_options(args),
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
        from sas_stack.tools.view import ViewError, serve_recording

        rrd = result.run_dir / "recording.rrd"
        try:
            serve_recording(rrd, args.web_host, args.web_port, args.grpc_port)
        except ViewError as exc:
            raise UsageError(str(exc)) from None
    return result.exit_code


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
