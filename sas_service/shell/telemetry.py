"""The telemetry sample of one SAS cycle, as the wire contract carries it."""

from __future__ import annotations

import numpy as np

from sas_base.wire import Telemetry, encode_telemetry_values
from sas_service.core.bounds import EbeStatus
from sas_service.core.cycle import SasOutput


def _codes(out: SasOutput) -> tuple[str, str, str]:
    """SAS status, LP status and LP case of a cycle, as the wire names them."""
    if out.ebe_status is EbeStatus.RELAXED:
        lp_status = "relaxed"  # the LP was solved, but only after relaxing it
    else:
        lp_status = out.lp_status.value if out.lp_status else "off"
    return out.status.value, lp_status, out.lp_case.value if out.lp_case else "off"


def _bounds(out: SasOutput) -> list[float]:
    """The 12 equivalent bounds Φ̇⁻, Φ̇⁺, Φ̈⁻, Φ̈⁺ of a cycle."""
    b = out.bounds
    return [
        *b.velocity_lower.tolist(),
        *b.velocity_upper.tolist(),
        *b.acceleration_lower.tolist(),
        *b.acceleration_upper.tolist(),
    ]


def telemetry_payload(
    out: SasOutput,
    compute_ns: int,
    s: float | None = None,
    rate: float = 1.0,
    rate_change: float = 0.0,
) -> bytes:
    """The wire payload of :func:`telemetry_of` (the same bytes), built without the message.

    The SAS service's per-tick path: a third of the cost of building the checked message and
    encoding it. ``s`` [s], ``rate`` and ``rate_change`` [1/s] are the hybrid's path clock
    (default: the tick's own time, at the nominal speed).
    """
    values = [
        *out.phi_hat.tolist(),
        *out.phi.tolist(),
        *out.phi_dot.tolist(),
        *out.phi_ddot.tolist(),
        *_bounds(out),
        float(out.q5_nominal),
        float(out.lp_objective),
        float(out.command.t if s is None else s),
        float(rate),
        float(rate_change),
    ]
    return encode_telemetry_values(
        out.command.tick,
        out.command.t,
        out.sd_alarm,
        *_codes(out),
        out.lp_iterations,
        compute_ns,
        values,
    )


def telemetry_of(
    out: SasOutput,
    compute_ns: int,
    s: float | None = None,
    rate: float = 1.0,
    rate_change: float = 0.0,
) -> Telemetry:
    """The telemetry sample of one SAS cycle (``s`` [s], ``rate``: the hybrid's path clock)."""
    sas_status, lp_status, lp_case = _codes(out)
    return Telemetry(
        tick=out.command.tick,
        t=out.command.t,
        sd_alarm=out.sd_alarm,
        sas_status=sas_status,
        lp_status=lp_status,
        lp_case=lp_case,
        lp_iterations=out.lp_iterations,
        compute_ns=compute_ns,
        phi_hat=out.phi_hat,
        phi=out.phi,
        phi_dot=out.phi_dot,
        phi_ddot=out.phi_ddot,
        bounds=np.array(_bounds(out)),
        q5_nominal=out.q5_nominal,
        lp_objective=out.lp_objective,
        s=out.command.t if s is None else s,
        rate=rate,
        rate_change=rate_change,
    )
