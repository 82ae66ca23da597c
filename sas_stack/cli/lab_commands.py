"""``sas-stack paper``, ``scan``, ``bench``: the paper lab's tables, figures, scans, benchmarks."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import time
from pathlib import Path

from sas_service.core.modes import COMPARISON_MODES, SAS_MODES
from sas_stack.cli.common import (
    EXIT_OK,
    EXIT_VIOLATION,
    UsageError,
    apply_time_scaling,
    check_max_deviation,
    checked_max_deviation,
    floats,
    link_arguments,
    link_options,
    time_scaling_argument,
    writable,
)

log = logging.getLogger("sas_stack")


def add_paper(sub) -> None:
    """``sas-stack paper``."""
    paper = sub.add_parser(
        "paper", help="reproduce a table or figure of the paper beside its numbers"
    )
    paper.add_argument(
        "what",
        choices=["table1", "fig3-6", "fig7", "fig9", "pareto"],
        help="which table or figure; pareto: the hybrid's time lost at deviation budgets",
    )
    paper.add_argument(
        "--speeds",
        help="fig7/fig9: speeds [m/s] (default 0.4,0.1 for fig7, 0.4,0.3,0.2,0.1 for fig9)",
    )
    paper.add_argument(
        "--slopes", help="fig9: slopes m, 'inf' for the vertical (default: the paper's 10)"
    )
    paper.add_argument("--preview", action="store_true", help="fig9: also with the look-ahead")
    paper.add_argument("--budgets", help="pareto: deviation budgets [deg] (default 0,1,2,3,5,10)")
    time_scaling_argument(paper)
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
    paper.set_defaults(handler=_run_paper)


def add_scan(sub) -> None:
    """``sas-stack scan``."""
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
    time_scaling_argument(scan)
    scan.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    scan.add_argument("--no-progress", action="store_true", help="no progress bar")
    scan.add_argument(
        "--topp",
        action="store_true",
        help="also TOPP-RA's time-optimal law (nominal orientation) of every line that lost"
        " time, and the comparison, line by line",
    )
    scan.set_defaults(handler=_run_scan)


def add_bench(sub) -> None:
    """``sas-stack bench``."""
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
    link_arguments(bench)
    time_scaling_argument(bench)
    bench.set_defaults(handler=_run_bench)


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
    from sas_stack.lab import fig3_6, fig9
    from sas_stack.lab.fig7 import run_fig7
    from sas_stack.lab.table1 import run_table1

    started = time.monotonic()
    if args.time_scaling is not None and args.what not in ("table1", "fig9"):
        raise UsageError(
            f"--time-scaling: only table1 and fig9 have hybrid columns, not {args.what}"
        )
    if args.max_deviation is not None:
        if args.what not in ("table1", "fig9"):
            raise UsageError(
                f"--max-deviation: only table1 and fig9 run the hybrid, not {args.what}"
            )
        check_max_deviation(args.max_deviation, args.time_scaling == "on")
    if args.what == "pareto":
        return _pareto(args, started)
    if args.what == "fig9":
        speeds = floats(args.speeds, "--speeds") if args.speeds else list(fig9.FIG9_SPEEDS)
        slopes = floats(args.slopes, "--slopes") if args.slopes else list(fig9.FIG9_SLOPES)
        if not all(0 < v <= 2.0 for v in speeds):
            raise UsageError(f"--speeds: each in (0, 2] m/s, got {speeds}")
        modes = ["on", "paper", "off", "csas", *(["preview"] if args.preview else [])]
        results = fig9.run_fig9(
            args.out,
            speeds,
            slopes,
            modes,
            args.jobs,
            not args.no_progress,
            hybrid=args.time_scaling == "on",
            budget=args.max_deviation,
        )
        print((args.out / "fig9.md").read_text(), end="")
        runs = sum(r["runs"] for r in results)
        print(
            f"wrote {args.out / 'fig9.md'} and fig9.csv ({runs} runs,"
            f" {time.monotonic() - started:.0f} s)"
        )
        return EXIT_OK
    if args.what == "fig7":
        speeds = floats(args.speeds or "0.4,0.1", "--speeds")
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
        fig3_6.run_fig3_6(args.out)
        print((args.out / "fig3_6.md").read_text(), end="")
        print(
            f"wrote {args.out / 'fig3_6.md'}, fig3_6.csv and fig3_joint4/6, fig4_alpha,"
            f" fig5_beta, fig6_gamma .png ({time.monotonic() - started:.0f} s)"
        )
        return EXIT_OK
    experiments = _experiments(args)
    table = run_table1(
        args.out,
        jobs=args.jobs,
        progress=not args.no_progress,
        experiments=experiments,
        hybrid=args.time_scaling == "on",
        budget=args.max_deviation,
    )
    print((args.out / "table1.md").read_text(), end="")
    print(
        f"wrote {args.out / 'table1.csv'}, {args.out / 'table1.md'} and the runs' CSV"
        f" ({time.monotonic() - started:.0f} s)"
    )
    silent = [r for r in table if r["verdict"] == "held" and not r["independent_ok"]]
    return EXIT_VIOLATION if silent else EXIT_OK


def _experiments(args: argparse.Namespace) -> list[str] | None:
    """``--experiments``: the Table I rows asked for (None: every row), checked."""
    from sas_stack.lab import table1

    if args.experiments is None:
        return None
    experiments = [e.strip() for e in args.experiments.split(",") if e.strip()]
    try:
        table1.select_rows(experiments)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return experiments


def _pareto(args: argparse.Namespace, started: float) -> int:
    from sas_stack.lab import fig9
    from sas_stack.lab.pareto import BUDGETS, run_pareto

    budgets = floats(args.budgets, "--budgets") if args.budgets else list(BUDGETS)
    if not budgets or not all(0.0 <= b <= 45.0 for b in budgets):
        raise UsageError(f"--budgets: degrees in [0, 45], got {args.budgets}")
    speeds = floats(args.speeds, "--speeds") if args.speeds else list(fig9.FIG9_SPEEDS)
    slopes = floats(args.slopes, "--slopes") if args.slopes else list(fig9.FIG9_SLOPES)
    if not all(0 < v <= 2.0 for v in speeds):
        raise UsageError(f"--speeds: each in (0, 2] m/s, got {speeds}")
    experiments = _experiments(args)
    table = run_pareto(
        args.out, budgets, speeds, slopes, args.jobs, not args.no_progress, experiments
    )
    print((args.out / "pareto.md").read_text(), end="")
    print(
        f"wrote {args.out / 'pareto.md'} and pareto.csv ({len(table)} lines,"
        f" {time.monotonic() - started:.0f} s)"
    )
    silent = [
        r for r in table for b in budgets if r[f"verdict_{b:g}"] == "held" and not r[f"held_{b:g}"]
    ]
    return EXIT_VIOLATION if silent else EXIT_OK


def _run_scan(args: argparse.Namespace) -> int:
    from sas_base.config import bound_set_names
    from sas_stack.config import load_scenario
    from sas_stack.lab import scan

    writable(args.out, "--out")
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
        speeds = floats(args.speeds, "--speeds")
        if not (args.z_step > 0 and args.z_min <= args.z_max):
            raise UsageError("--z-min/--z-max/--z-step: need z-min <= z-max and z-step > 0")
        n = int(round((args.z_max - args.z_min) / args.z_step)) + 1
        heights = [round(args.z_min + i * args.z_step, 9) for i in range(n)]
        cases = scan.fig7_cases(heights, speeds, bounds, sas)
    else:
        d_min, d_max = floats(args.distance_mm, "--distance-mm", 2)
        v_min, v_max = floats(args.speed_range, "--speed-range", 2)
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
    budget = checked_max_deviation(args)
    if budget is not None:
        cases = [dataclasses.replace(c, max_deviation_deg=budget) for c in cases]
    rows = scan.run_scan(
        cases, args.out, args.scenario, args.branch, args.jobs, progress=not args.no_progress
    )
    for line in scan.report(rows):
        print(line)
    if args.topp:
        from sas_stack.lab import hybrid_results

        rows = hybrid_results.with_topp(
            rows, cases, args.scenario, args.branch, args.jobs, not args.no_progress
        )
        scan.write_csv(args.out, rows, scan.columns() + hybrid_results.TOPP_COLUMNS)
        for line in hybrid_results.topp_report(rows):
            print(line)
    print(f"{len(rows)} runs: {args.out}")
    return EXIT_VIOLATION if any(r["silent"] for r in rows) else EXIT_OK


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
        writable(args.json, "--json")
        return bench_stack(
            args.seconds,
            args.rate,
            args.listen,
            args.json,
            monitor=not args.no_monitor,
            floor=not args.no_floor,
            time_scaling=args.time_scaling,
            max_deviation=checked_max_deviation(args),
            **link_options(args),
        )
    writable(args.json, "--json")
    scenario = apply_time_scaling(load_scenario(args.scenario), args)
    report = bench(scenario, RobotModel(urdf_path()), repeat=args.repeat)
    print(format_report(report))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return EXIT_OK
