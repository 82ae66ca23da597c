"""The SAS service's queryables: the SAS switch, its report, the window rules, its records.

- ``<prefix>/sas/enabled``: ``on`` or ``off`` switches the SAS (exactly these bytes); no
  payload reads it;
- ``<prefix>/sas/report``: statistics of the motion (the launcher's summary reads it);
- ``<prefix>/sas/info``: the window rules a planner must keep (docs/wire.md), at any time;
- ``<prefix>/sas/record``: this motion's references as received, or its telemetry as sent.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import zenoh

from sas_base import node, wire

if TYPE_CHECKING:
    from sas_service.shell.service import SasServiceNode

log = logging.getLogger("sas_service")
RECORD_CHUNK = 150  # payloads per answer to a record query (under 64 KiB of JSON)
DUE_WAITS_REPORTED = 20  # the earliest due waits reported by sas/report


class ServiceControl:
    """The queryables of one SAS service.

    Args:
        service: The service they switch and report on.
        session: Its Zenoh session.
        keys: The run's keys.
    """

    def __init__(self, service: SasServiceNode, session: zenoh.Session, keys: wire.Keys) -> None:
        self.service = service
        answer = node.answer_query
        self.queryables = [
            session.declare_queryable(keys.sas_enabled, lambda q: answer(q, self.enabled)),
            session.declare_queryable(
                f"{keys.prefix}/sas/report", lambda q: answer(q, self.report)
            ),
            session.declare_queryable(keys.sas_info, lambda q: answer(q, lambda _p: self.info())),
            session.declare_queryable(keys.sas_record, lambda q: answer(q, self.record)),
        ]

    def enabled(self, payload: bytes) -> dict:
        """``on`` or ``off`` switches the SAS (exactly these bytes); no payload reads it."""
        cycle = self.service.cycle
        if payload in (b"on", b"off"):
            cycle.enabled = payload == b"on"
            log.info("SAS switched %s", payload.decode())
        elif payload:
            shown = payload[:40].decode(errors="replace")
            return {"ok": False, "error": f"expected 'on' or 'off', got {shown!r}"}
        return {"ok": True, "enabled": cycle.enabled}

    def record(self, payload: bytes) -> dict:
        """This motion's ``references`` (as received, first of each tick) or ``telemetry``."""
        request = wire.decode_json(payload) if payload else {}
        if isinstance(request, wire.Rejection):
            return {"ok": False, "error": request.reason}
        s = self.service
        records = {"references": s.references.received, "telemetry": s.sent_telemetry}
        return node.record_answer(records, request, RECORD_CHUNK)

    def info(self) -> dict:
        """The window rules a planner must keep (``<prefix>/sas/info``), at any time."""
        s = self.service
        modifier = s.cycle.params.modifier
        ahead = s.link.ahead()
        return {
            "ok": True,
            "contract": wire.VERSION,
            "dt": s.cycle.params.dt,
            "link": s.link.name,
            "lead_ticks": ahead,
            "preview_ticks": max(modifier.preview, default=0),
            "reference_timeout_s": s.reference_timeout,
            "window": {
                "min_ticks": 1 + max(modifier.preview, default=0),
                "best_ticks": ahead + 1 + max(modifier.preview, default=0) + self._plan_ticks(),
                "max_ticks": None,
                "counted_from": "the tick of the latest robot STATE",
            },
            "enabled": s.cycle.enabled,
            "time_scaling": self._time_scaling(),
        }

    def _plan_ticks(self) -> int:
        """How far the hybrid plans ahead of the commands it releases (0: off)."""
        hybrid = self.service.cycle.params.time_scaling
        return hybrid.plan_ticks if hybrid.enabled else 0

    def _time_scaling(self) -> dict:
        """The hybrid's part of ``sas/info``: whether it is on, and the reference cursor."""
        hybrid = self.service.cycle.params.time_scaling
        runner = self.service.runner
        clock = runner.playback.clock if runner is not None else None
        return {
            "enabled": hybrid.enabled,
            "plan_ticks": self._plan_ticks(),
            "max_deviation_deg": hybrid.max_deviation_deg,
            # the oldest reference tick the SAS still needs: a planner's window counts from
            # it when the hybrid plays the path slower than the robot's tick
            "reference_cursor": runner.oldest_kept if runner is not None else 0,
            "s_ticks": clock.s if clock is not None else 0.0,
            "rate": clock.rate if clock is not None else 1.0,
        }

    def report(self, _payload: bytes) -> dict:
        """The motion's statistics (``<prefix>/sas/report``)."""
        s = self.service
        window = s.references
        return {
            "ok": True,
            "enabled": s.cycle.enabled,
            "cycles": s.cycles,
            "rejected_payloads": s.rejected,
            "late_references": s.late_references,
            "duplicate_references": window.duplicates,
            "far_references": window.far,
            "reference_faults": len(window.intake.faults),
            "due_waits": sum(window.due_waits.values()),
            "due_wait_ticks": sorted(window.due_waits)[:DUE_WAITS_REPORTED],
            "link": s.link.name,
            "lead_ticks": s.lead if s.link.name == "lead" else 0,
            "epoch": s.epoch,
            "alarm_counts": dict(s.alarm_pub.counts),
            "halt": s.halt,
            "rejoin": s.link.rejoin_report(),
        }
