"""One visual style for the whole project: the same colours in Rerun and in the PNGs.

The palette is Okabe and Ito's ("Color Universal Design", 2008), told apart with every common
colour-vision deficiency. Each colour has one meaning everywhere:

- ``signal``: the quantity the robot executed (q̇, q̈, α, β, γ ...);
- ``sas``: a run with the SAS (beside another);
- ``sas_off``: a run without it;
- ``bound``: every bound, in every panel (dotted in the PNGs);
- ``om_candidate``: the Orientation Modifier's candidate Φ̂ (α̂, β̂, γ̂);
- ``nominal``: the planner's path and tool;
- ``violation``: a bound broken, a stop, an alarm.

Angles a person reads are in degrees (the deviation α, β, γ and its derivatives); joint
velocities and accelerations are in rad/s and rad/s², the units their bounds are given in.
"""

from __future__ import annotations

PALETTE_HEX = {
    "signal": "#0072B2",  # blue
    "sas": "#009E73",  # bluish green
    "sas_off": "#CC79A7",  # reddish purple
    "bound": "#000000",  # black
    "om_candidate": "#E69F00",  # orange
    "nominal": "#56B4E9",  # sky blue
    "violation": "#D55E00",  # vermillion
}


def rgb(name: str) -> list[int]:
    """The colour ``name`` of :data:`PALETTE_HEX` as [r, g, b] (0-255), for Rerun."""
    code = PALETTE_HEX[name].lstrip("#")
    return [int(code[i : i + 2], 16) for i in (0, 2, 4)]


PNG_DPI = 200  # the figures' resolution
