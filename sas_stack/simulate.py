"""In-process lockstep runner: planner → SAS (or SAS off) → IK → joint commands.

The same core the distributed stack wraps; here everything runs in one process, one tick after
the other, so a run is deterministic.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.planner import CartesianPlanner
from sas_service.kinematics import RobotModel
from sas_service.sas import SasCycle, SasOutput, SasState, SasStatus
from sas_stack.config import Scenario
from sas_stack.messages import CartesianReference
from sas_stack.trace import TraceWriter


@dataclass(frozen=True)
class Violation:
    """First tick at which a joint broke one of its bounds.

    Attributes:
        joint: Joint number, 1..6.
        kind: "position", "velocity" or "acceleration".
        tick: Cycle index.
        value: Commanded value [rad, rad/s or rad/s²].
        bound: The bound it broke (signed).
        ticks: How many ticks broke it in all.
    """

    joint: int
    kind: str
    tick: int
    value: float
    bound: float
    ticks: int = 1

    def describe(self) -> str:
        """One line for the terminal."""
        unit = {"position": "rad", "velocity": "rad/s", "acceleration": "rad/s^2"}[self.kind]
        return (
            f"joint {self.joint} {self.kind} {self.value:+.4f} {unit} broke bound "
            f"{self.bound:+.4f} at tick {self.tick} ({self.ticks} ticks in all)"
        )


@dataclass
class RunResult:
    """Outcome of :func:`simulate`.

    Attributes:
        completed: Whether every tick ran (False if the IK failed).
        violations: First violation per (joint, kind).
        summary: The summary JSON content.
        cycle_ns: SAS compute time of each cycle [ns].
        lp_ns: LP solve time of each cycle [ns].
    """

    completed: bool
    violations: list[Violation]
    summary: dict[str, Any]
    cycle_ns: list[int] = field(default_factory=list)
    lp_ns: list[int] = field(default_factory=list)


class BoundChecker:
    """Checks commanded joints against position ranges and the velocity/acceleration bounds."""

    def __init__(self, model: RobotModel, scenario: Scenario) -> None:
        jb = scenario.params.joint_bounds
        self._limits = (
            ("position", model.lower, model.upper),
            ("velocity", jb.qd_lower, jb.qd_upper),
            ("acceleration", jb.qdd_lower, jb.qdd_upper),
        )
        self.first: dict[tuple[int, str], Violation] = {}
        self.counts: Counter[tuple[int, str]] = Counter()

    def check(self, tick: int, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> None:
        """Record the violations of one tick."""
        for (kind, lower, upper), values in zip(self._limits, (q, qd, qdd), strict=True):
            bad = (values < lower) | (values > upper)
            if not bad.any():
                continue
            for j in np.flatnonzero(bad):
                key = (int(j) + 1, kind)
                self.counts[key] += 1
                if key not in self.first:
                    bound = lower[j] if values[j] < lower[j] else upper[j]
                    self.first[key] = Violation(key[0], kind, tick, float(values[j]), float(bound))

    def violations(self) -> list[Violation]:
        """First violation per (joint, kind), with total counts, in tick order."""
        out = [
            Violation(v.joint, v.kind, v.tick, v.value, v.bound, self.counts[key])
            for key, v in self.first.items()
        ]
        return sorted(out, key=lambda v: (v.tick, v.joint))


def simulate(
    scenario: Scenario,
    model: RobotModel,
    sas_enabled: bool = True,
    trace_path: Path | None = None,
    observers: Sequence[Callable[[CartesianReference, SasOutput], None]] = (),
) -> RunResult:
    """Run ``scenario`` tick by tick.

    Args:
        scenario: What to run.
        model: Robot model.
        sas_enabled: SAS on, or plain IK of the nominal trajectory.
        trace_path: Write the trace CSV there, if given.
        observers: Called with (reference, output) after every cycle.
    """
    planner = CartesianPlanner(scenario.planner)
    cycle = SasCycle(model, scenario.params, enabled=sas_enabled)
    first_ref = planner.reference(0)
    seed = model.inverse(first_ref.position_tool_in_base, first_ref.oRtool, scenario.initial_q)
    state = SasState.initial(seed.q)
    checker = BoundChecker(model, scenario)
    writer = TraceWriter(trace_path) if trace_path else None
    max_qd = np.zeros(6)
    max_qdd = np.zeros(6)
    max_dev = max_dev_angle = max_pos_err = 0.0
    statuses: Counter[str] = Counter()
    cases: Counter[str] = Counter()
    sd_ticks = 0
    cycle_ns: list[int] = []
    lp_ns: list[int] = []
    completed = True
    stop_reason = None
    ticks = 0
    try:
        for tick in range(planner.n_ticks):
            ref = planner.reference(tick)
            start = time.perf_counter_ns()
            out, state = cycle.step(state, ref)
            cycle_ns.append(time.perf_counter_ns() - start)
            ticks += 1
            if writer:
                writer.write(ref, out)
            for observer in observers:
                observer(ref, out)
            statuses[out.status.value] += 1
            if out.status is SasStatus.IK_FAILED:
                completed = False
                stop_reason = f"no inverse-kinematics solution at tick {tick}"
                break
            cmd = out.command
            checker.check(tick, cmd.q, cmd.qd, cmd.qdd)
            np.maximum(max_qd, np.abs(cmd.qd), out=max_qd)
            np.maximum(max_qdd, np.abs(cmd.qdd), out=max_qdd)
            max_dev = max(max_dev, float(np.abs(out.phi).max()))
            max_dev_angle = max(max_dev_angle, float(np.linalg.norm(out.phi)))
            position, _ = model.forward(cmd.q)
            max_pos_err = max(
                max_pos_err, float(np.linalg.norm(position - ref.position_tool_in_base))
            )
            sd_ticks += out.sd_alarm
            if out.lp_case is not None:
                cases[out.lp_case.value] += 1
                lp_ns.append(out.lp_ns)
    finally:
        if writer:
            writer.close()
    violations = checker.violations()
    n_lp = sum(cases.values())
    summary = {
        "scenario": scenario.name,
        "sas": "on" if sas_enabled else "off",
        "bounds": scenario.bounds_name,
        "completed": completed,
        "stop_reason": stop_reason,
        "cycles": ticks,
        "dt": scenario.params.dt,
        "violations": [v.__dict__ for v in violations],
        "max_abs_qd": max_qd.tolist(),
        "max_abs_qdd": max_qdd.tolist(),
        "max_deviation_deg": math.degrees(max_dev),
        "max_deviation_angle_deg": math.degrees(max_dev_angle),
        "max_position_error_m": max_pos_err,
        "sd_alarm_ticks": sd_ticks,
        "sas_status_ticks": dict(statuses),
        "warm_start": {
            case: (cases.get(case, 0) / n_lp if n_lp else 0.0)
            for case in ("optimal", "primal_feasible", "dual_feasible", "two_phase")
        },
    }
    return RunResult(completed, violations, summary, cycle_ns, lp_ns)
