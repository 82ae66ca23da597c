"""The nodes' own records at the end of a run: reports, executed commands, references.

Whatever ended the run, the launcher asks robot_sim and the SAS service for their reports and
records while they still answer; what they do not answer is taken from the bus.
"""

from __future__ import annotations

import base64
import time
from dataclasses import dataclass, field
from typing import Any

from sas_base import wire
from sas_base.messages import CartesianReference
from sas_stack.run.capture import Capture, query
from sas_stack.run.stack import Stack

RECORD_TIMEOUT = 5.0  # [s] per node's report and record query, after a run that ended


FAILED_RECORD_TIMEOUT = 3.0  # [s] per node's report when it may be dead or frozen


HALT_WAIT = 2.0  # [s] an interrupted run waits for robot_sim's controlled stop, at most


def _fetch(
    stack: Stack, key: str, request: dict[str, Any], timeout: float = RECORD_TIMEOUT
) -> list[bytes] | None:
    """A node's whole record (``request`` names it), chunk by chunk; None if not answered."""
    out: list[bytes] = []
    while True:
        payload = wire.encode_json({**request, "from": len(out)})
        answer = query(stack.session, key, payload, timeout=timeout)
        if not answer or not answer.get("ok"):
            return None  # an older or remote node: fall back to what the bus carried
        blob = answer.get("payloads", answer.get("commands"))
        size = answer.get("size") or (wire.HEADER.size + wire.COMMAND_BODY_SIZE)
        if not isinstance(blob, str) or not isinstance(size, int) or size <= 0:
            return None
        raw = base64.b64decode(blob)
        out += [raw[i : i + size] for i in range(0, len(raw) - size + 1, size)]
        if len(raw) < size or len(out) >= int(answer.get("total", 0)):
            return out


def _by_tick(payloads: list[bytes] | None) -> dict[int, bytes] | None:
    """Map each tick to the first payload of that tick."""
    if payloads is None:
        return None
    out: dict[int, bytes] = {}
    for payload in payloads:
        if len(payload) >= wire.HEADER.size:
            out.setdefault(wire.HEADER.unpack_from(payload)[3], payload)
    return out


def _executed(stack: Stack, timeout: float = RECORD_TIMEOUT) -> dict[int, bytes] | None:
    """robot_sim's own record of the commands it accepted (tick → payload), or None."""
    return _by_tick(_fetch(stack, stack.keys.robot_control, {"op": "record"}, timeout))


@dataclass
class Records:
    """What the nodes still answered at the end of a run, whatever ended it.

    Attributes:
        report: robot_sim's report ({} if it did not answer).
        sas_report: The SAS service's report ({} if it did not answer).
        executed: robot_sim's record of the commands it accepted (None if not answered).
        sources: Per record (commands, states, references, telemetry), where it came from.
    """

    report: dict[str, Any] = field(default_factory=dict)
    sas_report: dict[str, Any] = field(default_factory=dict)
    executed: dict[int, bytes] | None = None
    sources: dict[str, str] = field(default_factory=dict)

    def fill_references(self, cap: Capture, known: list[CartesianReference] | None) -> None:
        """References the SAS's record lacks, from the path the run's planner sent.

        The line and CSV planners' references are known before the run (the pre-flight
        checks them): a SAS killed before its record was fetched loses none of them.
        """
        if known is None or self.sources.get("references") == "sas_service":
            return
        added = 0
        for ref in known:
            if ref.tick not in cap.references:
                last = ref.tick == known[-1].tick
                cap.references[ref.tick] = wire.encode_reference(ref, last=last)
                added += 1
        if added:
            self.sources["references"] = "planner path (known in advance)"


def collect_records(stack: Stack, timeout: float) -> Records:
    """robot_sim's report and record, the SAS's report and records: what still answers."""
    keys, out = stack.keys, Records()
    control = wire.encode_json({"op": "report"})
    out.report = _ask_while_alive(stack, "robot_sim", keys.robot_control, timeout, control)
    cap = stack.capture
    if out.report:  # robot_sim answers: its record says what the robot executed
        out.executed = _executed(stack, timeout)
        out.sources["commands"] = "robot_sim" if out.executed is not None else "missing"
        request = {"op": "record", "what": "states"}
        states = _by_tick(_fetch(stack, keys.robot_control, request, timeout))
        if states is not None:
            cap.measured_payloads.update(states)
    else:
        out.sources["commands"] = "bus" if cap.commands else "missing"
    out.sas_report = _ask_while_alive(stack, "sas_service", f"{keys.prefix}/sas/report", timeout)
    for what, table in (("references", cap.references), ("telemetry", cap.telemetry)):
        got = (
            _by_tick(_fetch(stack, keys.sas_record, {"what": what}, timeout))
            if out.sas_report
            else None
        )
        if got is not None:
            for tick, payload in got.items():
                table.setdefault(tick, payload)
            out.sources[what] = "sas_service"
        else:
            out.sources[what] = "bus" if len(table) > 1 else "missing"
    return out


def _ask_while_alive(
    stack: Stack, name: str, key: str, budget: float, payload: bytes = b""
) -> dict[str, Any]:
    """A node's JSON answer within ``budget`` [s]; asked again while its process lives.

    A frozen node's links expire (nothing serves its key, the query ends at once); when the
    freeze ends it comes back and answers, so it is asked again until the budget is spent.
    """
    deadline = time.monotonic() + budget
    while True:
        answer = query(stack.session, key, payload, timeout=max(0.1, deadline - time.monotonic()))
        if answer:
            return answer
        process = stack.processes.get(name)
        if process is None or process.poll() is not None or time.monotonic() >= deadline:
            return {}  # dead, not ours (--no-sim), or frozen for the whole budget
        time.sleep(0.2)  # not reachable right now (its link expired): it may come back


def halted_records(stack: Stack, reason: str) -> Records:
    """A failed or interrupted run: robot_sim brakes (if it still moves), then the records.

    The nodes run in process groups of their own, so a Ctrl-C in the terminal reaches the
    launcher only; robot_sim keeps answering after its stop until the launcher ends it.
    A second Ctrl-C skips this (the nodes are stopped at once, robot_sim braking on SIGTERM).
    """
    try:
        request = wire.encode_json({"op": "halt", "reason": reason})
        if query(stack.session, stack.keys.robot_control, request, timeout=1.0):
            deadline = time.monotonic() + HALT_WAIT
            while time.monotonic() < deadline:
                state = stack.capture.state
                if state is not None and state.status in (
                    wire.RobotStatus.STOPPED,
                    wire.RobotStatus.FINISHED,
                ):
                    break
                time.sleep(0.01)
        return collect_records(stack, FAILED_RECORD_TIMEOUT)
    except KeyboardInterrupt:
        return Records()
