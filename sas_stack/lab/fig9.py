"""``sas-stack paper fig9``: the paper's Fig. 9, how close each of ten slopes may pass p̄."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sas_stack.lab import scan
from sas_stack.lab.paper import BRANCH, P_BAR, columns, fmt

# ------------------------------------------------------------------ Fig. 9
FIG9_SLOPES = (0.0, -0.5, -1.0, -2.0, -4.0, math.inf, 4.0, 2.0, 1.0, 0.5)  # the paper's (1)-(10)


FIG9_SPEEDS = (0.4, 0.3, 0.2, 0.1)  # [m/s], Fig. 9 (a)-(d)


FIG9_LENGTH = 0.4  # [m] of each line, centred on its closest point to p̄


# [mm] where each mode's scan starts; the CSAS-like baseline, which crosses p̄ on every line
# tried (docs/results.md), at 20 mm to keep the full scan within 10 min on 2 cores
FIG9_START_MM = {"off": 80, "on": 40, "paper": 40, "preview": 40, "csas": 20}


FIG9_COARSE_MM = 5  # [mm] its first steps (then 1 mm)


def fig9_line(slope: float, side: int, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """The line of ``slope`` (z = m x + c, in the plane y = 0.83) at ``distance`` [m] from p̄.

    ``side`` +1 passes above p̄ (the vertical: on its +x side), -1 below. The tool moves
    towards -x (+z for the vertical), as on the Fig. 7 lines.
    """
    u = np.array([0.0, 0.0, 1.0]) if math.isinf(slope) else np.array([-1.0, 0.0, -slope])
    u /= np.linalg.norm(u)
    normal = np.array([-u[2], 0.0, u[0]])  # in the plane, perpendicular to u
    if normal[2] < 0 or (normal[2] == 0 and normal[0] < 0):
        normal = -normal  # side +1: above p̄ (for the vertical, towards +x)
    centre = P_BAR + side * distance * normal
    return centre - 0.5 * FIG9_LENGTH * u, centre + 0.5 * FIG9_LENGTH * u


def _fig9_held(slope: float, side: int, mm: int, speed: float, sas: str) -> bool:
    start, end = fig9_line(slope, side, mm / 1e3)
    # the SAS alone, as the paper's (the hybrid, on by default, would hold every line)
    case = scan.ScanCase(
        0, "fig9", tuple(start), tuple(end), speed, "paper", sas, mm / 1e3, time_scaling=False
    )
    row = scan.run_case(case)
    return row["verdict"] == "held" and bool(row["independent_ok"])


def fig9_approach(job: tuple[float, int, float, str]) -> dict[str, Any]:
    """One approach of Fig. 8: parallel lines ever closer to p̄ until one does not hold.

    From ``FIG9_START_MM[sas]`` down by ``FIG9_COARSE_MM``, then by 1 mm below the last held
    distance; the result is the smallest held distance before the first that does not hold
    (0: p̄ crossed; None: not even the first held).
    """
    slope, side, speed, sas = job
    runs, held_mm = 0, None
    mm = FIG9_START_MM[sas]
    while mm >= 0:
        runs += 1
        if not _fig9_held(slope, side, mm, speed, sas):
            break
        held_mm, mm = mm, mm - FIG9_COARSE_MM
    if held_mm is not None and held_mm > 0:
        for fine in range(held_mm - 1, max(held_mm - FIG9_COARSE_MM, -1), -1):
            runs += 1
            if not _fig9_held(slope, side, fine, speed, sas):
                break
            held_mm = fine
    return {"slope": slope, "side": side, "speed": speed, "sas": sas, "mm": held_mm, "runs": runs}


def run_fig9(
    out_dir: Path,
    speeds: Sequence[float] = FIG9_SPEEDS,
    slopes: Sequence[float] = FIG9_SLOPES,
    modes: Sequence[str] = ("on", "paper", "off", "csas"),
    jobs: int = 2,
    progress: bool = True,
    hybrid: bool = False,
    budget: float | None = None,
) -> list[dict[str, Any]]:
    """Scan Fig. 9's approaches (both sides of p̄) on ``jobs`` processes; CSV and markdown.

    With ``hybrid`` (``--time-scaling on``) also, per approach, the hybrid on the line 1 mm
    from p̄ beside TOPP-RA and the uniform slowdown on it, and the hybrid on the line through
    p̄ (``fig9_hybrid.csv``, a second table in ``fig9.md``).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    work = [(m, s, v, mode) for v in speeds for m in slopes for s in (1, -1) for mode in modes]
    results = scan.parallel_map(
        fig9_approach, work, "paper-test1", BRANCH, jobs, progress, "approach"
    )
    scan.write_csv(out_dir / "fig9.csv", results, list(results[0]))
    text = _fig9_markdown(results, speeds, slopes, modes)
    if hybrid:
        text += "\n" + _fig9_hybrid(out_dir, results, speeds, slopes, jobs, progress, budget)
    (out_dir / "fig9.md").write_text(text)
    return results


def _fig9_case(
    slope: float, side: int, mm: int, speed: float, budget: float | None = None
) -> scan.ScanCase:
    start, end = fig9_line(slope, side, mm / 1e3)
    return scan.ScanCase(
        0,
        "fig9",
        tuple(start),
        tuple(end),
        speed,
        "paper",
        "on",
        mm / 1e3,
        max_deviation_deg=budget,
    )


def _fig9_hybrid(out_dir, results, speeds, slopes, jobs, progress, budget=None) -> str:
    """The hybrid's table of Fig. 9: time lost beside TOPP-RA and the uniform slowdown."""
    from sas_stack.lab import hybrid_results

    near = [(v, m, s) for v in speeds for m in slopes for s in (1, -1)]
    through = [(v, m) for v in speeds for m in slopes]
    cases = [_fig9_case(m, s, 1, v, budget) for v, m, s in near]
    rows = hybrid_results.baselines(cases, jobs, progress, BRANCH)
    crossed = scan.parallel_map(
        hybrid_results.hybrid_case,
        [_fig9_case(m, 1, 0, v, budget) for v, m in through],
        "paper-test1",
        BRANCH,
        jobs,
        progress,
        "line",
    )
    records = [
        {"speed": v, "slope": m, "side": s, "mm": 1, **row}
        for (v, m, s), row in zip(near, rows, strict=True)
    ]
    records += [
        {
            "speed": v,
            "slope": m,
            "side": 0,
            "mm": 0,
            "hybrid_verdict": row["verdict"],
            "hybrid_independent_ok": row["independent_ok"],
            "hybrid_lost_s": row.get("time_lost_s"),
            "hybrid_min_rate": row.get("min_rate"),
            "hybrid_deviation_deg": row.get("max_deviation_deg"),
            "hybrid_message": row.get("message", ""),
        }
        for (v, m), row in zip(through, crossed, strict=True)
    ]
    scan.write_csv(out_dir / "fig9_hybrid.csv", records, columns(records))
    alone = {(r["speed"], r["slope"], r["side"]): r["mm"] for r in results if r["sas"] == "on"}
    by = {(r["speed"], r["slope"], r["side"]): r for r in records}
    lost = hybrid_results.fmt_lost
    lines = [
        "| ‖v_T‖ [m/s] | slope m | SAS alone: closest held, above / below p̄ [mm] "
        "| hybrid at 1 mm, above / below: verdict, time lost [s] "
        "| TOPP-RA at 1 mm, time lost [s] | uniform slowdown at 1 mm, time lost [s] "
        "| hybrid through p̄: verdict, time lost [s], max \\|α,β,γ\\| [°] |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in speeds:
        for m in slopes:
            up, down, centre = by[(v, m, 1)], by[(v, m, -1)], by[(v, m, 0)]
            lines.append(
                f"| {v} | {'∞' if math.isinf(m) else m} "
                f"| {_mm(alone.get((v, m, 1)), 'on')} / {_mm(alone.get((v, m, -1)), 'on')} "
                f"| {hybrid_results.hybrid_cell(up)} / {hybrid_results.hybrid_cell(down)} "
                f"| {hybrid_results.topp_cell(up)} / {hybrid_results.topp_cell(down)} "
                f"| {lost(up['uniform_lost_s'])} / {lost(down['uniform_lost_s'])} "
                f"| {hybrid_results.hybrid_cell(centre)}, "
                f"{fmt(centre['hybrid_deviation_deg'])} |"
            )
    held = sum(r["hybrid_verdict"] == "held" and bool(r["hybrid_independent_ok"]) for r in records)
    lines.append("")
    lines.append(f"Hybrid: {held} of {len(records)} lines held (1 mm and through p̄).")
    return "\n".join(lines) + "\n"


def _mm(value: int | None, mode: str) -> str:
    return f"> {FIG9_START_MM[mode]}" if value is None else str(value)


def _fig9_markdown(results, speeds, slopes, modes) -> str:
    by = {(r["speed"], r["slope"], r["side"], r["sas"]): r["mm"] for r in results}
    head = " | ".join(f"SAS {m}: d above / below p̄ [mm]" for m in modes)
    lines = [f"| ‖v_T‖ [m/s] | slope m | {head} |", "|---" * (2 + len(modes)) + "|"]
    for v in speeds:
        for m in slopes:
            cells = " | ".join(
                f"{_mm(by[(v, m, 1, mode)], mode)} / {_mm(by[(v, m, -1, mode)], mode)}"
                for mode in modes
            )
            lines.append(f"| {v} | {'∞' if math.isinf(m) else m} | {cells} |")
    if "off" in modes:
        lines.append("")
        for mode in (m for m in modes if m != "off"):
            keys = [(v, m, side) for v in speeds for m in slopes for side in (1, -1)]
            closer = sum(_three_times_closer(by[(*k, mode)], by[(*k, "off")]) for k in keys)
            lines.append(
                f"SAS {mode}: at least 3 times closer than SAS off in {closer} of "
                f"{len(keys)} approaches."
            )
    return "\n".join(lines) + "\n"


def _three_times_closer(mm: int | None, off_mm: int | None) -> bool:
    """Whether a mode's closest held distance is at most a third of SAS off's [mm]."""
    if mm is None:
        return False
    if off_mm is None:  # SAS off held no line of the scan
        return True
    return 3 * mm <= off_mm
