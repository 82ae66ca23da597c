"""Benchmark of the SAS core: per-cycle compute time, LP time and warm-start statistics."""

from __future__ import annotations

from typing import Any

import numpy as np

from sas_service.kinematics import RobotModel
from sas_stack.config import Scenario
from sas_stack.simulate import simulate


def percentiles_us(samples_ns: list[int]) -> dict[str, float]:
    """p50, p99, max and mean of durations given in [ns], in [µs]."""
    array = np.asarray(samples_ns, dtype=float) / 1e3
    return {
        "p50": float(np.percentile(array, 50)),
        "p99": float(np.percentile(array, 99)),
        "max": float(array.max()),
        "mean": float(array.mean()),
        "n": int(array.size),
    }


def bench(scenario: Scenario, model: RobotModel, repeat: int = 3) -> dict[str, Any]:
    """Run ``scenario`` with the SAS ``repeat`` times; timing of every cycle."""
    cycle_ns: list[int] = []
    lp_ns: list[int] = []
    warm: dict[str, float] = {}
    for _ in range(repeat):
        result = simulate(scenario, model, sas_enabled=True)
        cycle_ns += result.cycle_ns
        lp_ns += result.lp_ns
        warm = result.summary["warm_start"]  # identical each run: the run is deterministic
    return {
        "scenario": scenario.name,
        "repeat": repeat,
        "sas_cycle_us": percentiles_us(cycle_ns),
        "lp_us": percentiles_us(lp_ns),
        "warm_start": warm,
    }


def format_report(report: dict[str, Any]) -> str:
    """Human-readable table of :func:`bench`'s report."""
    lines = [f"scenario {report['scenario']}, {report['repeat']} runs"]
    for key, label in (("sas_cycle_us", "SAS cycle"), ("lp_us", "LP solve")):
        r = report[key]
        lines.append(
            f"  {label:9s} [us]  p50 {r['p50']:8.1f}  p99 {r['p99']:8.1f}  max {r['max']:8.1f}"
            f"  mean {r['mean']:8.1f}  (n={r['n']})"
        )
    w = report["warm_start"]
    lines.append("  warm start: " + ", ".join(f"{name} {100 * w[name]:.2f} %" for name in w))
    return "\n".join(lines)
