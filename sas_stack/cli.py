"""``sas-stack``: command-line entry point.

Exit codes: 0 success (every joint bound held), 3 a bound was broken or the run could not
complete, 2 bad input (one line on stderr saying what and where).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import NoReturn

from sas_service.errors import SasError

EXIT_OK, EXIT_BAD_INPUT, EXIT_VIOLATION = 0, 2, 3
log = logging.getLogger("sas_stack")


class UsageError(Exception):
    """Bad command-line input."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sas-stack", description="Singularity Avoidance System stack")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="run a scenario in-process, tick by tick")
    sim.add_argument("scenario", help="built-in scenario name or path of a TOML file")
    sim.add_argument("--sas", choices=["on", "off"], default="on")
    sim.add_argument("--bounds", help="bound set of config/bounds.toml (overrides the scenario)")
    sim.add_argument("--trace", type=Path, metavar="FILE.csv", help="write the per-tick trace")
    sim.add_argument("--summary", type=Path, metavar="FILE.json", help="write the summary")

    bench = sub.add_parser("bench", help="time the SAS cycle and the LP on a scenario")
    bench.add_argument("--scenario", default="paper-test1")
    bench.add_argument("--repeat", type=int, default=3, help="runs of the scenario (default 3)")
    bench.add_argument("--json", type=Path, metavar="FILE", help="write the report as JSON")
    return parser


def _writable(path: Path | None, option: str) -> None:
    if path is not None and not path.parent.resolve().is_dir():
        raise UsageError(f"{option} {path}: folder {path.parent} does not exist")


def _run_simulate(args: argparse.Namespace) -> int:
    from sas_service.kinematics import RobotModel
    from sas_stack.config import load_scenario, urdf_path
    from sas_stack.simulate import simulate

    _writable(args.trace, "--trace")
    _writable(args.summary, "--summary")
    scenario = load_scenario(args.scenario, bounds_name=args.bounds)
    model = RobotModel(urdf_path())
    result = simulate(scenario, model, sas_enabled=args.sas == "on", trace_path=args.trace)
    if args.summary:
        args.summary.write_text(json.dumps(result.summary, indent=2) + "\n")
    s = result.summary
    qd = " ".join(f"{v:.2f}" for v in s["max_abs_qd"])
    qdd = " ".join(f"{v:.1f}" for v in s["max_abs_qdd"])
    print(
        f"{scenario.name}: SAS {args.sas}, bounds {scenario.bounds_name}, {s['cycles']} cycles\n"
        f"  max |qd|  per joint [rad/s]:   {qd}\n"
        f"  max |qdd| per joint [rad/s^2]: {qdd}\n"
        f"  max deviation {s['max_deviation_deg']:.3f} deg,"
        f" max position error {s['max_position_error_m']:.2e} m"
    )
    if not result.completed:
        print(f"run stopped: {s['stop_reason']}", file=sys.stderr)
    for violation in result.violations:
        print(f"VIOLATION {violation.describe()}", file=sys.stderr)
    if result.violations or not result.completed:
        return EXIT_VIOLATION
    print("every joint bound held at every tick")
    return EXIT_OK


def _run_bench(args: argparse.Namespace) -> int:
    from sas_service.kinematics import RobotModel
    from sas_stack.bench import bench, format_report
    from sas_stack.config import load_scenario, urdf_path

    if args.repeat < 1:
        raise UsageError(f"--repeat: must be >= 1, got {args.repeat}")
    _writable(args.json, "--json")
    report = bench(load_scenario(args.scenario), RobotModel(urdf_path()), repeat=args.repeat)
    print(format_report(report))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    from sas_stack.config import ConfigError

    try:
        args = _parser().parse_args(argv)
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO,
            format="%(levelname)s %(name)s: %(message)s",
        )
        handler = {"simulate": _run_simulate, "bench": _run_bench}[args.command]
        return handler(args)
    except (UsageError, ConfigError, SasError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
