"""The controller's checks, as pure logic: bounds, backward differences, deadlines.

Like a real robot controller (libfranka's checks are the model), each tick the commanded
position, velocity and acceleration are checked against the configured bounds, and so are the
backward differences of the commanded positions. A violation means a controlled stop. The
command checks themselves are :mod:`sas_base.checks`, the same code every runner judges
commands with.

What a missed deadline does is a :class:`DeadlinePolicy`, with presets named after the
interfaces they copy (:data:`DEADLINE_POLICIES`, ``docs/wire.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

from sas_base.checks import CommandChecker, StopReason
from sas_base.rejoin import extrapolate  # noqa: F401 - the controller's, kept in the base

__all__ = [
    "DEADLINE_POLICIES",
    "CommandChecker",
    "DeadlineCounter",
    "DeadlinePolicy",
    "StopReason",
    "deadline_policy",
    "extrapolate",
]

FIRST_COMMAND_TOLERANCE = 1e-9  # [rad]
EXTRAPOLATIONS = ("none", "velocity", "acceleration")


@dataclass(frozen=True)
class DeadlinePolicy:
    """What the controller does on a tick whose command did not arrive in time.

    Attributes:
        name: The preset's name (carried by a stop's message).
        extrapolation: How the missed tick's command is made from the last one: ``"none"``
            (never used: the first miss stops), ``"velocity"`` (constant velocity) or
            ``"acceleration"`` (constant acceleration, a second-order hold).
        max_consecutive: Stop at this many consecutive misses (0: no such limit).
        max_total: Stop at this many misses in all, over the motion (0: no such limit).
        max_gap: Stop when the time without a command reaches this [s] (0: no such limit).
        source: Where the preset's numbers come from.
    """

    name: str
    extrapolation: str
    max_consecutive: int = 0
    max_total: int = 0
    max_gap: float = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        if self.extrapolation not in EXTRAPOLATIONS:
            raise ValueError(
                f"deadline policy {self.name!r}: extrapolation {self.extrapolation!r},"
                f" allowed: {list(EXTRAPOLATIONS)}"
            )
        if min(self.max_consecutive, self.max_total) < 0 or self.max_gap < 0:
            raise ValueError(f"deadline policy {self.name!r}: limits must be >= 0")

    def describe(self, dt: float) -> str:
        """One line: the limits at sample time ``dt`` [s]."""
        limits = []
        if self.extrapolation == "none":
            limits.append("stop on the first miss")
        if self.max_consecutive:
            limits.append(f"stop after {self.max_consecutive} consecutive misses")
        if self.max_gap:
            ticks = max(1, round(self.max_gap / dt))
            limits.append(f"stop after {self.max_gap * 1e3:.0f} ms ({ticks} ticks) without command")
        if self.max_total:
            limits.append(f"stop after {self.max_total} late commands in all")
        return f"{self.name}: {self.extrapolation} extrapolation, " + ", ".join(limits)


DEADLINE_POLICIES: dict[str, DeadlinePolicy] = {
    policy.name: policy
    for policy in (
        DeadlinePolicy("strict", "none", max_consecutive=1, source="one reply per cycle, no slack"),
        DeadlinePolicy(
            "franka",
            "acceleration",
            max_consecutive=20,
            source="Franka FCI: a lost packet is replaced with a constant-acceleration model"
            " (libfranka rate_limiting.h); 20 consecutive lost packets raise"
            " communication_constraints_violation",
        ),
        DeadlinePolicy(
            "ur",
            "velocity",
            max_gap=0.020,
            source="Universal Robots external control: the last command is extrapolated,"
            " the robot stops when no command arrived for 20 ms",
        ),
        DeadlinePolicy(
            "rsi",
            "velocity",
            max_total=100,
            source="KUKA RSI: the ETHERNET object counts late packets and stops the signal"
            " flow after 100 (its default limit)",
        ),
    )
}
DEFAULT_DEADLINE_POLICY = "franka"


def deadline_policy(name: str) -> DeadlinePolicy:
    """The preset called ``name``.

    Raises:
        ValueError: ``name`` is not a preset (the message lists them).
    """
    if name not in DEADLINE_POLICIES:
        raise ValueError(f"deadline policy: got {name!r}, allowed: {sorted(DEADLINE_POLICIES)}")
    return DEADLINE_POLICIES[name]


class DeadlineCounter:
    """Counts missed deadlines and says when the policy stops the robot."""

    def __init__(self, policy: DeadlinePolicy, dt: float) -> None:
        self.policy, self.dt = policy, dt
        self.consecutive = 0
        self.total = 0

    def on_tick(self, received: bool) -> str | None:
        """Record a tick; the stop's reason (one line) when the policy stops the robot."""
        if received:
            self.consecutive = 0
            return None
        self.consecutive += 1
        self.total += 1
        p = self.policy
        if p.extrapolation == "none" or (
            p.max_consecutive and self.consecutive >= p.max_consecutive
        ):
            return (
                f"{self.consecutive} consecutive missed deadline(s)"
                f" ({self.consecutive * self.dt * 1e3:.0f} ms): policy {p.name}"
            )
        if p.max_gap and self.consecutive * self.dt >= p.max_gap - 1e-12:
            return (
                f"no command for {self.consecutive * self.dt * 1e3:.0f} ms"
                f" ({self.consecutive} ticks): policy {p.name}"
            )
        if p.max_total and self.total >= p.max_total:
            return f"{self.total} late commands in all: policy {p.name}"
        return None
