"""``sas-stack paper fig3-6``: the paper's Figs. 3-6 (its first test), traced and plotted."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sas_stack.config import load_scenario, with_sas_mode
from sas_stack.lab import scan
from sas_stack.lab.paper import BRANCH, P_BAR, pyplot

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


def _fig3_plot(traces: Sequence[Fig36Trace], bounds, out_dir: Path) -> None:
    plt = pyplot()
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
    plt = pyplot()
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
