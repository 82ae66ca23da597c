"""In-process lockstep runner: planner → SAS (or SAS off) → IK → joint commands.

The same core the distributed stack wraps; here everything runs in one process, one tick after
the other, so a run is deterministic. :class:`RunRecorder` judges every command with the
controller's own checks (:mod:`sas_base.checks`) and turns the per-tick (reference, command,
telemetry) into the verdict, the trace and the summary, for this runner and for the stack's
launcher alike, so both give the same verdict on the same commands.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.planner import CartesianPlanner
from sas_base.alarm_sources import SAS_STOP_KINDS
from sas_base.checks import CommandChecker, RateExtremes, StopReason
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference, JointCommand
from sas_base.stats import percentiles_us
from sas_base.trace import TraceWriter
from sas_base.wire import Telemetry
from sas_service.core.cycle import SasCycle, SasOutput, SasState
from sas_service.core.hybrid import HybridRunner
from sas_service.shell.intake import ReferenceIntake
from sas_service.shell.intake import stop_reason as fault_stop_reason
from sas_service.shell.telemetry import telemetry_of
from sas_stack.config import Scenario
from sas_stack.run.preflight import Preflight, preflight, start_configurations

PATH_TOLERANCE = 1e-6  # [m]: FK of the commanded joints against the reference position
RATIO_NAMES = ("qd", "qdd", "qd_difference", "qdd_difference")


@dataclass(frozen=True)
class Verdict:
    """What a run proved: every bound, range and the path held, or the first reason why not.

    Attributes:
        held: True when every check passed on every executed command and the run completed.
        reason: The first reason it did not (None when held): a controller check
            (``kind = "violation"``), a SAS controlled stop, the pre-flight, the path, a
            communication stop, or an incomplete run.
    """

    held: bool
    reason: StopReason | None

    @property
    def kind(self) -> str:
        """The verdict kind: ``held``, or the reason's kind."""
        return "held" if self.held else self.reason.kind

    def as_dict(self) -> dict:
        """For the summary."""
        return {
            "held": self.held,
            "kind": self.kind,
            **(self.reason.as_dict() if self.reason else {}),
        }

    def line(self) -> str:
        """One line for the terminal."""
        if self.held:
            return "every joint bound, range and the path held at every tick"
        return f"NOT HELD ({self.kind}): {self.reason.message}"


class RunRecorder:
    """Judges and accumulates a run tick by tick, for ``simulate`` and the stack's launcher.

    Every command goes through the controller's own checks (:mod:`sas_base.checks`), from
    rest at ``q_start``. A command that fails them is not executed: it is not written to the
    trace and ends the run (unless ``stop_on_violation`` is False, for comparisons).
    """

    def __init__(
        self,
        scenario: Scenario,
        model: RobotModel,
        sas: str,
        q_start: np.ndarray,
        trace_path: Path | None = None,
        stop_on_violation: bool = True,
    ) -> None:
        self.scenario, self.model, self.sas = scenario, model, sas
        self.stop_on_violation = stop_on_violation
        self.checker = CommandChecker(
            model.lower, model.upper, scenario.params.joint_bounds, scenario.params.dt
        )
        self.checker.reset(q_start)
        self.writer = TraceWriter(trace_path) if trace_path else None
        self.max_qd = np.zeros(6)
        self.max_qdd = np.zeros(6)
        self.rates = RateExtremes()  # of q̇, q̈ and their backward differences (RATIO_NAMES)
        self.max_dev = self.max_dev_angle = self.max_pos_err = 0.0
        self.rejoin_pos_err = 0.0  # [m] the largest, over re-based commands (record)
        self.statuses: Counter[str] = Counter()
        self.lp_statuses: Counter[str] = Counter()
        self.cases: Counter[str] = Counter()
        self.sd_ticks = 0
        self.ticks = 0
        self.compute_ns: list[int] = []
        self.violation: StopReason | None = None
        self.violation_ticks = 0
        self.halt: StopReason | None = None
        self.path_error: StopReason | None = None
        self.external: StopReason | None = None  # controller, pre-flight, failure
        self.preflight: dict | None = None
        self.slow_ticks = 0  # ticks the hybrid played the path below its nominal speed
        self.slow_span: list[int] = []  # first and last such tick
        self.min_rate = 1.0
        self.time_lost = 0.0  # [s]: the last recorded tick's t - s
        self.replays: int | None = None  # the hybrid's replays (in-process runs only)
        self.missing_references = 0  # executed ticks whose reference the run lost
        self.missing_telemetry = 0  # executed ticks whose telemetry the run lost

    def record(
        self,
        ref: CartesianReference | None,
        cmd: JointCommand,
        tel: Telemetry | None,
        halt: StopReason | None = None,
        rebased: bool = False,
    ) -> StopReason | None:
        """Judge and record one tick; the controller's reason if the command fails its checks.

        ``rebased``: the SAS re-based this command on an extrapolation the controller executed
        after a missed deadline (sas_base.rejoin); its distance from the path is the miss's,
        reported apart (``rejoin_max_position_error_m``), not a path fault of the SAS.

        ``halt`` is the SAS's reason for a controlled stop (the tick it starts, or later).
        Every executed command is judged; a tick whose reference or telemetry was lost on the
        way (the stack's launcher, a node killed before its record was fetched) is counted
        as ``missing``; its trace row has the command and empty cells for what was lost.
        """
        reason, rates = self.checker.assess(cmd.tick, cmd.q, cmd.qd, cmd.qdd)
        if reason is not None:
            self.violation_ticks += 1
            if self.violation is None:
                self.violation = reason
            if self.stop_on_violation:
                return reason
        self.checker.record(cmd.q)
        self.ticks += 1
        if ref is None or tel is None:
            self.statuses["missing"] += 1
            self.missing_references += ref is None
            self.missing_telemetry += tel is None
            np.maximum(self.max_qd, np.abs(cmd.qd), out=self.max_qd)
            np.maximum(self.max_qdd, np.abs(cmd.qdd), out=self.max_qdd)
            if self.writer:  # the executed command is in the trace all the same
                self.writer.write(ref, cmd, tel)
            return None
        if self.writer:
            self.writer.write(ref, cmd, tel)
        self.statuses[tel.sas_status] += 1
        self.lp_statuses[tel.lp_status] += 1
        self.compute_ns.append(tel.compute_ns)
        if halt is not None and self.halt is None:
            self.halt = halt
        elif self.halt is None and tel.sas_status in SAS_STOP_KINDS:
            self.halt = StopReason(
                tel.sas_status,
                ref.tick,
                f"SAS controlled stop at tick {ref.tick}: {tel.sas_status}",
            )
        self.rates.update(rates)
        np.maximum(self.max_qd, np.abs(cmd.qd), out=self.max_qd)
        np.maximum(self.max_qdd, np.abs(cmd.qdd), out=self.max_qdd)
        phi = tel.phi.tolist()  # three floats: math, not NumPy's per-call cost
        self.max_dev = max(self.max_dev, abs(phi[0]), abs(phi[1]), abs(phi[2]))
        self.max_dev_angle = max(self.max_dev_angle, math.hypot(*phi))
        position = self.model.tool_position(cmd.q)
        error = math.dist(position, ref.position_tool_in_base.tolist())
        if rebased:
            self.rejoin_pos_err = max(self.rejoin_pos_err, error)
        else:
            self.max_pos_err = max(self.max_pos_err, error)
        if not rebased and error > PATH_TOLERANCE and self.path_error is None and self.halt is None:
            self.path_error = StopReason(
                "path",
                ref.tick,
                f"the tool left the path at tick {ref.tick}: {error:.3g} m from the reference",
                value=error,
                bound=PATH_TOLERANCE,
            )
        self.sd_ticks += tel.sd_alarm
        if tel.rate < 1.0:
            self.slow_ticks += 1
            self.slow_span = [self.slow_span[0] if self.slow_span else tel.tick, tel.tick]
            self.min_rate = min(self.min_rate, tel.rate)
        self.time_lost = tel.t - tel.s
        if tel.lp_case != "off":
            self.cases[tel.lp_case] += 1
        return None

    def gap(self, cmd: JointCommand, missing: int) -> None:
        """``missing`` commands before ``cmd`` never reached the recorder (stack only).

        Their backward differences cannot be formed: the history restarts from ``cmd``, as if
        it had been reached at its own velocity, and the gap is counted as ``missing`` ticks.
        The controller, which received them, judged them itself.
        """
        self.statuses["missing"] += missing
        step = cmd.qd * self.checker.dt
        self.checker.reset(cmd.q - 2.0 * step)
        self.checker.record(cmd.q - step)

    def verdict(self, completed: bool, stop_reason: str | None = None) -> Verdict:
        """The run's verdict: the earliest reason it did not hold, if any."""
        reasons = [
            r for r in (self.external, self.violation, self.halt, self.path_error) if r is not None
        ]
        if reasons:
            return Verdict(False, min(reasons, key=lambda r: r.tick))
        if not completed:
            message = stop_reason or "the run did not complete"
            return Verdict(False, StopReason("incomplete", self.ticks, message))
        return Verdict(True, None)

    def close(self) -> None:
        """Close the trace file."""
        if self.writer:
            self.writer.close()
            self.writer = None

    def summary(self, completed: bool, stop_reason: str | None) -> dict[str, Any]:
        """The summary JSON content."""
        n_lp = sum(self.cases.values())
        verdict = self.verdict(completed, stop_reason)
        violations = []
        if self.violation is not None:
            v = self.violation
            violations.append(
                {
                    "joint": v.joint,
                    "kind": v.quantity,
                    "tick": v.tick,
                    "value": v.value,
                    "bound": v.bound,
                    "ticks": self.violation_ticks,
                }
            )
        return {
            "scenario": self.scenario.name,
            "sas": self.sas,
            "bounds": self.scenario.bounds_name,
            "completed": completed,
            "stop_reason": stop_reason,
            "verdict": verdict.as_dict(),
            "cycles": self.ticks,
            "dt": self.scenario.params.dt,
            "violations": violations,
            "sas_halt": self.halt.as_dict() if self.halt else None,
            "preflight": self.preflight,
            "max_abs_qd": self.max_qd.tolist(),
            "max_abs_qdd": self.max_qdd.tolist(),
            "max_bound_ratio": {
                name: row
                for name, row in zip(
                    RATIO_NAMES, self.rates.ratios(self.checker.limits), strict=True
                )
            },
            "max_deviation_deg": math.degrees(self.max_dev),
            "time_scaling": {
                "enabled": self.scenario.params.time_scaling.enabled,
                "scaled": self.slow_ticks > 0,
                "slow_ticks": self.slow_ticks,
                "first_slow_tick": self.slow_span[0] if self.slow_span else None,
                "last_slow_tick": self.slow_span[-1] if self.slow_span else None,
                "min_rate": self.min_rate,
                "time_lost_s": self.time_lost,
                "replays": self.replays,
            },
            "max_deviation_angle_deg": math.degrees(self.max_dev_angle),
            "max_position_error_m": self.max_pos_err,
            "rejoin_max_position_error_m": self.rejoin_pos_err,
            "sd_alarm_ticks": self.sd_ticks,
            "sas_status_ticks": dict(self.statuses),
            "record_missing": {
                "references": self.missing_references,
                "telemetry": self.missing_telemetry,
            },
            "lp_status_ticks": dict(self.lp_statuses),
            "lp_case_ticks": dict(self.cases),
            "sas_compute_us": percentiles_us(self.compute_ns),
            "warm_start": {
                case: (self.cases.get(case, 0) / n_lp if n_lp else 0.0)
                for case in ("optimal", "primal_feasible", "dual_feasible", "two_phase")
            },
        }


def count_lines(summary: dict[str, Any]) -> list[str]:
    """Ticks per SAS status and per LP case, one line each, most frequent first."""
    lines = []
    for label, key in (("SAS status", "sas_status_ticks"), ("LP case", "lp_case_ticks")):
        counts = summary.get(key) or {}
        text = ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
        lines.append(f"ticks per {label}: {text or '-'}")
    return lines


@dataclass
class RunResult:
    """Outcome of :func:`simulate`.

    Attributes:
        completed: Whether every tick ran.
        verdict: What the run proved.
        summary: The summary JSON content.
        cycle_ns: SAS compute time of each cycle [ns].
        lp_ns: LP solve time of each cycle [ns].
        preflight: The pre-flight the run started from (or was refused by).
    """

    completed: bool
    verdict: Verdict
    summary: dict[str, Any]
    cycle_ns: list[int] = field(default_factory=list)
    lp_ns: list[int] = field(default_factory=list)
    preflight: Preflight | None = None


def references_of(scenario: Scenario) -> list[CartesianReference]:
    """Every nominal reference of the scenario's line planner, tick 0 first."""
    planner = CartesianPlanner(scenario.planner)
    return [planner.reference(tick) for tick in range(planner.n_ticks)]


def run_preflight(
    model: RobotModel, scenario: Scenario, references: Sequence[CartesianReference]
) -> Preflight:
    """:func:`sas_stack.run.preflight.preflight` with the scenario's seed and branch selection.

    Raises:
        StartPoseError: The start pose has no IK solution (exit code 2).
    """
    return preflight(
        model, references, scenario.initial_q, scenario.branch, where=str(scenario.source)
    )


def initial_state(model: RobotModel, scenario: Scenario, ref0: CartesianReference) -> np.ndarray:
    """The configured start configuration [rad]: the first reference's IK nearest the seed.

    Raises:
        StartPoseError: The start pose has no IK solution.
    """
    configs = start_configurations(model, ref0, scenario.initial_q, str(scenario.source))
    return configs[0]


def simulate(
    scenario: Scenario,
    model: RobotModel,
    sas_enabled: bool = True,
    trace_path: Path | None = None,
    observers: Sequence[Callable[[CartesianReference, SasOutput], None]] = (),
    stop_on_violation: bool = True,
    references: Sequence[CartesianReference] | None = None,
) -> RunResult:
    """Run ``scenario`` tick by tick, after its pre-flight.

    Args:
        scenario: What to run.
        model: Robot model.
        sas_enabled: SAS on, or plain IK of the nominal trajectory.
        trace_path: Write the trace CSV there, if given.
        observers: Called with (reference, output) after every cycle.
        stop_on_violation: End the run at the first command the controller would reject, as
            the controller does (default); False keeps computing, for comparisons.
        references: The nominal trajectory (default: the scenario's line planner).

    Raises:
        StartPoseError: The start pose has no IK solution.
    """
    references = references_of(scenario) if references is None else references
    check = run_preflight(model, scenario, references)
    q_start = (check.chosen or check.configured).q_start
    cycle = SasCycle(model, scenario.params, enabled=sas_enabled)
    state = SasState.initial(q_start)
    recorder = RunRecorder(
        scenario, model, "on" if sas_enabled else "off", q_start, trace_path, stop_on_violation
    )
    recorder.preflight = check.as_dict()
    lp_ns: list[int] = []
    completed, stop_reason = check.ok, None
    try:
        if not check.ok:
            recorder.external = check.reason
            stop_reason = check.reason.message
        by_tick = {ref.tick: ref for ref in references}
        last = references[-1].tick if references else None
        dt = scenario.params.dt
        runner = HybridRunner(cycle, state, references[0].tick if references else 0)
        intake = ReferenceIntake(dt)  # the SAS service's checks where references enter
        for ref in references:
            intake.add(ref)
        stopped = False
        while check.ok and references and not runner.finished and not stopped:
            needed = runner.needed(last)
            fault = intake.first_fault(max(needed)) if needed else None
            reason = fault_stop_reason(fault, runner.robot_tick) if fault else None
            for planned in runner.step(by_tick, last, reason):
                out, ref = planned.output, planned.at.reference
                clock = planned.clock
                tel = telemetry_of(
                    out, planned.compute_ns, clock.s * dt, clock.rate, clock.rate_change
                )
                reason = recorder.record(ref, out.command, tel, out.halt)
                for observer in observers:
                    observer(ref, out)
                if out.lp_case is not None:
                    lp_ns.append(out.lp_ns)
                if reason is not None and stop_on_violation:
                    completed, stop_reason = False, f"controller stop: {reason.message}"
                    stopped = True
                    break
        recorder.replays = runner.replays
    finally:
        recorder.close()
    summary = recorder.summary(completed, stop_reason)
    verdict = recorder.verdict(completed, stop_reason)
    return RunResult(completed, verdict, summary, recorder.compute_ns, lp_ns, check)
