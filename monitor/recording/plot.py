"""Figures of a trace in the paper's style (Figs. 3-6), for people who won't open a viewer.

- ``fig3_joint4``, ``fig3_joint6``: joint velocity and acceleration with their bounds;
- ``fig4_alpha``, ``fig5_beta``, ``fig6_gamma``: the deviation with the OM's candidate, its
  first and second derivatives with the equivalent bounds, all in degrees;
- ``path_clock`` (a trace with the hybrid's columns): the path speed ṡ and the time lost.

One style (:mod:`sas_base.style`): the executed signal, dotted black bounds, the OM's candidate,
and a stopped run's stop marked where it happened (a vertical line in every figure, and the
refused command's value as a labelled point on its joint's panel). PNG at 200 dpi, or SVG/PDF.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
matplotlib.rcParams["svg.fonttype"] = "none"  # SVG labels stay text (searchable, editable)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sas_base.joint_bounds import JointBounds  # noqa: E402
from sas_base.style import PALETTE_HEX, PNG_DPI  # noqa: E402

FORMATS = ("png", "svg", "pdf")
GREEK = {"alpha": "α", "beta": "β", "gamma": "γ"}
DOT = "\u0307"  # combining dot above: q̇
DOTS = "\u0308"  # combining diaeresis: q̈
HAT = "\u0302"  # combining circumflex: α̂


def _bounds(ax, t, lo, hi, label: str | None = "bounds") -> None:
    bound = PALETTE_HEX["bound"]
    if np.ndim(lo) == 0:
        ax.axhline(lo, color=bound, ls=":", lw=1.0, label=label)
        ax.axhline(hi, color=bound, ls=":", lw=1.0)
    else:
        ax.plot(t, lo, color=bound, ls=":", lw=1.0, label=label)
        ax.plot(t, hi, color=bound, ls=":", lw=1.0)


def _mark_stop(axes, stop: dict | None, dt: float, point_on=None) -> None:
    """The stop's tick on every axis; the refused value on ``point_on`` (an axis), labelled."""
    if not stop or not isinstance(stop.get("tick"), int):
        return
    t_stop = stop["tick"] * dt
    for ax in axes:
        ax.axvline(t_stop, color=PALETTE_HEX["violation"], lw=1.0, ls="--")
    value = stop.get("value")
    if point_on is not None and isinstance(value, int | float):
        point_on.plot([t_stop], [value], "o", color=PALETTE_HEX["violation"], ms=6)
        point_on.annotate(
            f" stop: {value:+.1f} at tick {stop['tick']}",
            (t_stop, value),
            color=PALETTE_HEX["violation"],
            fontsize=8,
            ha="right",
            va="bottom",
        )


def _save(fig, out: Path, name: str, fmt: str) -> Path:
    path = out / f"{name}.{fmt}"
    fig.tight_layout()
    fig.savefig(path, dpi=PNG_DPI)
    plt.close(fig)
    return path


def plot_trace(
    columns: dict[str, np.ndarray],
    bounds: JointBounds,
    out: Path,
    title: str = "",
    stop: dict | None = None,
    fmt: str = "png",
) -> list[Path]:
    """Write the figures into ``out``; returns their paths.

    Args:
        columns: The trace (:func:`sas_base.trace.read_trace`).
        bounds: The run's joint bounds.
        out: The folder (created).
        title: Added to each figure's title.
        stop: The controller's stop (``summary.json``'s ``controller_stop``), if any.
        fmt: ``png``, ``svg`` or ``pdf``.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format: {fmt!r}, allowed: {list(FORMATS)}")
    out.mkdir(parents=True, exist_ok=True)
    t = columns["t"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.002
    written = []
    for joint in (4, 6):
        fig = _joint_figure(columns, bounds, joint, title, stop, dt)
        written.append(_save(fig, out, f"fig3_joint{joint}", fmt))
    for number, axis in ((4, "alpha"), (5, "beta"), (6, "gamma")):
        fig = _deviation_figure(columns, number, axis, title, stop, dt)
        written.append(_save(fig, out, f"fig{number}_{axis}", fmt))
    if "rate" in columns and "s" in columns:
        written.append(_save(_clock_figure(columns, title, stop, dt), out, "path_clock", fmt))
    return written


def _joint_figure(columns, bounds: JointBounds, joint: int, title: str, stop, dt: float):
    """Fig. 3: a joint's executed velocity and acceleration against their bounds."""
    t, signal = columns["t"], PALETTE_HEX["signal"]
    fig, (ax_v, ax_a) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    j = joint - 1
    point_on = None
    for ax, name, label, lo, hi, unit, quantity in (
        (
            ax_v,
            f"qd{joint}",
            f"q{DOT}{joint}",
            bounds.qd_lower[j],
            bounds.qd_upper[j],
            "rad/s",
            "velocity",
        ),
        (
            ax_a,
            f"qdd{joint}",
            f"q{DOTS}{joint}",
            bounds.qdd_lower[j],
            bounds.qdd_upper[j],
            "rad/s²",
            "acceleration",
        ),
    ):
        ax.plot(t, columns[name], color=signal, lw=1.2, label="executed")
        _bounds(ax, t, lo, hi)
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
        if stop and stop.get("joint") == joint and stop.get("quantity") == quantity:
            point_on = ax
    _mark_stop((ax_v, ax_a), stop, dt, point_on)
    ax_v.legend(loc="upper right")
    ax_v.set_title(f"Joint {joint} {title}".strip())
    ax_a.set_xlabel("t [s]")
    return fig


def _deviation_figure(columns, number: int, axis: str, title: str, stop, dt: float):
    """Figs. 4-6: one deviation angle, the OM's candidate, its derivatives and bounds."""
    t, deg = columns["t"], np.degrees
    signal, candidate = PALETTE_HEX["signal"], PALETTE_HEX["om_candidate"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    g = GREEK[axis]
    axes[0].plot(t, deg(columns[axis]), color=signal, lw=1.2, label=g)
    axes[0].plot(
        t, deg(columns[f"{axis}_hat"]), color=candidate, ls="--", lw=0.9, label=f"{g}{HAT} (OM)"
    )
    axes[0].set_ylabel(f"{g} [deg]")
    axes[0].legend(loc="upper right")
    for ax, prefix, mark, unit in (
        (axes[1], "d", DOT, "deg/s"),
        (axes[2], "dd", DOTS, "deg/s²"),
    ):
        ax.plot(t, deg(columns[f"{prefix}{axis}"]), color=signal, lw=1.2)
        lo, hi = deg(columns[f"{prefix}{axis}_min"]), deg(columns[f"{prefix}{axis}_max"])
        _bounds(ax, t, lo, hi, label=None)
        ax.set_ylabel(f"{g}{mark} [{unit}]")
    for ax in axes:
        ax.grid(alpha=0.3)
    _mark_stop(axes, stop, dt)
    axes[0].set_title(f"Fig. {number}: {g}, its derivatives and equivalent bounds {title}".strip())
    axes[2].set_xlabel("t [s]")
    return fig


def _clock_figure(columns, title: str, stop, dt: float):
    """The hybrid's time law: the path speed ṡ and the time lost t − s."""
    t, signal = columns["t"], PALETTE_HEX["signal"]
    fig, (ax_rate, ax_lost) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax_rate.plot(t, columns["rate"], color=signal, lw=1.2)
    ax_rate.set_ylabel("ṡ (path speed / nominal)")
    ax_rate.set_ylim(0.0, 1.05)
    ax_lost.plot(t, t - columns["s"], color=signal, lw=1.2)
    ax_lost.set_ylabel("time lost t − s [s]")
    ax_lost.set_xlabel("t [s]")
    for ax in (ax_rate, ax_lost):
        ax.grid(alpha=0.3)
    _mark_stop((ax_rate, ax_lost), stop, dt)
    ax_rate.set_title(f"Hybrid: the path's time law {title}".strip())
    return fig
