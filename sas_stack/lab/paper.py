"""``sas-stack paper table1|fig7``: the paper's Table I and Fig. 7 on this model, beside it.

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
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sas_stack.config import load_scenario, with_sas_mode
from sas_stack.lab import scan
from sas_stack.run.simulate import references_of

P_BAR = scan.SINGULAR_POINT
# every line starts on the IK branch whose pre-flight passes (``[robot] branch = "auto"``), as a
# user sets it: below p̄ the seed's wrist (q5 > 0) would take joint 4 past its 210° range
BRANCH = "auto"
LINES = {  # start, end [m]; the vertical 5 mm from p̄ in x, the horizontal 3.5 mm above it
    "vertical": ((0.005, 0.83, 0.90), (0.005, 0.83, 1.25)),
    "horizontal": ((0.65, 0.83, 1.0805), (-0.2, 0.83, 1.0805)),
}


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
) -> list[dict[str, Any]]:
    """Run Table I (or its rows ``experiments``) and the time-scaling baseline of their lines.

    With ``hybrid`` (``--time-scaling on``) the SAS rows also run with the hybrid, beside
    TOPP-RA's time-optimal law of the same line (:mod:`sas_stack.lab.hybrid_results`).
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
            [cases[i] for i in picked], jobs, progress, BRANCH, uniform=False
        )
        for i, columns in zip(picked, extra, strict=True):
            table[i].update(columns)
    scan.write_csv(out_dir / "table1.csv", table, _columns(table))
    (out_dir / "table1.md").write_text(markdown(table))
    return table


def _columns(table: Sequence[dict[str, Any]]) -> list[str]:
    """Every key of the rows, in first-seen order (the hybrid's only on its rows)."""
    return list(dict.fromkeys(key for row in table for key in row))


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None or value == "":
        return "—"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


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
            scaling = f"{r['time_scaling_speed']:.3f}, {_fmt(r['time_scaling_lost_s'])}"
        deviation = r["deviation_deg"] if r["sas"] != "off" else None
        lines.append(
            f"| {r['experiment']} | {r['line']} | {r['sas']} | {r['bounds']} | {r['speed']} "
            f"| {_fmt(r['paper_deviation_deg'])} | {_fmt(deviation)} | {verdict} | {scaling} |"
            + (_hybrid_cells(r) if hybrid else "")
        )
    return "\n".join(lines) + "\n"


def _hybrid_cells(row: dict[str, Any]) -> str:
    from sas_stack.lab.hybrid_results import fmt_lost, hybrid_cell

    if "hybrid_verdict" not in row:
        return " — | — | — |"
    return (
        f" {hybrid_cell(row)} | {_fmt(row['hybrid_deviation_deg'])}"
        f" | {fmt_lost(row['topp_lost_s'])} |"
    )


# ours, the paper's SAS as written, issue 10's look-ahead, the baseline, none
FIG7_MODES = ("on", "paper", "preview", "csas", "off")
PAPER_FIG7_PRECLUDED = {0.4: (1.065, 1.092), 0.1: None}  # [m]; None: p̄ "can even be crossed"


def precluded(rows: Sequence[dict[str, Any]]) -> list[tuple[float, float]]:
    """The maximal runs of consecutive heights [m] that did not hold, in order."""
    runs: list[tuple[float, float]] = []
    for row in sorted(rows, key=lambda r: r["z"]):
        if row["held"]:
            continue
        if runs and row["z"] - runs[-1][1] < row["step"] * 1.5:
            runs[-1] = (runs[-1][0], row["z"])
        else:
            runs.append((row["z"], row["z"]))
    return runs


def run_fig7(
    out_dir: Path,
    speeds: Sequence[float] = (0.4, 0.1),
    z_range: tuple[float, float, float] = (1.05, 1.12, 0.001),
    jobs: int = 2,
    progress: bool = True,
) -> dict[str, Any]:
    """Scan the Fig. 7 heights at ``speeds``, SAS on and off; write CSV, PNG and markdown."""
    z_min, z_max, step = z_range
    n = int(round((z_max - z_min) / step)) + 1
    heights = [round(z_min + i * step, 9) for i in range(n)]
    out_dir.mkdir(parents=True, exist_ok=True)
    cases = scan.fig7_cases(heights, speeds, ["paper"], list(FIG7_MODES))
    rows = scan.run_scan(
        cases, out_dir / "fig7_runs.csv", branch=BRANCH, jobs=jobs, progress=progress
    )
    results: dict[str, Any] = {}
    table = []
    for speed in speeds:
        for mode in FIG7_MODES:
            picked = [
                {
                    "z": float(row["start"].split()[2]),
                    "held": row["verdict"] == "held" and bool(row["independent_ok"]),
                    "step": step,
                    "deviation_deg": row.get("max_deviation_deg"),
                }
                for row in rows
                if row["speed"] == speed and row["sas"] == mode
            ]
            bands = precluded(picked)
            results[f"{speed}/{mode}"] = bands
            table.append((speed, mode, bands, picked))
    (out_dir / "fig7.md").write_text(_fig7_markdown(table))
    _fig7_plot(table, out_dir / "fig7.png")
    return results


def _bands(bands: Sequence[tuple[float, float]]) -> str:
    return ", ".join(f"[{a:.3f}, {b:.3f}]" for a, b in bands) if bands else "none"


def _fig7_markdown(table) -> str:
    lines = [
        "| ‖v_T‖ [m/s] | SAS | paper: precluded z [m] | ours: precluded z [m] | held / run |",
        "|---|---|---|---|---|",
    ]
    for speed, mode, bands, picked in table:
        paper_band = PAPER_FIG7_PRECLUDED.get(speed, "—") if mode != "off" else "—"
        if paper_band is None:
            paper_text = "none (p̄ crossed)"
        elif isinstance(paper_band, tuple):
            paper_text = _bands([paper_band])
        else:
            paper_text = paper_band
        held = sum(p["held"] for p in picked)
        lines.append(
            f"| {speed} | {mode} | {paper_text} | {_bands(bands)} | {held} / {len(picked)} |"
        )
    return "\n".join(lines) + "\n"


def _fig7_plot(table, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_dev) = plt.subplots(
        2, 1, figsize=(8, 3.6 + 0.5 * len(table)), height_ratios=(0.6 + 0.5 * len(table), 3.0)
    )
    styles = {"on": "k-", "paper": "m--", "preview": "b-", "csas": "k-.", "csas-continuous": "g-."}
    for i, (speed, mode, _, picked) in enumerate(table):
        z = [p["z"] for p in picked]
        colors = ["tab:green" if p["held"] else "tab:red" for p in picked]
        ax.scatter(z, [i] * len(z), c=colors, s=12, marker="s")
        if mode in styles and speed == table[0][0]:  # the paper's Fig. 7 is at one speed
            held = [p for p in picked if p["held"] and p["deviation_deg"] is not None]
            ax_dev.plot(
                [p["z"] for p in held],
                [p["deviation_deg"] for p in held],
                styles[mode],
                marker=".",
                ms=3,
                lw=0.8,
                label=f"SAS {mode}" if not mode.startswith("csas") else f"{mode}-like",
            )
    for axis in (ax, ax_dev):
        axis.axvline(P_BAR[2], color="k", lw=0.8, ls="--")
    ax.set_yticks(range(len(table)), [f"{s} m/s, SAS {m}" for s, m, _, _ in table])
    ax.set_xlabel("z of the line [m] (green: held, red: not; dashed: p̄)")
    ax.set_title("Fig. 7 lines [0.65, 0.83, z] → [-0.2, 0.83, z], paper bounds")
    ax_dev.set_xlim(ax.get_xlim())
    ax_dev.set_xlabel(f"z of the line [m], held lines at {table[0][0]} m/s")
    ax_dev.set_ylabel("max |α, β, γ| [deg]")
    ax_dev.grid(alpha=0.3)
    ax_dev.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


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
    case = scan.ScanCase(0, "fig9", tuple(start), tuple(end), speed, "paper", sas, mm / 1e3)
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
        text += "\n" + _fig9_hybrid(out_dir, results, speeds, slopes, jobs, progress)
    (out_dir / "fig9.md").write_text(text)
    return results


def _fig9_case(slope: float, side: int, mm: int, speed: float) -> scan.ScanCase:
    start, end = fig9_line(slope, side, mm / 1e3)
    return scan.ScanCase(0, "fig9", tuple(start), tuple(end), speed, "paper", "on", mm / 1e3)


def _fig9_hybrid(out_dir, results, speeds, slopes, jobs, progress) -> str:
    """The hybrid's table of Fig. 9: time lost beside TOPP-RA and the uniform slowdown."""
    from sas_stack.lab import hybrid_results

    near = [(v, m, s) for v in speeds for m in slopes for s in (1, -1)]
    through = [(v, m) for v in speeds for m in slopes]
    cases = [_fig9_case(m, s, 1, v) for v, m, s in near]
    rows = hybrid_results.baselines(cases, jobs, progress, BRANCH)
    crossed = scan.parallel_map(
        hybrid_results.hybrid_case,
        [_fig9_case(m, 1, 0, v) for v, m in through],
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
    scan.write_csv(out_dir / "fig9_hybrid.csv", records, _columns(records))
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
                f"| {lost(up['topp_lost_s'])} / {lost(down['topp_lost_s'])} "
                f"| {lost(up['uniform_lost_s'])} / {lost(down['uniform_lost_s'])} "
                f"| {hybrid_results.hybrid_cell(centre)}, "
                f"{_fmt(centre['hybrid_deviation_deg'])} |"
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


# ------------------------------------------------------------------ Figs. 3-6
# the paper's SAS (solid), none (dashed), CSAS (dash-dot); and the look-ahead (beyond the paper)
FIG3_6_MODES = ("on", "paper", "off", "csas", "preview")
_STYLE = {"on": "k-", "paper": "m-", "off": "r--", "csas": "b-.", "preview": "g-"}
_LABEL = {
    "on": "SAS (this project)",
    "paper": "SAS (paper, as written)",
    "off": "SAS off",
    "csas": "CSAS-like",
    "preview": "SAS + issue 10 look-ahead",
}
DEVIATED_DEG = 0.05  # [deg]: |Φ| above this counts as "orientation changed"


@dataclass(frozen=True)
class Fig36Trace:
    """One run of the paper's first test, as plotted in Figs. 3-6.

    Attributes:
        mode: "on", "off" or "csas".
        verdict: The run's verdict line.
        t: Time [s], (n,).
        position: Reference tool position [m], (n, 3).
        q: Commanded joints [rad], (n, 6), every tick (SAS off: also past its violation).
        qd: Backward differences of ``q`` [rad/s], (n, 6).
        qdd: Second backward differences of ``q`` [rad/s²], (n, 6).
        phi: Deviation Φ [rad], (n, 3).
        phi_dot: Φ̇ [rad/s], (n, 3) (CSAS-like: backward differences of Φ).
        phi_ddot: Φ̈ [rad/s²], (n, 3) (CSAS-like: second backward differences).
        phi_hat: The OM's Φ̂ [rad], (n, 3) (zero for the others).
        bounds: The EBE's bounds [Φ̇⁻, Φ̇⁺, Φ̈⁻, Φ̈⁺], (n, 12) (NaN for the others).
    """

    mode: str
    verdict: str
    t: np.ndarray
    position: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    phi: np.ndarray
    phi_dot: np.ndarray
    phi_ddot: np.ndarray
    phi_hat: np.ndarray
    bounds: np.ndarray


def fig3_6_traces(scenario_name: str = "paper-test1") -> list[Fig36Trace]:
    """Run the paper's first test with the SAS, without it and with the CSAS-like baseline.

    Every tick is kept (``stop_on_violation=False``), as the paper's dashed SAS-off curves
    go past the bounds; the verdicts are the controller's, at the first failing command.
    """
    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel
    from sas_stack.lab.csas import backward_differences

    scenario = dataclasses.replace(load_scenario(scenario_name), branch=BRANCH)
    model = RobotModel(urdf_path())
    dt = scenario.params.dt
    traces = []
    for mode in FIG3_6_MODES:
        rows, result = _fig3_6_run(mode, scenario, model)
        chosen = result.preflight.chosen or result.preflight.configured
        q = np.array([r[2] for r in rows])
        qd, qdd = backward_differences(q, chosen.q_start, dt)
        phi = np.array([r[3] for r in rows])
        if mode == "csas":
            phi_dot, phi_ddot = backward_differences(phi, np.zeros(3), dt)
            phi_hat = np.zeros_like(phi)
            bounds = np.full((len(rows), 12), np.nan)
        else:
            phi_dot = np.array([r[4].phi_dot for r in rows])
            phi_ddot = np.array([r[4].phi_ddot for r in rows])
            phi_hat = np.array([r[4].phi_hat for r in rows])
            bounds = np.array([r[5] for r in rows])
        traces.append(
            Fig36Trace(
                mode,
                result.verdict.line(),
                np.array([r[0] for r in rows]),
                np.array([r[1] for r in rows]),
                q,
                qd,
                qdd,
                phi,
                phi_dot,
                phi_ddot,
                phi_hat,
                bounds,
            )
        )
    return traces


def _fig3_6_run(mode: str, scenario, model) -> tuple[list[tuple], Any]:
    """Every tick of one Figs. 3-6 run: (t, position, q, Φ, SAS output, EBE box) rows."""
    from sas_stack.lab.csas import simulate_csas
    from sas_stack.run.simulate import simulate

    rows: list[tuple] = []
    if mode == "csas":

        def keep_csas(ref, cmd, phi) -> None:
            rows.append((ref.t, ref.position_tool_in_base, cmd.q, phi, None, None))

        return rows, simulate_csas(scenario, model, [keep_csas], stop_on_violation=False)

    def keep(ref, out) -> None:
        b = out.bounds
        box = np.concatenate(
            [b.velocity_lower, b.velocity_upper, b.acceleration_lower, b.acceleration_upper]
        )
        rows.append((ref.t, ref.position_tool_in_base, out.command.q, out.phi, out, box))

    scenario = with_sas_mode(scenario, mode)
    result = simulate(
        scenario, model, sas_enabled=mode != "off", observers=[keep], stop_on_violation=False
    )
    return rows, result


def fig3_6_summary(trace: Fig36Trace) -> dict[str, Any]:
    """The figures' numbers for one trace: peak joint rates, deviations, when it deviates."""
    deviated = np.degrees(np.abs(trace.phi).max(axis=1)) > DEVIATED_DEG
    distance = np.linalg.norm(trace.position - P_BAR, axis=1)
    first = int(np.argmax(deviated)) if deviated.any() else None
    return {
        "mode": trace.mode,
        "verdict": trace.verdict,
        "max_qd4": float(np.abs(trace.qd[:, 3]).max()),
        "max_qdd4": float(np.abs(trace.qdd[:, 3]).max()),
        "max_qd6": float(np.abs(trace.qd[:, 5]).max()),
        "max_qdd6": float(np.abs(trace.qdd[:, 5]).max()),
        "max_alpha_deg": float(np.degrees(np.abs(trace.phi[:, 0]).max())),
        "max_beta_deg": float(np.degrees(np.abs(trace.phi[:, 1]).max())),
        "max_gamma_deg": float(np.degrees(np.abs(trace.phi[:, 2]).max())),
        "deviated_s": float(deviated.sum() * (trace.t[1] - trace.t[0]))
        if len(trace.t) > 1
        else 0.0,
        "deviates_from_mm": None if first is None else float(1e3 * distance[first]),
    }


def run_fig3_6(out_dir: Path, scenario_name: str = "paper-test1") -> list[dict[str, Any]]:
    """Figs. 3-6 of the paper's first test: CSV, PNGs and a markdown table in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    traces = fig3_6_traces(scenario_name)
    bounds = load_scenario(scenario_name).params.joint_bounds
    rows = []
    for tr in traces:
        for k in range(len(tr.t)):
            row = {"mode": tr.mode, "t": tr.t[k]}
            row.update(zip(("x", "y", "z"), tr.position[k].tolist(), strict=True))
            row.update({f"q{j + 1}": tr.q[k, j] for j in range(6)})
            for j in (4, 6):
                row[f"qd{j}"], row[f"qdd{j}"] = tr.qd[k, j - 1], tr.qdd[k, j - 1]
            for i, name in enumerate(("alpha", "beta", "gamma")):
                row[name], row[f"{name}_hat"] = tr.phi[k, i], tr.phi_hat[k, i]
                row[f"d{name}"], row[f"dd{name}"] = tr.phi_dot[k, i], tr.phi_ddot[k, i]
                row[f"d{name}_min"], row[f"d{name}_max"] = tr.bounds[k, i], tr.bounds[k, 3 + i]
                row[f"dd{name}_min"], row[f"dd{name}_max"] = (
                    tr.bounds[k, 6 + i],
                    tr.bounds[k, 9 + i],
                )
            rows.append(row)
    scan.write_csv(out_dir / "fig3_6.csv", rows, list(rows[0]))
    summaries = [fig3_6_summary(tr) for tr in traces]
    (out_dir / "fig3_6.md").write_text(_fig3_6_markdown(summaries, bounds))
    _fig3_plot(traces, bounds, out_dir)
    _fig4_6_plot(traces, out_dir)
    return summaries


_PAPER_FIG3_6 = {
    "on": "(beyond the paper: its SAS with the look-ahead)",
    "paper": "feasible; γ = 0 throughout; deviation only near p̄",
    "off": "joint 4 (and 6) velocity and acceleration bounds violated",
    "csas": "lower joint rates, but the orientation changed far from p̄, more and for longer",
    "preview": "(beyond the paper: issue 10's look-ahead)",
}


def _fig3_6_markdown(summaries: Sequence[dict[str, Any]], bounds) -> str:
    lines = [
        f"Bounds: ±{bounds.qd_upper[3]:g} rad/s, ±{bounds.qdd_upper[3]:g} rad/s²; joint rates are "
        "backward differences of the commanded q.",
        "",
        "| run | paper (Section VI, Figs. 3-6) | verdict | max \\|q̇4\\| [rad/s] "
        "| max \\|q̈4\\| [rad/s²] | max \\|q̇6\\| | max \\|q̈6\\| | max \\|α\\|, \\|β\\|, \\|γ\\| [°] "
        "| deviated for [s] | deviates from [mm from p̄] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        start = "—" if s["deviates_from_mm"] is None else f"{s['deviates_from_mm']:.0f}"
        lines.append(
            f"| {_LABEL[s['mode']]} | {_PAPER_FIG3_6[s['mode']]} | {s['verdict']} "
            f"| {s['max_qd4']:.2f} | {s['max_qdd4']:.1f} | {s['max_qd6']:.2f} "
            f"| {s['max_qdd6']:.1f} | {s['max_alpha_deg']:.2f}, {s['max_beta_deg']:.2f}, "
            f"{s['max_gamma_deg']:.2f} | {s['deviated_s']:.2f} | {start} |"
        )
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _fig3_plot(traces: Sequence[Fig36Trace], bounds, out_dir: Path) -> None:
    plt = _pyplot()
    for joint in (4, 6):
        j = joint - 1
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for ax, values, hi, unit in (
            (axes[0], "qd", bounds.qd_upper[j], "rad/s"),
            (axes[1], "qdd", bounds.qdd_upper[j], "rad/s²"),
        ):
            for tr in traces:
                ax.plot(
                    tr.t, getattr(tr, values)[:, j], _STYLE[tr.mode], lw=1.0, label=_LABEL[tr.mode]
                )
            ax.axhline(hi, color="grey", ls=":", lw=1.0)
            ax.axhline(-hi, color="grey", ls=":", lw=1.0)
            ax.set_ylim(-2.5 * hi, 2.5 * hi)  # SAS off leaves the plot: clipped at 2.5x
            ax.set_ylabel(f"{values}{joint} [{unit}]")
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[0].set_title(f"Fig. 3: joint {joint}, paper test 1 (dotted: bounds)")
        axes[1].set_xlabel("t [s]")
        fig.tight_layout()
        fig.savefig(out_dir / f"fig3_joint{joint}.png", dpi=110)
        plt.close(fig)


def _fig4_6_plot(traces: Sequence[Fig36Trace], out_dir: Path) -> None:
    plt = _pyplot()
    shown = [tr for tr in traces if tr.mode != "off"]  # SAS off does not deviate
    for number, (i, name) in zip((4, 5, 6), enumerate(("alpha", "beta", "gamma")), strict=True):
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        for tr in shown:
            axes[0].plot(
                tr.t, np.degrees(tr.phi[:, i]), _STYLE[tr.mode], lw=1.0, label=_LABEL[tr.mode]
            )
            axes[1].plot(tr.t, tr.phi_dot[:, i], _STYLE[tr.mode], lw=1.0)
            axes[2].plot(tr.t, tr.phi_ddot[:, i], _STYLE[tr.mode], lw=1.0)
            if tr.mode == "on":
                axes[0].plot(
                    tr.t, np.degrees(tr.phi_hat[:, i]), "k--", lw=0.6, label="OM's Φ̂ (SAS)"
                )
                for ax, lo in ((axes[1], 0), (axes[2], 6)):
                    ax.plot(tr.t, tr.bounds[:, lo + i], color="grey", ls=":", lw=1.0)
                    ax.plot(tr.t, tr.bounds[:, lo + 3 + i], color="grey", ls=":", lw=1.0)
        axes[0].set_ylabel(f"{name} [deg]")
        axes[1].set_ylabel(f"d{name} [rad/s]")
        axes[2].set_ylabel(f"dd{name} [rad/s²]")
        for ax in axes:
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", fontsize=8)
        axes[0].set_title(f"Fig. {number}: {name}, its derivatives and the EBE's bounds (dotted)")
        axes[2].set_xlabel("t [s]")
        fig.tight_layout()
        fig.savefig(out_dir / f"fig{number}_{name}.png", dpi=110)
        plt.close(fig)


# ------------------------------------------------------------------ docs/results.md
FIGURES = {  # the PNGs each command writes, linked from its block of the results file
    "table1": (),
    "fig3-6": ("fig3_joint4", "fig4_alpha", "fig5_beta", "fig6_gamma"),
    "fig7": ("fig7",),
    "fig9": (),
}


def update_results(results: Path, what: str, out_dir: Path) -> None:
    """Put ``what``'s markdown (and PNGs) from ``out_dir`` into ``results`` between its markers.

    The block between ``<!-- sas-stack paper WHAT -->`` and ``<!-- end WHAT -->`` is replaced;
    the PNGs are copied to ``figures/`` beside ``results`` and linked under the table.

    Raises:
        ValueError: ``results`` has no such markers (one line, for the CLI's exit code 2).
    """
    import shutil

    begin, end = f"<!-- sas-stack paper {what} -->", f"<!-- end {what} -->"
    text = results.read_text()
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{results}: needs one '{begin}' ... '{end}' block for paper {what}")
    name = "fig3_6" if what == "fig3-6" else what
    block = (out_dir / f"{name}.md").read_text()
    figures = results.parent / "figures"
    for png in FIGURES[what]:
        figures.mkdir(exist_ok=True)
        shutil.copyfile(out_dir / f"{png}.png", figures / f"{png}.png")
        block += f"\n![{png}](figures/{png}.png)\n"
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    results.write_text(f"{head}{begin}\n{block}{end}{tail}")
