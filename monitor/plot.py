"""PNG figures of a trace in the paper's style (Figs. 3-6), for people who won't open a viewer.

- ``fig3_joint4.png``, ``fig3_joint6.png``: joint velocity and acceleration with their bounds;
- ``fig4_alpha.png``, ``fig5_beta.png``, ``fig6_gamma.png``: the deviation with the OM's
  candidate, its first and second derivatives with the equivalent bounds;
- ``path_clock.png`` (a trace with the hybrid's columns): the path speed ṡ and the time lost.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sas_base.joint_bounds import JointBounds  # noqa: E402


def plot_trace(
    columns: dict[str, np.ndarray], bounds: JointBounds, out: Path, title: str = ""
) -> list[Path]:
    """Write the figures into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    t = columns["t"]
    written = []
    for joint in (4, 6):
        fig, (ax_v, ax_a) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        j = joint - 1
        for ax, name, lo, hi, unit in (
            (ax_v, f"qd{joint}", bounds.qd_lower[j], bounds.qd_upper[j], "rad/s"),
            (ax_a, f"qdd{joint}", bounds.qdd_lower[j], bounds.qdd_upper[j], "rad/s²"),
        ):
            ax.plot(t, columns[name], "k-", lw=1.2, label="commanded")
            ax.axhline(lo, color="grey", ls=":", lw=1.0, label="bounds")
            ax.axhline(hi, color="grey", ls=":", lw=1.0)
            ax.set_ylabel(f"{name} [{unit}]")
            ax.grid(alpha=0.3)
        ax_v.legend(loc="upper right")
        ax_v.set_title(f"Joint {joint} {title}".strip())
        ax_a.set_xlabel("t [s]")
        path = out / f"fig3_joint{joint}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    for number, axis in ((4, "alpha"), (5, "beta"), (6, "gamma")):
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        deg = np.degrees
        axes[0].plot(t, deg(columns[axis]), "k-", lw=1.2, label=axis)
        axes[0].plot(t, deg(columns[f"{axis}_hat"]), "b--", lw=0.8, label=f"{axis} hat (OM)")
        axes[0].set_ylabel(f"{axis} [deg]")
        axes[0].legend(loc="upper right")
        for ax, prefix, unit in ((axes[1], "d", "rad/s"), (axes[2], "dd", "rad/s²")):
            ax.plot(t, columns[f"{prefix}{axis}"], "k-", lw=1.2)
            ax.plot(t, columns[f"{prefix}{axis}_min"], color="grey", ls=":", lw=1.0)
            ax.plot(t, columns[f"{prefix}{axis}_max"], color="grey", ls=":", lw=1.0)
            ax.set_ylabel(f"{prefix}{axis} [{unit}]")
        for ax in axes:
            ax.grid(alpha=0.3)
        axes[0].set_title(
            f"Fig. {number}: {axis}, its derivatives and equivalent bounds {title}".strip()
        )
        axes[2].set_xlabel("t [s]")
        path = out / f"fig{number}_{axis}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    if "rate" in columns and "s" in columns:
        fig, (ax_rate, ax_lost) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        ax_rate.plot(t, columns["rate"], "k-", lw=1.2)
        ax_rate.set_ylabel("ṡ (path speed / nominal)")
        ax_rate.set_ylim(0.0, 1.05)
        ax_lost.plot(t, t - columns["s"], "k-", lw=1.2)
        ax_lost.set_ylabel("time lost t − s [s]")
        ax_lost.set_xlabel("t [s]")
        for ax in (ax_rate, ax_lost):
            ax.grid(alpha=0.3)
        ax_rate.set_title(f"Hybrid: the path's time law {title}".strip())
        path = out / "path_clock.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
