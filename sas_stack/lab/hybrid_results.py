"""The hybrid's columns of ``sas-stack paper table1|fig9 --time-scaling on`` (issue 22).

Per line: the time the hybrid (the SAS with time scaling, ``--sas on``) loses beside the
time-optimal law of the nominal orientation (TOPP-RA, :mod:`sas_stack.lab.topp`) and the uniform
slowdown (the fastest single speed at which the line holds with the SAS off, by bisection).
Every run is verified from its commanded q as in ``scan``.

Layer: application.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from sas_stack.lab import scan
from sas_stack.lab.topp import time_optimal
from sas_stack.run.simulate import references_of, run_preflight

UNIFORM_LOW = 0.005  # [m/s] the slowest uniform speed the bisection tries
UNIFORM_STEPS = 10


def hybrid_case(case: scan.ScanCase) -> dict[str, Any]:
    """Run ``case`` with the hybrid on (in a worker); its scan row."""
    import dataclasses

    return scan.run_case(dataclasses.replace(case, time_scaling=True, sas="on"))


def topp_case(case: scan.ScanCase) -> dict[str, Any]:
    """TOPP-RA's time-optimal law of ``case``'s line, nominal orientation (in a worker)."""
    model, base = scan._WORKER["model"], scan._WORKER["base"]
    scenario = scan.scenario_of(base, case)
    check = run_preflight(model, scenario, references_of(scenario))
    chosen = check.chosen or check.configured
    result = time_optimal(model, scenario, chosen.q_start)
    return {
        "topp_status": result.status,
        "topp_lost_s": result.time_lost,
        "topp_duration_s": result.duration,
        "nominal_motion_s": result.nominal_duration,
        "topp_qd_ratio": result.max_qd_ratio,
        "topp_qdd_ratio": result.max_qdd_ratio,
        "topp_feasible": result.feasible_at_dt,
    }


def uniform_case(case: scan.ScanCase) -> dict[str, Any]:
    """The fastest uniform speed [m/s] at which ``case``'s line holds with the SAS off.

    Bisection in log scale from [``UNIFORM_LOW``, ``case.speed``]; the time lost against
    ``case.speed`` from the two runs' lengths. None when even the slowest does not hold.
    """
    import dataclasses

    def held(speed: float) -> tuple[bool, int]:
        row = scan.run_case(dataclasses.replace(case, speed=speed, sas="off", time_scaling=False))
        return row["verdict"] == "held" and bool(row["independent_ok"]), int(row["cycles"] or 0)

    ok, _ = held(case.speed)
    if ok:
        return {"uniform_speed": case.speed, "uniform_lost_s": 0.0}
    base = scan.scenario_of(scan._WORKER["base"], case)
    nominal_cycles = len(references_of(base))
    low, high = UNIFORM_LOW, case.speed
    ok, cycles = held(low)
    if not ok:
        return {"uniform_speed": None, "uniform_lost_s": None}
    for _ in range(UNIFORM_STEPS):
        mid = math.sqrt(low * high)
        ok_mid, mid_cycles = held(mid)
        if ok_mid:
            low, cycles = mid, mid_cycles
        else:
            high = mid
    return {"uniform_speed": low, "uniform_lost_s": (cycles - nominal_cycles) * base.params.dt}


def baselines(
    cases: Sequence[scan.ScanCase],
    jobs: int,
    progress: bool,
    branch: str,
    uniform: bool = True,
) -> list[dict[str, Any]]:
    """Hybrid, TOPP-RA and (``uniform``) the uniform slowdown per case, merged, in order."""
    hybrid = scan.parallel_map(hybrid_case, cases, "paper-test1", branch, jobs, progress, "line")
    topp = scan.parallel_map(topp_case, cases, "paper-test1", branch, jobs, progress, "line")
    slow = (
        scan.parallel_map(uniform_case, cases, "paper-test1", branch, jobs, progress, "line")
        if uniform
        else [{} for _ in cases]
    )
    merged = []
    for h, t, u in zip(hybrid, topp, slow, strict=True):
        merged.append(
            {
                "hybrid_verdict": h["verdict"],
                "hybrid_independent_ok": h["independent_ok"],
                "hybrid_lost_s": h.get("time_lost_s"),
                "hybrid_min_rate": h.get("min_rate"),
                "hybrid_deviation_deg": h.get("max_deviation_deg"),
                "hybrid_message": h.get("message", ""),
                **t,
                **u,
            }
        )
    return merged


TOPP_COLUMNS = [
    "topp_status",
    "topp_lost_s",
    "topp_duration_s",
    "nominal_motion_s",
    "topp_qd_ratio",
    "topp_qdd_ratio",
    "topp_feasible",
]


def with_topp(
    rows: Sequence[dict[str, Any]],
    cases: Sequence[scan.ScanCase],
    base: str,
    branch: str | None,
    jobs: int,
    progress: bool,
) -> list[dict[str, Any]]:
    """``rows`` (a scan's, in the order of ``cases``) with TOPP-RA's columns where time was lost.

    The others lost none: they need no time-optimal law to compare with.
    """
    slowed = [i for i, r in enumerate(rows) if float(r.get("time_lost_s") or 0.0) > 0.0]
    found = scan.parallel_map(
        topp_case, [cases[i] for i in slowed], base, branch, jobs, progress, "line"
    )
    out = [dict(r) for r in rows]
    for i, added in zip(slowed, found, strict=True):
        out[i].update(added)
    return out


def topp_report(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Lines for the terminal: the slowed lines' time lost beside TOPP-RA's, line by line.

    TOPP-RA has no jerk bound, so on some lines its law is faster than the nominal one (a
    negative time lost); no time scaling of the nominal law can be, so the comparison is
    with max(TOPP-RA's, 0).
    """
    slowed = [r for r in rows if "topp_status" in r]
    lines = [f"lines the hybrid slowed: {len(slowed)}"]
    above = 0
    for r in slowed:
        lost, topp = float(r["time_lost_s"]), r.get("topp_lost_s")
        worse = r.get("topp_feasible") and topp is not None and lost > max(topp, 0.0) + 1e-9
        above += bool(worse)
        lines.append(
            f"  line {r['index']}: {r['distance_mm']:.1f} mm, {float(r['speed']):.3f} m/s,"
            f" {r['bounds']}: hybrid {lost:.3f} s, TOPP-RA {topp_cell(r)} s"
            + (" (above)" if worse else "")
        )
    total = sum(float(r.get("time_lost_s") or 0.0) for r in rows)
    lines.append(
        f"time lost over all {len(rows)} lines: {total:.3f} s; slowed lines above TOPP-RA's"
        f" where its law is feasible at 2 ms: {above}"
    )
    return lines


def fmt_lost(value: Any) -> str:
    """A time lost [s] for a table cell."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "—"
    return f"{value:.2f}"


def topp_cell(row: dict[str, Any]) -> str:
    """TOPP-RA's time lost, one cell.

    "not feasible at 2 ms" where its law sampled at dt breaks a bound, with by how much (the
    larger of the q̇ and q̈ ratios).
    """
    text = fmt_lost(row.get("topp_lost_s"))
    if row.get("topp_status") == "ok" and not row.get("topp_feasible", True):
        ratio = max(row["topp_qd_ratio"], row["topp_qdd_ratio"])
        text += f" (not feasible at 2 ms: ×{ratio:.2f})"
    return text


def hybrid_cell(row: dict[str, Any]) -> str:
    """The hybrid's verdict and time lost, one cell."""
    if row["hybrid_verdict"] == "held" and row["hybrid_independent_ok"]:
        return f"held, {fmt_lost(row['hybrid_lost_s'])}"
    return f"{row['hybrid_verdict']}"
