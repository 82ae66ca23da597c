"""``sas-stack paper pareto``: the deviation a user trades for time (issue 40).

For each SAS row of Table I and each Fig. 9 line 1 mm from p̄, the hybrid (``--sas on``, time
scaling on) at deviation budgets 0 ... 10° (``max_deviation_deg``; 0: the time law alone, on
the nominal orientation), its time lost and its largest |α, β, γ|, beside TOPP-RA's
time-optimal law of the nominal orientation (:mod:`sas_stack.lab.topp`) and, on Table I's
rows, the paper's deviation. Budget 0 is the check that the planned time law
(:mod:`sas_service.core.time_law`) is near optimal: it runs on the same path as TOPP-RA.

Every run is verified from its commanded q as in ``scan`` (backward differences, ranges, FK
on the path); a run that does not hold is marked in its cell.

Layer: application.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sas_stack.lab import fig9, hybrid_results, scan, table1
from sas_stack.lab.paper import BRANCH, fmt

BUDGETS = (0.0, 1.0, 2.0, 3.0, 5.0, 10.0)  # [deg], the issue's


@dataclasses.dataclass(frozen=True)
class ParetoLine:
    """One line of the table.

    Attributes:
        label: Its name: a Table I row ("5-B2") or a Fig. 9 line ("fig9 0.4 m/s m=-4 above").
        case: The line (its ``sas`` and budget are set per run).
        paper_deg: The paper's largest deviation on it [deg] (Table I rows only).
    """

    label: str
    case: scan.ScanCase
    paper_deg: float | None = None


def pareto_lines(
    speeds: Sequence[float], slopes: Sequence[float], experiments: Sequence[str] | None = None
) -> list[ParetoLine]:
    """Table I's SAS rows (or ``experiments``), then the Fig. 9 lines 1 mm above and below p̄."""
    lines = []
    cases = table1.table1_cases()
    for i, (row, mode) in enumerate(table1.table1_rows()):
        wanted = experiments is None or row.experiment in experiments
        if row.sas == "on" and mode == "on" and wanted:
            lines.append(ParetoLine(row.experiment, cases[i], row.deviation_deg))
    for v in speeds:
        for m in slopes:
            for side, name in ((1, "above"), (-1, "below")):
                slope = "∞" if math.isinf(m) else f"{m:g}"
                label = f"fig9 {v:g} m/s m={slope} {name}"
                lines.append(ParetoLine(label, fig9._fig9_case(m, side, 1, v)))
    return lines


def run_pareto(
    out_dir: Path,
    budgets: Sequence[float] = BUDGETS,
    speeds: Sequence[float] = fig9.FIG9_SPEEDS,
    slopes: Sequence[float] = fig9.FIG9_SLOPES,
    jobs: int = 2,
    progress: bool = True,
    experiments: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Every line at every budget, and TOPP-RA once a line; writes pareto.csv and pareto.md.

    ``experiments``: only these Table I rows (None: all twelve SAS rows).
    """
    lines = pareto_lines(speeds, slopes, experiments)
    runs = [
        dataclasses.replace(line.case, sas="on", time_scaling=True, max_deviation_deg=b)
        for line in lines
        for b in budgets
    ]
    rows = scan.parallel_map(scan.run_case, runs, "paper-test1", BRANCH, jobs, progress, "run")
    topp = scan.parallel_map(
        hybrid_results.topp_case,
        [line.case for line in lines],
        "paper-test1",
        BRANCH,
        jobs,
        progress,
        "line",
    )
    table = []
    for k, line in enumerate(lines):
        record: dict[str, Any] = {"line": line.label, "paper_deg": line.paper_deg, **topp[k]}
        for j, budget in enumerate(budgets):
            row = rows[k * len(budgets) + j]
            held = row["verdict"] == "held" and bool(row["independent_ok"])
            record[f"held_{budget:g}"] = held
            record[f"lost_{budget:g}"] = row.get("time_lost_s")
            record[f"deg_{budget:g}"] = row.get("max_deviation_deg")
            record[f"verdict_{budget:g}"] = row["verdict"]
        table.append(record)
    out_dir.mkdir(parents=True, exist_ok=True)
    scan.write_csv(out_dir / "pareto.csv", table, list(table[0]))
    (out_dir / "pareto.md").write_text(markdown(table, budgets))
    return table


def _cell(record: dict[str, Any], budget: float) -> str:
    key = f"{budget:g}"
    if not record[f"held_{key}"]:
        return record[f"verdict_{key}"]
    return f"{fmt(record[f'lost_{key}'])} ({fmt(record[f'deg_{key}'], 1)}°)"


def markdown(table: Sequence[dict[str, Any]], budgets: Sequence[float]) -> str:
    """The table: per line, time lost [s] (largest |α,β,γ| [°]) at each budget, TOPP-RA's."""
    head = " | ".join(f"budget {b:g}°" for b in budgets)
    lines = [
        f"| line | paper max \\|α,β,γ\\| [°] | TOPP-RA time lost [s] | {head} |",
        "|---" * (3 + len(budgets)) + "|",
    ]
    for r in table:
        cells = " | ".join(_cell(r, b) for b in budgets)
        lines.append(
            f"| {r['line']} | {fmt(r['paper_deg'])} | {hybrid_results.topp_cell(r)} | {cells} |"
        )
    lines.append("")
    lines.extend(summary(table, budgets))
    return "\n".join(lines) + "\n"


def summary(table: Sequence[dict[str, Any]], budgets: Sequence[float]) -> list[str]:
    """Lines under the table: held counts and totals per budget, budget 0 against TOPP-RA."""
    out = []
    for b in budgets:
        key = f"{b:g}"
        held = sum(bool(r[f"held_{key}"]) for r in table)
        lost = sum(float(r[f"lost_{key}"] or 0.0) for r in table if r[f"held_{key}"])
        out.append(f"- budget {key}°: {held} of {len(table)} held, time lost {lost:.2f} s.")
    if 0.0 in budgets:
        feasible = [
            r for r in table if r.get("topp_feasible") and r["held_0"] and r["nominal_motion_s"]
        ]
        if feasible:
            ratios = [
                (r["nominal_motion_s"] + float(r["lost_0"] or 0.0)) / r["topp_duration_s"]
                for r in feasible
            ]
            out.append(
                f"- budget 0 (the time law alone) against TOPP-RA's motion time, on the"
                f" {len(feasible)} lines where TOPP-RA is feasible at 2 ms: at most"
                f" {max(ratios):.3f}×, median {sorted(ratios)[len(ratios) // 2]:.3f}×."
            )
    return out
