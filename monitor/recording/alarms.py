"""Alarm logic of the monitor, as pure state machines fed with decoded messages.

Kinds: ``bound_violation`` (a commanded value beyond its bound), ``bound_warning`` (beyond a
fraction of it, 90 % by default), ``controller_stop``, ``communication_loss``, ``node_lost``
(a liveliness token disappeared), ``rejected_payload`` (a node or the monitor rejected a
payload), ``sas_alarm`` (the SAS raised its flag), ``sas_stop`` (the SAS started a controlled
stop; its message says why), ``forged_alarm`` (a node published an alarm it may not raise, or
in another node's name: ``sas_base.alarm_sources``) and ``monitor_behind`` (visualization
dropped). Each excursion
of a joint beyond a threshold gives one alarm, not one per tick.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sas_base.alarm_sources import FORGED, SAS_STOP_KINDS, forged_reason
from sas_base.joint_bounds import JointBounds
from sas_base.wire import MAX_TICK

REJECTED_BURST = 20  # rejected payloads alarmed one by one before rate limiting starts
SEVERITY = {
    "bound_warning": "warning",
    "monitor_behind": "warning",
    "sas_alarm": "warning",
}


# the alarms of the launcher and the nodes that are listed under their own kind (docs/wire.md,
# "Alarms"): a session that is none of the run's, a reference not there in time, a command
# that came too early or too late for the controller
NODE_ALARM_KINDS = frozenset(
    (
        "foreign_session",
        "no_reference",
        "early_command",
        "stale_command",
        "reference_beyond_window",
        "rejoin_infeasible",
    )
)


@dataclass(frozen=True)
class Alarm:
    """One alarm.

    Attributes:
        kind: See the module docstring.
        tick: Cycle of the event (-1 when unknown).
        message: One line for people.
        node: Who raised it ("monitor" for the monitor's own).
        details: Machine-readable fields (joint, value, bound, ...).
    """

    kind: str
    tick: int
    message: str
    node: str = "monitor"
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def severity(self) -> str:
        """Either "alarm" or "warning"."""
        return SEVERITY.get(self.kind, "alarm")

    def as_dict(self) -> dict[str, Any]:
        """For JSON."""
        extra = {k: v for k, v in self.details.items() if k not in ("kind", "tick", "message")}
        return {
            **extra,
            "kind": self.kind,
            "severity": self.severity,
            "tick": self.tick,
            "message": self.message,
            "node": self.node,
        }


def _argmax(values: list[float]) -> int:
    """The index of the largest value (the first NaN, as ``numpy.argmax``)."""
    best = 0
    for j, value in enumerate(values):
        if value != value:  # NaN
            return j
        if value > values[best]:
            best = j
    return best


class AlarmTracker:
    """Turns messages into alarms and keeps the counts for the end-of-run table.

    Args:
        bounds: Joint velocity and acceleration bounds.
        lower: Joint position lower limits [rad], (6,).
        upper: Joint position upper limits [rad], (6,).
        warn_fraction: Warn when a value passes this fraction of its bound.
    """

    def __init__(
        self, bounds: JointBounds, lower: np.ndarray, upper: np.ndarray, warn_fraction: float = 0.9
    ) -> None:
        if not 0.0 < warn_fraction < 1.0:
            raise ValueError(f"warn_fraction: must be in (0, 1), got {warn_fraction}")
        self.warn_fraction = warn_fraction
        self._limits = {  # as plain floats: 2,000 samples a second, six values each
            "velocity": (bounds.qd_lower.tolist(), bounds.qd_upper.tolist()),
            "acceleration": (bounds.qdd_lower.tolist(), bounds.qdd_upper.tolist()),
        }
        self._limit_arrays = {  # and as arrays, for a batch (on_commands)
            kind: (np.array(lo), np.array(hi)) for kind, (lo, hi) in self._limits.items()
        }
        self._level: dict[tuple[int, str], int] = {}  # 0 normal, 1 warned, 2 violated
        self._armed = {"velocity": False, "acceleration": False}  # some joint above warning
        self.counts: Counter[str] = Counter()
        self.first: dict[str, Alarm] = {}
        self.rejected_total = 0  # every payload the monitor rejected, alarmed or not
        self._rejected_sent = float("-inf")
        self._rejected_suppressed = 0
        self.worst_fraction = 0.0
        self.worst_joint = 0
        self.sas_alarm_active = False

    def _emit(self, alarm: Alarm) -> Alarm:
        self.counts[alarm.kind] += 1
        self.first.setdefault(alarm.kind, alarm)
        return alarm

    def on_command(
        self, tick: int, qd: np.ndarray, qdd: np.ndarray, sas_alarm: bool = False
    ) -> list[Alarm]:
        """Alarms of one command."""
        out = []
        worst, worst_joint = 0.0, 0
        for kind, array in (("velocity", qd), ("acceleration", qdd)):
            lower, upper = self._limits[kind]
            values = array.tolist()
            # the bounds are < 0 below and > 0 above (JointBounds): no division by zero
            fraction = [
                v / hi if v >= 0 else v / lo for v, lo, hi in zip(values, lower, upper, strict=True)
            ]
            j_max = _argmax(fraction)
            if fraction[j_max] > worst:
                worst, worst_joint = fraction[j_max], j_max + 1
            if fraction[j_max] < self.warn_fraction and not self._armed[kind]:
                continue  # all joints below the warning level and none to reset
            self._armed[kind] = fraction[j_max] >= self.warn_fraction
            for j in range(6):
                level = 2 if fraction[j] > 1.0 else 1 if fraction[j] >= self.warn_fraction else 0
                key = (j + 1, kind)
                if level > self._level.get(key, 0):
                    bound = float(upper[j] if values[j] >= 0 else lower[j])
                    value = float(values[j])
                    name = "bound_violation" if level == 2 else "bound_warning"
                    verb = "broke" if level == 2 else f"passed {100 * self.warn_fraction:.0f} % of"
                    out.append(
                        self._emit(
                            Alarm(
                                name,
                                tick,
                                f"joint {j + 1} {kind} {value:+.3f} {verb} bound "
                                f"{bound:+.3f} at tick {tick}",
                                details={
                                    "joint": j + 1,
                                    "quantity": kind,
                                    "value": value,
                                    "bound": bound,
                                },
                            )
                        )
                    )
                if level == 0 or level > self._level.get(key, 0):
                    self._level[key] = level
        self.worst_fraction, self.worst_joint = worst, worst_joint
        if sas_alarm and not self.sas_alarm_active:
            out.append(self._emit(Alarm("sas_alarm", tick, f"SAS alarm flag up at tick {tick}")))
        self.sas_alarm_active = sas_alarm
        return out

    def on_commands(
        self, ticks: np.ndarray, qd: np.ndarray, qdd: np.ndarray, sas_alarms: np.ndarray
    ) -> list[Alarm]:
        """Alarms of a batch of commands in tick order: :meth:`on_command` on each, in effect.

        Only the rows that can change something go through :meth:`on_command`: those with a
        joint at or beyond the warning level (or NaN), the row after each (it resets the
        levels), those where the SAS alarm flag changes, and the last (the worst joint). On
        every other row :meth:`on_command` does nothing: it is skipped.

        Args:
            ticks: Ticks of the commands, (n,).
            qd: Commanded velocities [rad/s], (n, 6).
            qdd: Commanded accelerations [rad/s²], (n, 6).
            sas_alarms: The SAS alarm flag of each command, (n,) bool.
        """
        n = len(ticks)
        if n == 0:
            return []
        must = ~(self._fractions(qd, "velocity") < self.warn_fraction).all(axis=1)
        must |= ~(self._fractions(qdd, "acceleration") < self.warn_fraction).all(axis=1)
        previous = np.concatenate([[self.sas_alarm_active], sas_alarms[:-1]])
        changed = sas_alarms != previous
        rows = must.copy()
        rows[1:] |= must[:-1]
        rows |= changed
        rows[-1] = True
        if self._armed["velocity"] or self._armed["acceleration"]:
            rows[0] = True
        out: list[Alarm] = []
        for i in np.flatnonzero(rows).tolist():
            out += self.on_command(int(ticks[i]), qd[i], qdd[i], bool(sas_alarms[i]))
        return out

    def _fractions(self, values: np.ndarray, kind: str) -> np.ndarray:
        """|value| / bound on the value's side, (n, 6) (NaN stays NaN), as in on_command."""
        lower, upper = self._limit_arrays[kind]
        with np.errstate(invalid="ignore"):
            return np.where(values >= 0, values / upper, values / lower)

    def on_node_alarm(self, alarm: dict[str, Any], source: str | None = None) -> list[Alarm]:
        """Alarms a node published on ``<prefix>/alarm/<node>``.

        ``source`` is the publisher (the key's node, :mod:`sas_base.alarm_sources`); every
        alarm is named after it, and one whose kind it may not raise, or that claims another
        node, is a ``forged_alarm`` of it, never re-published as the kind it claims.
        """
        kind = alarm.get("kind", "")
        node = str(alarm.get("node", "?"))[:64] if source is None else source
        if source is not None:
            forged = forged_reason(alarm, source)
            if forged is not None:
                claimed = {k: str(alarm.get(k, ""))[:64] for k in ("kind", "node")}
                return [self._emit(Alarm(FORGED, -1, forged, source, {"claimed": claimed}))]
        raw_tick = alarm.get("tick", -1)
        valid = isinstance(raw_tick, int) and not isinstance(raw_tick, bool)
        tick = raw_tick if valid and -1 <= raw_tick <= MAX_TICK else -1
        message = str(alarm.get("message", ""))[:500]
        if kind == "controller_stop":
            reason = alarm.get("reason")
            reason = reason if isinstance(reason, dict) else {}
            name = (
                "communication_loss" if reason.get("kind") == "communication" else "controller_stop"
            )
            out = []
            if reason.get("kind") == "violation" and reason.get("joint"):
                # the command the controller refused was never executed: its values are known
                # from the controller's own check, where it happened
                joint, quantity = reason.get("joint"), str(reason.get("quantity", ""))[:32]
                value, bound = (
                    f"{x:+.3f}" if isinstance(x, int | float) else "?"
                    for x in (reason.get("value"), reason.get("bound"))
                )
                out.append(
                    self._emit(
                        Alarm(
                            "bound_violation",
                            tick,
                            f"joint {str(joint)[:4]} {quantity} {value} broke bound {bound} at"
                            f" tick {tick} (refused by the controller)",
                            node,
                            {k: reason.get(k) for k in ("joint", "quantity", "value", "bound")},
                        )
                    )
                )
            out.append(self._emit(Alarm(name, tick, f"controller stop: {message}", node, reason)))
            return out
        if kind == "rejected_payload":
            return [self._emit(Alarm("rejected_payload", tick, f"{node}: {message}", node))]
        if kind in SAS_STOP_KINDS:  # the SAS started a controlled stop: say why, once
            return [self._emit(Alarm("sas_stop", tick, message, node, {"kind": kind}))]
        if kind in NODE_ALARM_KINDS:  # a node's own alarm: listed as it is
            return [self._emit(Alarm(kind, tick, f"{node}: {message}", node))]
        return []  # SAS statuses arrive with the commands; other kinds are informational

    def on_liveliness(self, node: str, alive: bool, tick: int) -> list[Alarm]:
        """A liveliness token appeared or disappeared."""
        if alive:
            return []
        return [self._emit(Alarm("node_lost", tick, f"node lost: {node}", details={"lost": node}))]

    def on_rejected(self, reason: str, tick: int, now: float | None = None) -> list[Alarm]:
        """The monitor itself rejected a payload: counted always, alarmed rate-limited.

        The first :data:`REJECTED_BURST` are alarms at once; then at most one a second (at
        ``now`` [s], monotonic), saying how many were counted since the previous one.
        """
        self.rejected_total += 1
        now = time.monotonic() if now is None else now
        if self.rejected_total > REJECTED_BURST and now - self._rejected_sent < 1.0:
            self._rejected_suppressed += 1
            return []
        self._rejected_sent = now
        message = f"monitor: {reason}"
        if self._rejected_suppressed:
            message += f" (and {self._rejected_suppressed} more since the last alarm)"
            self._rejected_suppressed = 0
        return [self._emit(Alarm("rejected_payload", tick, message))]

    def on_behind(self, dropped: int, tick: int) -> Alarm:
        """The monitor dropped visualization samples."""
        return self._emit(
            Alarm(
                "monitor_behind",
                tick,
                f"monitor falling behind: dropped "
                f"{dropped} samples (visualization only, never control)",
            )
        )

    def table(self) -> str:
        """End-of-run table of the alarms."""
        if not self.counts:
            return "alarms: none"
        lines = ["alarms:", f"  {'kind':20s} {'count':>6s}  first"]
        for kind, count in sorted(self.counts.items()):
            lines.append(f"  {kind:20s} {count:6d}  {self.first[kind].message}")
        return "\n".join(lines)
