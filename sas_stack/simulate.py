"""In-process lockstep runner: planner → SAS (or SAS off) → IK → joint commands.

The same core the distributed stack wraps; here everything runs in one process, one tick after
the other, so a run is deterministic. :class:`RunRecorder` turns the per-tick (reference,
command, telemetry) into the trace and the summary, for this runner and for the stack's
launcher alike.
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
from sas_stack.messages import CartesianReference, JointCommand
from sas_stack.stats import percentiles_us
from sas_stack.trace import TraceWriter, telemetry_of
from sas_stack.wire import Telemetry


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


class RunRecorder:
    """Accumulates a run tick by tick: bound checks, maxima, statistics, trace rows."""

    def __init__(
        self, scenario: Scenario, model: RobotModel, sas: str, trace_path: Path | None = None
    ) -> None:
        self.scenario, self.model, self.sas = scenario, model, sas
        self.checker = BoundChecker(model, scenario)
        self.writer = TraceWriter(trace_path) if trace_path else None
        self.max_qd = np.zeros(6)
        self.max_qdd = np.zeros(6)
        self.max_dev = self.max_dev_angle = self.max_pos_err = 0.0
        self.statuses: Counter[str] = Counter()
        self.cases: Counter[str] = Counter()
        self.sd_ticks = 0
        self.ticks = 0
        self.compute_ns: list[int] = []

    def record(self, ref: CartesianReference, cmd: JointCommand, tel: Telemetry) -> None:
        """One tick."""
        self.ticks += 1
        if self.writer:
            self.writer.write(ref, cmd, tel)
        self.statuses[tel.sas_status] += 1
        self.compute_ns.append(tel.compute_ns)
        if tel.sas_status == SasStatus.IK_FAILED.value:
            return
        self.checker.check(ref.tick, cmd.q, cmd.qd, cmd.qdd)
        np.maximum(self.max_qd, np.abs(cmd.qd), out=self.max_qd)
        np.maximum(self.max_qdd, np.abs(cmd.qdd), out=self.max_qdd)
        self.max_dev = max(self.max_dev, float(np.abs(tel.phi).max()))
        self.max_dev_angle = max(self.max_dev_angle, float(np.linalg.norm(tel.phi)))
        position, _ = self.model.forward(cmd.q)
        error = float(np.linalg.norm(position - ref.position_tool_in_base))
        self.max_pos_err = max(self.max_pos_err, error)
        self.sd_ticks += tel.sd_alarm
        if tel.lp_case != "off":
            self.cases[tel.lp_case] += 1

    def close(self) -> None:
        """Close the trace file."""
        if self.writer:
            self.writer.close()
            self.writer = None

    def summary(self, completed: bool, stop_reason: str | None) -> dict[str, Any]:
        """The summary JSON content."""
        n_lp = sum(self.cases.values())
        return {
            "scenario": self.scenario.name,
            "sas": self.sas,
            "bounds": self.scenario.bounds_name,
            "completed": completed,
            "stop_reason": stop_reason,
            "cycles": self.ticks,
            "dt": self.scenario.params.dt,
            "violations": [v.__dict__ for v in self.checker.violations()],
            "max_abs_qd": self.max_qd.tolist(),
            "max_abs_qdd": self.max_qdd.tolist(),
            "max_deviation_deg": math.degrees(self.max_dev),
            "max_deviation_angle_deg": math.degrees(self.max_dev_angle),
            "max_position_error_m": self.max_pos_err,
            "sd_alarm_ticks": self.sd_ticks,
            "sas_status_ticks": dict(self.statuses),
            "sas_compute_us": percentiles_us(self.compute_ns),
            "warm_start": {
                case: (self.cases.get(case, 0) / n_lp if n_lp else 0.0)
                for case in ("optimal", "primal_feasible", "dual_feasible", "two_phase")
            },
        }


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


def initial_state(model: RobotModel, scenario: Scenario, ref0: CartesianReference) -> np.ndarray:
    """The start pose [rad]: IK of the first reference on the branch seeded by the scenario."""
    return model.inverse(ref0.position_tool_in_base, ref0.oRtool, scenario.initial_q).q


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
    state = SasState.initial(initial_state(model, scenario, planner.reference(0)))
    recorder = RunRecorder(scenario, model, "on" if sas_enabled else "off", trace_path)
    lp_ns: list[int] = []
    completed, stop_reason = True, None
    try:
        for tick in range(planner.n_ticks):
            ref = planner.reference(tick)
            start = time.perf_counter_ns()
            out, state = cycle.step(state, ref)
            elapsed = time.perf_counter_ns() - start
            recorder.record(ref, out.command, telemetry_of(out, elapsed))
            for observer in observers:
                observer(ref, out)
            if out.lp_case is not None:
                lp_ns.append(out.lp_ns)
            if out.status is SasStatus.IK_FAILED:
                completed = False
                stop_reason = f"no inverse-kinematics solution at tick {tick}"
                break
    finally:
        recorder.close()
    summary = recorder.summary(completed, stop_reason)
    return RunResult(completed, recorder.checker.violations(), summary, recorder.compute_ns, lp_ns)
