"""The SAS modes a run can ask for: ``on`` (the project's best), ``paper`` and ``off``.

- ``on``: the configured SAS (``config/sas.toml``): the paper's blocks with the look-ahead,
  the sweep-rate need and continuous magnitudes (docs/sas.md, "Look-ahead").
- ``paper``: the paper's SAS as written, Sections III-V: the SD and the OM act on the current
  reference only (eqs. 5-10), with the configured constants.
- ``preview``: issue 10's look-ahead (speed-based need, whole levels), kept for comparison
  in ``sas-stack paper`` and ``scan``.
- ``off``: plain inverse kinematics of the nominal path.

The hybrid's time scaling runs with ``on`` and ``preview`` as configured; ``paper`` and ``off``
run without it unless it is asked for (``--time-scaling on``).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from sas_service.core.errors import ParameterError

if TYPE_CHECKING:  # the CLI imports this module: no numba at its start
    from sas_service.core.cycle import SasParams

SAS_MODES = ("on", "paper", "off")  # what the CLI and the node take
COMPARISON_MODES = ("preview",)  # also taken by `scan` and `paper`, for comparison
PREVIEW_TICKS = tuple(range(25, 251, 25))  # [ticks] issue 10's look-ahead horizon
BASELINES = ("paper", "off")  # the modes the hybrid is compared with: without it unless asked


def mode_params(params: SasParams, mode: str) -> SasParams:
    """``params`` as ``mode`` runs them (``on``: unchanged).

    The hybrid's time scaling (``[time_scaling] enabled``, on by default) is the project's SAS's:
    ``paper`` and ``off`` are the baselines it is compared with and run without it; a caller
    that wants it there too switches it on after this (``--time-scaling on``).

    Raises:
        ParameterError: An unknown mode (the message lists the allowed ones).
    """
    if mode == "on":
        return params
    if mode in BASELINES:
        params = dataclasses.replace(
            params, time_scaling=dataclasses.replace(params.time_scaling, enabled=False)
        )
    if mode == "off":
        return params
    if mode == "paper":
        modifier = dataclasses.replace(params.modifier, preview=())
    elif mode == "preview":
        modifier = dataclasses.replace(
            params.modifier,
            preview=PREVIEW_TICKS,
            need="speed",
            q5_margin=2.0,
            levels=4,
            continuous=False,
        )
    else:
        allowed = [*SAS_MODES, *COMPARISON_MODES]
        raise ParameterError(f"sas mode: got {mode!r}, allowed: {allowed}")
    return dataclasses.replace(params, modifier=modifier)


def enabled(mode: str) -> bool:
    """Whether ``mode`` modifies the orientation at all."""
    return mode != "off"
