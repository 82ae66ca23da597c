"""The telemetry sample of one SAS cycle, as the wire contract carries it."""

from __future__ import annotations

import numpy as np

from sas_base.wire import Telemetry
from sas_service.bounds import EbeStatus
from sas_service.sas import SasOutput


def telemetry_of(out: SasOutput, compute_ns: int) -> Telemetry:
    """The telemetry sample of one SAS cycle."""
    b = out.bounds
    if out.ebe_status is EbeStatus.RELAXED:
        lp_status = "relaxed"  # the LP was solved, but only after relaxing it
    else:
        lp_status = out.lp_status.value if out.lp_status else "off"
    return Telemetry(
        tick=out.command.tick,
        t=out.command.t,
        sd_alarm=out.sd_alarm,
        sas_status=out.status.value,
        lp_status=lp_status,
        lp_case=out.lp_case.value if out.lp_case else "off",
        lp_iterations=out.lp_iterations,
        compute_ns=compute_ns,
        phi_hat=out.phi_hat,
        phi=out.phi,
        phi_dot=out.phi_dot,
        phi_ddot=out.phi_ddot,
        bounds=np.array(
            [
                *b.velocity_lower.tolist(),
                *b.velocity_upper.tolist(),
                *b.acceleration_lower.tolist(),
                *b.acceleration_upper.tolist(),
            ]
        ),
        q5_nominal=out.q5_nominal,
        lp_objective=out.lp_objective,
    )
