"""``sas-stack paper table1``: the paper's Table I on this model, beside it.

Table I (Section VII) runs two lines in the plane y = 0.83 m near the wrist singular point
p̄ = [0, 0.83, 1.077] m: a vertical one 5 mm from p̄ and a horizontal one 3.5 mm from it, SAS off
at low speed and SAS on at three speeds with the bound sets B1 and B2. Here each case runs in
the in-process core (the same code as ``sas-stack run``), is judged by the controller's checks
and verified independently from its commanded q (:func:`sas_stack.lab.scan.verify_commands`).

Fig. 7 (Section VI) runs the lines [0.65, 0.83, z] → [−0.2, 0.83, z] for z in [1.05, 1.12] m;
at 0.4 m/s the paper reports z in [1.065, 1.092] still precluded, and p̄ crossed at 0.1 m/s.
``fig7`` scans the heights (1 mm steps by default) with the SAS on and off, with the paper's
bounds, and reports the precluded heights per speed.

Baseline of ``table1``: **time scaling**, the path and orientation kept and the time law
slowed just enough for the bounds to hold with the SAS off (what KUKA, Doosan's
``DR_VAR_VEL`` and MoveIt Servo do). Its speed is found by bisection over SAS-off runs of the
same line and bound set; the table gives the time it loses against the case's speed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sas_stack.config import load_scenario
from sas_stack.lab import scan
from sas_stack.lab.paper import BRANCH, LINES, columns, fmt
from sas_stack.run.simulate import references_of


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table I.

    Attributes:
        experiment: The paper's label ("3-B1", ...).
        line: "vertical" or "horizontal".
        sas: "on" or "off".
        bounds: Bound set (the SAS-off experiments name none: B1 is used here).
        speed: ‖v_T‖ [m/s].
        error_1e4_m: The paper's measured max path tracking error [1e-4 m].
        deviation_deg: The paper's max |α, β, γ| [deg] (None with the SAS off).
    """

    experiment: str
    line: str
    sas: str
    bounds: str
    speed: float
    error_1e4_m: float
    deviation_deg: float | None


PAPER_TABLE1 = [
    PaperRow("1", "vertical", "off", "B1", 0.07, 1.31, None),
    PaperRow("2", "vertical", "off", "B1", 0.1, 2.76, None),
    PaperRow("3-B1", "vertical", "on", "B1", 0.1, 2.99, 1.04),
    PaperRow("3-B2", "vertical", "on", "B2", 0.1, 1.93, 1.04),
    PaperRow("4-B1", "vertical", "on", "B1", 0.2, 6.28, 3.00),
    PaperRow("4-B2", "vertical", "on", "B2", 0.2, 5.26, 2.99),
    PaperRow("5-B1", "vertical", "on", "B1", 0.4, 15.9, 6.58),
    PaperRow("5-B2", "vertical", "on", "B2", 0.4, 10.5, 6.22),
    PaperRow("7", "horizontal", "off", "B1", 0.02, 1.32, None),
    PaperRow("8", "horizontal", "off", "B1", 0.03, 1.93, None),
    PaperRow("9-B1", "horizontal", "on", "B1", 0.03, 4.65, 0.391),
    PaperRow("9-B2", "horizontal", "on", "B2", 0.03, 5.28, 0.391),
    PaperRow("10-B1", "horizontal", "on", "B1", 0.2, 13.5, 2.86),
    PaperRow("10-B2", "horizontal", "on", "B2", 0.2, 10.6, 3.02),
    PaperRow("11-B1", "horizontal", "on", "B1", 0.4, 21.9, 4.57),
    PaperRow("11-B2", "horizontal", "on", "B2", 0.4, 16.4, 5.07),
    # the paper's CSAS rows name no bound set: the CSAS-like baseline runs with both
    PaperRow("6-B1", "vertical", "csas", "B1", 0.4, 4.23, 15.61),
    PaperRow("6-B2", "vertical", "csas", "B2", 0.4, 4.23, 15.61),
    PaperRow("12-B1", "horizontal", "csas", "B1", 0.4, 2.54, 17.33),
    PaperRow("12-B2", "horizontal", "csas", "B2", 0.4, 2.54, 17.33),
]


# the extra modes each paper row also runs in: the look-ahead beside the paper's SAS, the
# CSAS-like baseline's other end choice beside its default (sas_stack.lab.csas)
_ALSO = {"on": ("paper", "preview"), "csas": ("csas-continuous",)}


SAS_ROW_MODES = ("on", "paper", "preview")  # the modes a SAS row of Table I runs in


_MODE_ORDER = {"paper": 0, "csas-continuous": 1, "preview": 2}


def _case(index: int, line: str, speed: float, bounds: str, sas: str) -> scan.ScanCase:
    start, end = (np.array(p) for p in LINES[line])
    return scan.ScanCase(
        index,
        f"table1-{line}",
        tuple(start.tolist()),
        tuple(end.tolist()),
        float(speed),
        bounds,
        sas,
        scan.distance_to_singular_point(start, end),
        time_scaling=False,  # the SAS alone, as the paper's; the hybrid has its own columns
    )


def table1_rows(rows: Sequence[PaperRow] = PAPER_TABLE1) -> list[tuple[PaperRow, str]]:
    """(paper row, mode) of every Table I case: each row in its own mode, then in ``_ALSO``."""
    also = [(r, mode) for r in rows for mode in _ALSO.get(r.sas, ())]
    return [(r, r.sas) for r in rows] + sorted(also, key=lambda rm: _MODE_ORDER[rm[1]])


def table1_cases(rows: Sequence[PaperRow] = PAPER_TABLE1) -> list[scan.ScanCase]:
    """One case per :func:`table1_rows` entry, in order."""
    return [
        _case(i, r.line, r.speed, r.bounds, mode) for i, (r, mode) in enumerate(table1_rows(rows))
    ]


def _held(line: str, speed: float, bounds: str) -> tuple[bool, int]:
    row = scan.run_case(_case(0, line, speed, bounds, "off"))
    return row["verdict"] == "held" and bool(row["independent_ok"]), int(row.get("cycles") or 0)


def time_scaling(job: tuple[str, str, float, float, int]) -> dict[str, Any]:
    """The fastest SAS-off speed [m/s] at which ``line`` holds ``bounds``, by bisection.

    ``job`` is (line, bounds, low, high, steps): ``low`` is assumed held, ``high`` is the
    fastest speed of interest; each step halves the bracket (in log scale) with one SAS-off
    run, so 10 steps from [0.01, 0.4] m/s find it within 0.4 %.
    """
    line, bounds, low, high, steps = job
    held, cycles = _held(line, high, bounds)
    if held:
        return {"line": line, "bounds": bounds, "speed": high, "cycles": cycles, "runs": 1}
    ok_low, low_cycles = _held(line, low, bounds)
    runs = 2
    if not ok_low:
        return {"line": line, "bounds": bounds, "speed": None, "cycles": None, "runs": runs}
    for _ in range(steps):
        mid = float(np.sqrt(low * high))  # geometric: the same relative precision at any speed
        held, cycles = _held(line, mid, bounds)
        runs += 1
        if held:
            low, low_cycles = mid, cycles
        else:
            high = mid
    return {"line": line, "bounds": bounds, "speed": low, "cycles": low_cycles, "runs": runs}


def select_rows(experiments: Sequence[str] | None) -> list[PaperRow]:
    """The Table I rows named in ``experiments`` (all when None), in the paper's order.

    Raises:
        ValueError: A name is not a row of the table (one line, with the allowed names).
    """
    if experiments is None:
        return list(PAPER_TABLE1)
    names = [r.experiment for r in PAPER_TABLE1]
    unknown = [e for e in experiments if e not in names]
    if unknown or not experiments:
        raise ValueError(f"--experiments: got {list(experiments)}, allowed: {', '.join(names)}")
    return [r for r in PAPER_TABLE1 if r.experiment in experiments]


def run_table1(
    out_dir: Path,
    jobs: int = 2,
    progress: bool = True,
    experiments: Sequence[str] | None = None,
    hybrid: bool = False,
    budget: float | None = None,
) -> list[dict[str, Any]]:
    """Run Table I (or its rows ``experiments``) and the time-scaling baseline of their lines.

    With ``hybrid`` (``--time-scaling on``) the SAS rows also run with the hybrid, beside
    TOPP-RA's time-optimal law of the same line (:mod:`sas_stack.lab.hybrid_results`), at
    the deviation budget ``budget`` [deg] (None: the configuration's).
    Writes ``table1.csv`` and ``table1.md``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    selected = select_rows(experiments)
    cases = table1_cases(selected)
    rows = scan.run_scan(
        cases, out_dir / "table1_runs.csv", branch=BRANCH, jobs=jobs, progress=progress
    )
    pairs = sorted({(r.line, r.bounds) for r in selected}, key=lambda lb: (lb[0] != "vertical", lb))
    scaling_jobs = [(line, b, 0.01, 0.4, 10) for line, b in pairs]
    results = scan.parallel_map(
        time_scaling, scaling_jobs, "paper-test1", BRANCH, jobs, progress, "line"
    )
    scaling = {(r["line"], r["bounds"]): r for r in results}
    table = []
    base_scenario = load_scenario("paper-test1")
    dt = base_scenario.params.dt
    papers = [paper for paper, _ in table1_rows(selected)]
    for paper, row, case in zip(papers, rows, cases, strict=True):
        base = scaling[(paper.line, paper.bounds)]
        # the nominal duration at the case's speed, against the time-scaled one
        nominal_ticks = len(references_of(scan.scenario_of(base_scenario, case)))
        lost = None
        if case.sas in SAS_ROW_MODES and base["cycles"]:
            lost = (base["cycles"] - nominal_ticks) * dt
        table.append(
            {
                "experiment": paper.experiment,
                "line": paper.line,
                "sas": case.sas,
                "bounds": paper.bounds,
                "speed": paper.speed,
                "paper_deviation_deg": paper.deviation_deg,
                "paper_error_1e4_m": paper.error_1e4_m,
                "verdict": row["verdict"],
                "independent_ok": row["independent_ok"],
                "deviation_deg": row.get("max_deviation_deg"),
                "message": row.get("message", ""),
                "time_scaling_speed": base["speed"],
                "time_scaling_lost_s": lost,
            }
        )
    if hybrid:
        from sas_stack.lab import hybrid_results

        picked = [i for i, row in enumerate(table) if row["sas"] == "on"]
        extra = hybrid_results.baselines(
            [dataclasses.replace(cases[i], max_deviation_deg=budget) for i in picked],
            jobs,
            progress,
            BRANCH,
            uniform=False,
        )
        for i, added in zip(picked, extra, strict=True):
            table[i].update(added)
    scan.write_csv(out_dir / "table1.csv", table, columns(table))
    (out_dir / "table1.md").write_text(markdown(table))
    return table


def markdown(table: Sequence[dict[str, Any]]) -> str:
    """Table I, paper beside this project, with the time-scaling baseline."""
    lines = [
        "| exp. | line | SAS | bounds | ‖v_T‖ [m/s] | paper max \\|α,β,γ\\| [°] | ours [°] "
        "| ours: verdict | time scaling: speed [m/s], time lost [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    hybrid = any("hybrid_verdict" in r for r in table)
    if hybrid:
        lines[0] += (
            " hybrid: verdict, time lost [s] | hybrid max \\|α,β,γ\\| [°] | TOPP-RA time lost [s] |"
        )
        lines[1] += "---|---|---|"
    for r in table:
        verdict = r["verdict"] if r["verdict"] == "held" else f"{r['verdict']}: {r['message']}"
        scaling = "—"
        if r["sas"] in SAS_ROW_MODES and r["time_scaling_speed"] is not None:
            scaling = f"{r['time_scaling_speed']:.3f}, {fmt(r['time_scaling_lost_s'])}"
        deviation = r["deviation_deg"] if r["sas"] != "off" else None
        lines.append(
            f"| {r['experiment']} | {r['line']} | {r['sas']} | {r['bounds']} | {r['speed']} "
            f"| {fmt(r['paper_deviation_deg'])} | {fmt(deviation)} | {verdict} | {scaling} |"
            + (_hybrid_cells(r) if hybrid else "")
        )
    return "\n".join(lines) + "\n"


def _hybrid_cells(row: dict[str, Any]) -> str:
    from sas_stack.lab.hybrid_results import hybrid_cell, topp_cell

    if "hybrid_verdict" not in row:
        return " — | — | — |"
    return f" {hybrid_cell(row)} | {fmt(row['hybrid_deviation_deg'])} | {topp_cell(row)} |"
