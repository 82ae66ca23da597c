"""``sas-stack check-planner``: does a planner keep the wire contract (docs/wire.md)?

It runs the stack against a planner the user starts (or whose command line it is given) and
judges what that planner put on the bus, rule by rule. Each rule is defined by what it
measures, and a broken one names the first reference tick where it broke:

- ``liveliness``: the token ``<prefix>/alive/planner`` was declared before the first reference.
- ``exit``: the token stayed until the last reference (the last flag) was out, or until the
  robot finished or stopped.
- ``tick and t``: ticks 0, 1, 2 ... each once and in order, t = tick·dt, every body decodes.
- ``rotation``: every ⁰_TR is a rotation (orthonormal, det +1).
- ``v and a``: v and a (and ω, α) agree with p (and ⁰_TR), by the SAS service's own checks
  (:mod:`sas_base.reference_checks`).
- ``window``: every reference the SAS needed was there before the robot ran out of commands:
  the SAS service counts, per reference tick, each wait for it while the robot was running
  with no command queued past its current tick (``due_waits`` in ``sas/report``), in lockstep
  and realtime alike.
- ``last flag``: exactly one reference carries it, the last one sent.

One broken rule usually breaks others later (after a stop the planner never sends its last
reference...): the **cause** is the broken rule with the earliest tick (ties in the order
above), the others are listed as its consequences. Each rule is a pure function of the
captured references and events, so it is tested without a stack too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from sas_base import wire
from sas_base.reference_checks import T_TOLERANCE, check_pair

RULES = ("liveliness", "exit", "tick and t", "rotation", "v and a", "window", "last flag")


@dataclass(frozen=True)
class RuleResult:
    """One rule of the contract and whether the planner kept it.

    Attributes:
        rule: Its name (:data:`RULES`).
        held: Kept.
        detail: What was measured, or what broke, for people.
        tick: The reference tick where it first broke (−1: before any; None: held).
    """

    rule: str
    held: bool
    detail: str
    tick: int | None = None


@dataclass(frozen=True)
class Judgement:
    """The rules, and which broken one is the cause.

    Attributes:
        results: Every rule, in :data:`RULES` order.
        cause: The first broken rule (None: every rule kept).
        consequences: The other broken rules, earliest first.
    """

    results: list[RuleResult]
    cause: RuleResult | None
    consequences: list[RuleResult]


@dataclass
class PlannerRecord:
    """What a planner did in one run, as the launcher captured it.

    Attributes:
        payloads: tick → the first REFERENCE payload of that tick.
        duplicates: References of a tick already received.
        out_of_order: References older than one already received.
        dt: The robot's tick [s].
        alive_events: (time [ns], alive) of the planner's liveliness token.
        first_reference_ns: When the first reference was seen.
        last_reference_ns: When the last one was seen.
        robot_end_ns: When the robot finished or stopped (None: never).
        due_wait_ticks: The reference ticks the SAS service waited for while the robot ran
            out of commands (the earliest, from ``sas/report``).
        due_waits: How many such waits in all.
        sas_rejected: References the SAS service rejected.
    """

    payloads: dict[int, bytes]
    duplicates: int
    out_of_order: int
    dt: float
    alive_events: list[tuple[int, bool]] = field(default_factory=list)
    first_reference_ns: int | None = None
    last_reference_ns: int | None = None
    robot_end_ns: int | None = None
    due_wait_ticks: list[int] = field(default_factory=list)
    due_waits: int = 0
    sas_rejected: int = 0


def judge(record: PlannerRecord) -> Judgement:
    """Every rule, and the cause among the broken ones."""
    decoded: dict[int, wire.WireReference] = {}
    rejected: list[tuple[int, str]] = []
    for tick, payload in sorted(record.payloads.items()):
        message = wire.decode_reference(payload)
        if isinstance(message, wire.Rejection):
            rejected.append((tick, message.reason))
        else:
            decoded[tick] = message
    by_rule = {
        "liveliness": _liveliness(record),
        "exit": _exit(record, decoded),
        "tick and t": _ticks(record, decoded, rejected),
        "rotation": _rotations(decoded, rejected),
        "v and a": _derivatives(decoded, record.dt),
        "window": _window(record),
        "last flag": _last_flag(record, decoded),
    }
    results = [by_rule[rule] for rule in RULES]
    broken = sorted(
        (r for r in results if not r.held),
        key=lambda r: (math.inf if r.tick is None else r.tick, RULES.index(r.rule)),
    )
    return Judgement(results, broken[0] if broken else None, broken[1:])


def _liveliness(record: PlannerRecord) -> RuleResult:
    puts = [t for t, alive in record.alive_events if alive]
    first = record.first_reference_ns
    if not puts:
        return RuleResult("liveliness", False, "no <prefix>/alive/planner token was declared", -1)
    if first is not None and puts[0] > first:
        return RuleResult("liveliness", False, "references came before the liveliness token", 0)
    return RuleResult("liveliness", True, "token <prefix>/alive/planner declared before streaming")


def _exit(record: PlannerRecord, decoded: dict) -> RuleResult:
    gone = [t for t, alive in record.alive_events if not alive]
    last_flagged = any(m.last for m in decoded.values())
    if gone:
        left = gone[0]
        ended = record.robot_end_ns is not None and record.robot_end_ns <= left
        if not ended and (not last_flagged or (record.last_reference_ns or 0) > left):
            sent = max(record.payloads, default=-1)
            return RuleResult(
                "exit",
                False,
                f"the planner's token went away after tick {sent}, before its last reference",
                sent + 1,
            )
        if record.robot_end_ns is None or left < record.robot_end_ns:
            return RuleResult(
                "exit",
                True,
                "left after its last reference, before the robot finished (allowed:"
                " the SAS service holds the references; docs/wire.md)",
            )
    return RuleResult("exit", True, "stayed until its last reference was out")


def _ticks(record: PlannerRecord, decoded: dict, rejected: list) -> RuleResult:
    problems: list[tuple[int, str]] = []
    ticks = sorted(record.payloads)
    if not ticks:
        return RuleResult("tick and t", False, "no reference at all", 0)
    if ticks[0] != 0:
        problems.append((0, f"the first tick is {ticks[0]}, not 0"))
    gaps = [a + 1 for a, b in zip(ticks, ticks[1:], strict=False) if b != a + 1]
    if gaps:
        problems.append((gaps[0], f"{len(gaps)} gap(s), the first: tick {gaps[0]} never sent"))
    if record.duplicates:
        problems.append((ticks[-1], f"{record.duplicates} duplicate(s)"))
    if record.out_of_order:
        problems.append((ticks[-1], f"{record.out_of_order} out of order"))
    bad_t = [k for k, m in decoded.items() if abs(m.reference.t - k * record.dt) > T_TOLERANCE]
    if bad_t:
        k = bad_t[0]
        problems.append(
            (
                k,
                f"t != tick·dt on {len(bad_t)} reference(s), the first tick {k}:"
                f" t = {decoded[k].reference.t!r} s, expected {k * record.dt!r} s",
            )
        )
    others = [(k, r) for k, r in rejected if "rotation" not in r]  # rotations: their own rule
    if others:
        problems.append((others[0][0], f"{len(others)} rejected payload(s), first: {others[0][1]}"))
    if problems:
        problems.sort(key=lambda p: p[0])
        return RuleResult("tick and t", False, "; ".join(p for _, p in problems), problems[0][0])
    return RuleResult("tick and t", True, f"ticks 0..{ticks[-1]}, each once, in order, t = tick·dt")


def _rotations(decoded: dict, rejected: list) -> RuleResult:
    not_rotations = [k for k, r in rejected if "rotation" in r]
    if not_rotations:
        return RuleResult(
            "rotation",
            False,
            f"{len(not_rotations)} R not a rotation (R Rᵀ ≠ I or det R ≠ +1), the first at"
            f" tick {not_rotations[0]}",
            not_rotations[0],
        )
    return RuleResult("rotation", True, "every R a rotation: R Rᵀ = I (1e-6), det R = +1")


def _derivatives(decoded: dict, dt: float) -> RuleResult:
    ticks = sorted(decoded)
    faults = []
    for a, b in zip(ticks, ticks[1:], strict=False):
        if b == a + 1:
            fault = check_pair(decoded[a].reference, decoded[b].reference, dt)
            if fault is not None:
                faults.append(fault)
    if faults:
        first = faults[0]
        return RuleResult(
            "v and a",
            False,
            f"{len(faults)} tick(s) inconsistent, the first: {first.message}",
            first.tick,
        )
    return RuleResult(
        "v and a",
        True,
        "v, a, ω, α agree with p and R at every tick (the SAS service's checks, docs/wire.md)",
    )


def _window(record: PlannerRecord) -> RuleResult:
    if record.due_waits:
        first = min(record.due_wait_ticks) if record.due_wait_ticks else None
        return RuleResult(
            "window",
            False,
            f"the SAS waited {record.due_waits} time(s) for a reference while the robot had"
            f" no command left, the first for tick {first}: the window is too short",
            first,
        )
    return RuleResult("window", True, "every reference was there before the robot needed it")


def _last_flag(record: PlannerRecord, decoded: dict) -> RuleResult:
    last = [k for k, m in decoded.items() if m.last]
    sent = max(record.payloads, default=-1)
    if not last:  # known only at the end: the cause only if no earlier rule broke
        return RuleResult(
            "last flag", False, f"no reference carries the last flag (sent up to tick {sent})"
        )
    if len(last) > 1:
        carry = f"{len(last)} references carry it: {last[:5]}"
        return RuleResult("last flag", False, carry, last[1])
    after = [k for k in decoded if k > last[0]]
    if after:
        return RuleResult(
            "last flag",
            False,
            f"{len(after)} reference(s) after the last one (tick {last[0]})",
            last[0],
        )
    return RuleResult("last flag", True, f"once, on the final tick {last[0]}")


def format_report(judgement: Judgement) -> str:
    """One line per rule (ok / BROKEN, name, detail), then the cause and its consequences."""
    lines = [
        f"  {'ok    ' if r.held else 'BROKEN'}  {r.rule:12s} {r.detail}" for r in judgement.results
    ]
    cause = judgement.cause
    if cause is None:
        return "\n".join(lines)
    early = cause.tick is not None and cause.tick < 0
    at = "before any reference" if early else f"at tick {cause.tick}"
    if cause.tick is None:
        at = "at the end"
    lines.append(f"cause: {cause.rule} (the first rule broken, {at})")
    if judgement.consequences:
        later = ", ".join(
            f"{r.rule} (tick {r.tick})" if r.tick is not None else f"{r.rule} (at the end)"
            for r in judgement.consequences
        )
        lines.append(f"consequences, not causes: {later}")
    return "\n".join(lines)


def record_of(capture: Any, dt: float, sas_report: dict) -> PlannerRecord:
    """The planner's part of a launcher :class:`~sas_stack.run.capture.Capture`."""
    ticks = sas_report.get("due_wait_ticks")
    return PlannerRecord(
        payloads=dict(capture.references),
        duplicates=capture.reference_duplicates,
        out_of_order=capture.reference_out_of_order,
        dt=dt,
        alive_events=[(t, alive) for t, name, alive in capture.alive_events if name == "planner"],
        first_reference_ns=capture.reference_first_ns,
        last_reference_ns=capture.reference_last_ns,
        robot_end_ns=capture.robot_end_ns,
        due_wait_ticks=[int(t) for t in ticks] if isinstance(ticks, list) else [],
        due_waits=int(sas_report.get("due_waits") or 0),
        sas_rejected=int(sas_report.get("rejected_payloads") or 0),
    )
