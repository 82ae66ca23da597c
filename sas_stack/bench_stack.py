"""``sas-stack bench --stack``: the distributed stack in realtime timing, measured.

It runs a long back-and-forth version of paper-test1 (through the wrist singularity on every
leg, SAS on) at the requested tick rate for about the requested time, then reports the command
latency (robot state published → command received by the robot, on the emulator's clock),
deadline misses, watchdog stops and the CPU share of every process.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from sas_stack.launcher import StackOptions, new_run_dir, run_stack

LEG = ([0.65, 0.83, 1.12], [-0.2, 0.83, 1.12])  # paper-test1's line
LEG_SECONDS = 2.4  # one leg at 0.4 m/s with its rise and stop, about


def bench_scenario(seconds: float, rate: float) -> str:
    """TOML of a polyline going back and forth along paper-test1's line for ``seconds``."""
    legs = max(1, math.ceil(seconds / LEG_SECONDS))
    points = [LEG[i % 2] for i in range(legs + 1)]
    return "\n".join(
        [
            f'description = "bench: {legs} legs of paper-test1 at {rate:g} Hz"',
            'bounds = "paper"',
            "[path]",
            'kind = "polyline"',
            f"points = {json.dumps(points)}",
            "[time_law]",
            "speed = 0.4",
            "acceleration = 2.0",
            "jerk = 20.0",
            "dwell = 0.1",
            "[orientation]",
            "rpy_deg = [90.0, 0.0, 90.0]",
            "[robot]",
            "initial_q_deg = [36.0, 0.0, -4.0, 93.0, 54.0, -95.0]",
            "[sas.cycle]",
            f"dt = {1.0 / rate!r}",
            "",
        ]
    )


def bench_stack(seconds: float, rate: float, listen: str, json_path: Path | None) -> int:
    """Run the benchmark and print (and optionally write) its figures; returns the exit code."""
    folder = new_run_dir(Path("runs"))
    scenario = folder / "bench-scenario.toml"
    scenario.write_text(bench_scenario(seconds, rate))
    opts = StackOptions(
        scenario=str(scenario), timing="realtime", listen=[listen], runs_dir=folder, quiet=False
    )
    result = run_stack(opts)
    s = result.summary
    stop = s.get("controller_stop") or {}
    report: dict[str, Any] = {
        "rate_hz": rate,
        "ticks": s["cycles"],
        "seconds": s["cycles"] / rate,
        "latency_us": s.get("latency_us") or {},
        "deadline_misses": s.get("deadline_misses"),
        "deadline_miss_fraction": (s.get("deadline_misses") or 0) / max(1, s["cycles"]),
        "watchdog_stops": int(stop.get("kind") == "communication"),
        "controller_stop": stop or None,
        "cpu_percent": s.get("cpu_percent", {}),
        "completed": s["completed"],
        "run_dir": str(result.run_dir),
    }
    lat = report["latency_us"]
    print(f"stack bench: {rate:g} Hz, {report['ticks']} ticks ({report['seconds']:.1f} s)")
    if lat:
        print(
            f"  command latency [us]: p50 {lat['p50']:.0f}  p99 {lat['p99']:.0f}  "
            f"p99.9 {lat['p999']:.0f}  max {lat['max']:.0f}"
        )
    print(
        f"  deadline misses: {report['deadline_misses']} "
        f"({100 * report['deadline_miss_fraction']:.3f} %), "
        f"watchdog stops: {report['watchdog_stops']}"
    )
    print(
        "  CPU [% of one core]: "
        + ", ".join(f"{name} {value:.1f}" for name, value in sorted(report["cpu_percent"].items()))
    )
    if json_path:
        json_path.write_text(json.dumps(report, indent=2) + "\n")
    return result.exit_code
