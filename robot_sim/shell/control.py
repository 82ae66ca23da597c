"""The robot's control and info queryables: the operator's reset, start, halt, report, record.

``<prefix>/robot/control`` takes ``{"op": ...}`` (docs/wire.md, "Control"); ``robot/info``
answers dt, bounds, ranges and the link's rules at any time. Both are answered in Zenoh's
thread: the fixed part of the info is built once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import zenoh

from robot_sim.core.controller import FIRST_COMMAND_TOLERANCE
from sas_base import node, wire
from sas_base.stats import low_percentiles_us, percentiles_us
from sas_base.wire import RobotStatus

if TYPE_CHECKING:
    from robot_sim.shell.robot import RobotSimNode

RECORD_CHUNK = 250  # payloads per answer to {"op": "record"} (under 64 KiB of JSON)


class RobotControl:
    """The control and info queryables of one robot node.

    Args:
        robot: The node whose motion they start, halt and report.
        session: Its Zenoh session.
        keys: The run's keys.
    """

    def __init__(self, robot: RobotSimNode, session: zenoh.Session, keys: wire.Keys) -> None:
        self.robot = robot
        self._info: dict | None = None  # the fixed part of robot/info's answer
        self.queryable = session.declare_queryable(keys.robot_control, self.on_control)
        self.info_queryable = session.declare_queryable(keys.robot_info, self.on_info)

    def on_control(self, query: zenoh.Query) -> None:
        """Zenoh's callback of ``robot/control``."""
        node.answer_query(query, self.control)

    def on_info(self, query: zenoh.Query) -> None:
        """Zenoh's callback of ``robot/info``."""
        node.answer_query(query, lambda _payload: self.info())

    def info(self) -> dict:
        """What a planner or SAS needs to know before it starts (``<prefix>/robot/info``).

        It is answered in Zenoh's thread, holding the GIL against the control loop (a planner
        asks every 50 ms for the tick): the fixed part is built once.
        """
        if self._info is None:
            self._info = self._fixed_info()
        return {
            "ok": True,
            "contract": wire.VERSION,
            "dt": self.robot.dt,
            "rate_hz": 1.0 / self.robot.dt,
            "timing": self.robot.timing,
            "status": self.robot.status.name.lower(),
            "tick": self.robot.tick,  # the current tick (0 before start): a planner follows it
            "epoch": self.robot.epoch,
            **self._info,
        }

    def _fixed_info(self) -> dict:
        limits = self.robot.checker.limits
        return {
            "joint_ranges": {"lower": limits.q_lower.tolist(), "upper": limits.q_upper.tolist()},
            "velocity_bounds": {
                "lower": limits.qd_lower.tolist(),
                "upper": limits.qd_upper.tolist(),
            },
            "acceleration_bounds": {
                "lower": limits.qdd_lower.tolist(),
                "upper": limits.qdd_upper.tolist(),
            },
            "queue_ticks": self.robot.queue,
            "deadline_policy": {
                "name": self.robot.policy.name,
                "extrapolation": self.robot.policy.extrapolation,
                "max_consecutive": self.robot.policy.max_consecutive,
                "max_total": self.robot.policy.max_total,
                "max_gap_s": self.robot.policy.max_gap,
                "description": self.robot.policy.describe(self.robot.dt),
            },
            "lockstep_timeout_s": self.robot.lockstep_timeout,
            "first_command_tolerance_rad": FIRST_COMMAND_TOLERANCE,
            "frames": {
                "base": "base_link of config/smart_six.urdf (z up, joint 1 axis)",
                "tool": "tool (the fixed tool link of the URDF)",
                "rotation": "oRtool: columns are the tool axes in the base frame, row-major",
            },
        }

    def control(self, payload: bytes) -> dict:
        """The answer to one request: reset, start, halt, report or record."""
        request = wire.decode_json(payload)
        if isinstance(request, wire.Rejection):
            return {"ok": False, "error": request.reason}
        op = request.get("op")
        if op == "reset":
            raw = request.get("q")
            if not (
                isinstance(raw, list)
                and len(raw) == 6
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in raw)
                and all(np.isfinite(raw))
            ):
                return {"ok": False, "error": "reset: need 'q' with 6 finite values"}
            q = np.array(raw, dtype=float)
            lower, upper = self.robot.checker.limits.q_lower, self.robot.checker.limits.q_upper
            if np.any(q < lower) or np.any(q > upper):
                return {"ok": False, "error": "reset: 'q' outside the joint ranges"}
            if self.robot.started.is_set() and self.robot.status is RobotStatus.RUNNING:
                return {"ok": False, "error": "reset: robot is moving"}
            self.robot.reset(q)
            return {"ok": True, "epoch": self.robot.epoch}
        if op == "start":
            if self.robot.status is RobotStatus.READY:
                self.robot.started.set()
                return {"ok": True}
            return {"ok": False, "error": f"start: status is {self.robot.status.name}"}
        if op == "report":
            return {"ok": True, **self.report()}
        if op == "record":
            return self._record(request)
        if op == "halt":
            reason = request.get("reason", "halt requested")
            if not isinstance(reason, str):
                return {"ok": False, "error": "halt: 'reason' must be a string"}
            moving = self.robot.started.is_set() and self.robot.status in (
                RobotStatus.READY,
                RobotStatus.RUNNING,
            )
            if moving:
                self.robot.request_halt(reason[:200])  # brakes at the next tick, keeps answering
            return {"ok": True, "halting": moving, "status": self.robot.status.name.lower()}
        return {
            "ok": False,
            "error": f"unknown op {str(op)[:40]!r} (reset, start, halt, report, record)",
        }

    def _record(self, request: dict) -> dict:
        """This motion's record: accepted ``commands`` (default) or published ``states``."""
        records = {"commands": self.robot.executed, "states": self.robot.states.published}
        answer = node.record_answer(records, request, RECORD_CHUNK)
        if answer.get("ok") and request.get("what", "commands") == "commands":
            answer["commands"] = answer.pop("payloads")  # its name in contract version 2
        return answer

    def report(self) -> dict:
        """Run statistics for the launcher's summary (``{"op": "report"}``)."""
        robot = self.robot
        return {
            "status": robot.status.name.lower(),
            "tick": robot.tick,
            "stop_reason": robot.stop_reason.as_dict() if robot.stop_reason else None,
            "deadline_misses": robot.deadlines.total,
            "injected_stall": list(robot.stall) if robot.stall else None,
            "stalled_commands": robot.stalled,
            "stale_plans_dropped": robot.stale_dropped,
            "missed_ticks": list(robot.missed_ticks),
            "last_command_tick": robot.last_command_tick,
            "dt": robot.dt,
            "commands_received": robot.commands.received,
            "rejected_payloads": robot.commands.rejected,
            "stale_commands": robot.commands.stale,
            "epoch": robot.epoch,
            "alarm_counts": dict(robot.alarm_pub.counts),
            "latency_us": percentiles_us(robot.latencies_ns),
            "deadline_policy": robot.policy.name,
            "queue_ticks": robot.queue,
            "early_commands": robot.commands.early,
            "overruns": robot.states.overruns,
            "lateness_us": percentiles_us(robot.states.lateness_ns),
            "slack_us": low_percentiles_us(robot.slack_ns),
        }
