"""``sas-stack paper table1|fig7``: the paper's Table I and Fig. 7 on this model, beside it.

Table I (Section VII) runs two lines in the plane y = 0.83 m near the wrist singular point
p̄ = [0, 0.83, 1.077] m: a vertical one 5 mm from p̄ and a horizontal one 3.5 mm from it, SAS off
at low speed and SAS on at three speeds with the bound sets B1 and B2. Here each case runs in
the in-process core (the same code as ``sas-stack run``), is judged by the controller's checks
and verified independently from its commanded q (:func:`sas_stack.scan.verify_commands`).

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

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sas_stack import scan
from sas_stack.config import load_scenario
from sas_stack.simulate import references_of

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
]
# the paper's CSAS rows (6: vertical 0.4 m/s, 4.23e-4 m, 15.61°; 12: horizontal, 2.54e-4 m,
# 17.33°) have no counterpart here yet: the CSAS-like baseline is not modelled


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


def table1_cases(rows: Sequence[PaperRow] = PAPER_TABLE1) -> list[scan.ScanCase]:
    """One case per row of Table I, in order; then each SAS-on row with the look-ahead."""
    cases = [_case(i, r.line, r.speed, r.bounds, r.sas) for i, r in enumerate(rows)]
    for r in rows:
        if r.sas == "on":
            cases.append(_case(len(cases), r.line, r.speed, r.bounds, "preview"))
    return cases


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


def run_table1(out_dir: Path, jobs: int = 2, progress: bool = True) -> list[dict[str, Any]]:
    """Run Table I and its time-scaling baseline; write ``table1.csv`` and ``table1.md``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = scan.run_scan(
        table1_cases(), out_dir / "table1_runs.csv", branch=BRANCH, jobs=jobs, progress=progress
    )
    scaling_jobs = [(line, b, 0.01, 0.4, 10) for line in LINES for b in ("B1", "B2")]
    results = scan.parallel_map(
        time_scaling, scaling_jobs, "paper-test1", BRANCH, jobs, progress, "line"
    )
    scaling = {(r["line"], r["bounds"]): r for r in results}
    table = []
    base_scenario = load_scenario("paper-test1")
    dt = base_scenario.params.dt
    papers = [*PAPER_TABLE1, *(r for r in PAPER_TABLE1 if r.sas == "on")]
    for paper, row, case in zip(papers, rows, table1_cases(), strict=True):
        base = scaling[(paper.line, paper.bounds)]
        # the nominal duration at the case's speed, against the time-scaled one
        nominal_ticks = len(references_of(scan.scenario_of(base_scenario, case)))
        lost = None
        if case.sas != "off" and base["cycles"]:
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
    scan.write_csv(out_dir / "table1.csv", table, list(table[0]))
    (out_dir / "table1.md").write_text(markdown(table))
    return table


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
    for r in table:
        verdict = r["verdict"] if r["verdict"] == "held" else f"{r['verdict']}: {r['message']}"
        scaling = "—"
        if r["sas"] != "off" and r["time_scaling_speed"] is not None:
            scaling = f"{r['time_scaling_speed']:.3f}, {_fmt(r['time_scaling_lost_s'])}"
        deviation = r["deviation_deg"] if r["sas"] != "off" else None
        lines.append(
            f"| {r['experiment']} | {r['line']} | {r['sas']} | {r['bounds']} | {r['speed']} "
            f"| {_fmt(r['paper_deviation_deg'])} | {_fmt(deviation)} | {verdict} | {scaling} |"
        )
    return "\n".join(lines) + "\n"


FIG7_MODES = ("on", "preview", "off")  # the paper's SAS, with the look-ahead, none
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

    fig, ax = plt.subplots(figsize=(8, 0.6 + 0.5 * len(table)))
    for i, (_, _, _, picked) in enumerate(table):
        z = [p["z"] for p in picked]
        colors = ["tab:green" if p["held"] else "tab:red" for p in picked]
        ax.scatter(z, [i] * len(z), c=colors, s=12, marker="s")
    ax.axvline(P_BAR[2], color="k", lw=0.8, ls="--")
    ax.set_yticks(range(len(table)), [f"{s} m/s, SAS {m}" for s, m, _, _ in table])
    ax.set_xlabel("z of the line [m] (green: held, red: not; dashed: p̄)")
    ax.set_title("Fig. 7 lines [0.65, 0.83, z] → [-0.2, 0.83, z], paper bounds")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------ Fig. 9
FIG9_SLOPES = (0.0, -0.5, -1.0, -2.0, -4.0, math.inf, 4.0, 2.0, 1.0, 0.5)  # the paper's (1)-(10)
FIG9_SPEEDS = (0.4, 0.3, 0.2, 0.1)  # [m/s], Fig. 9 (a)-(d)
FIG9_LENGTH = 0.4  # [m] of each line, centred on its closest point to p̄
FIG9_START_MM = {"off": 80, "on": 40, "preview": 40}  # [mm] where each mode's scan starts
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
    modes: Sequence[str] = ("on", "off"),
    jobs: int = 2,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Scan Fig. 9's approaches (both sides of p̄) on ``jobs`` processes; CSV and markdown."""
    out_dir.mkdir(parents=True, exist_ok=True)
    work = [(m, s, v, mode) for v in speeds for m in slopes for s in (1, -1) for mode in modes]
    results = scan.parallel_map(
        fig9_approach, work, "paper-test1", BRANCH, jobs, progress, "approach"
    )
    scan.write_csv(out_dir / "fig9.csv", results, list(results[0]))
    (out_dir / "fig9.md").write_text(_fig9_markdown(results, speeds, slopes, modes))
    return results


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
    return "\n".join(lines) + "\n"
