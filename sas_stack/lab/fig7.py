"""``sas-stack paper fig7``: the paper's Fig. 7, the heights a horizontal line is precluded at.

Fig. 7 (Section VI) runs the lines [0.65, 0.83, z] → [−0.2, 0.83, z] for z in [1.05, 1.12] m;
at 0.4 m/s the paper reports z in [1.065, 1.092] still precluded, and p̄ crossed at 0.1 m/s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sas_stack.lab import scan
from sas_stack.lab.paper import BRANCH, P_BAR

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
    # the SAS alone, as the paper's (the hybrid, on by default, would hold every line)
    cases = [dataclasses.replace(case, time_scaling=False) for case in cases]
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
