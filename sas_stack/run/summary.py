"""The run's verdict and summary: what the robot executed, judged by the controller's checks."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sas_base import node, wire
from sas_base.checks import StopReason
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference
from sas_base.stats import percentiles_us
from sas_service.core.time_scaling import PathClock, reference_at
from sas_stack.run.capture import Capture
from sas_stack.run.options import StackOptions
from sas_stack.run.simulate import (
    RunRecorder,
    count_lines,
)


def write_summary(opts: StackOptions, summary: dict[str, Any], run_dir: Path) -> list[str]:
    """Write the summary (the run folder's and ``--summary``); the files it could not write."""
    text = json.dumps(summary, indent=2, default=str) + "\n"
    failed = []
    for path in [run_dir / "summary.json", *([opts.summary] if opts.summary else [])]:
        try:
            path.write_text(text)
        except OSError as exc:
            path.unlink(missing_ok=True)
            failed.append(f"{path if path.parent != run_dir else path.name}: {exc.strerror or exc}")
    return failed


@dataclass
class Outcome:
    """What the run left for its summary: reports, failure, exit codes, CPU, the record."""

    report: dict[str, Any]
    sas_report: dict[str, Any]
    failure: str | None
    codes: dict[str, int | None]
    cpu: dict[str, float]
    steal: dict[str, float]
    q_start: Any
    executed: dict[int, bytes] | None


def path_reference(
    payloads: dict[int, bytes],
    tel: wire.Telemetry,
    dt: float,
    decoded: dict[int, CartesianReference],
) -> CartesianReference | None:
    """The reference the SAS followed at ``tel``'s tick: the path at its s, on its clock.

    From the planner's references as captured (``payloads``, decoded once into ``decoded``);
    None if one it needs was not captured or does not decode.
    """
    clock = PathClock(tel.s / dt, tel.rate, tel.rate_change)
    base = math.floor(clock.s)
    for tick in (base, base + 1) if clock.s != base else (base,):
        if tick not in decoded:
            ref = wire.decode_reference(payloads[tick]) if tick in payloads else None
            if ref is None or isinstance(ref, wire.Rejection):
                return None
            decoded[tick] = ref.reference
    return reference_at(decoded, clock, tel.tick, dt)


def summarize(
    opts, scenario, model, stack, outcome: Outcome, run_dir: Path, unwritten: list[str]
) -> dict[str, Any]:
    """Judge what the robot executed with the controller's checks; the summary content.

    A file that cannot be written (a full disk) is added to ``unwritten``, with why; the
    judgement goes on without it.

    The commands are robot_sim's own record of what it accepted (``outcome.executed``), not
    the first payload seen on the bus; without that record, the bus's, up to the last one
    accepted.
    """
    report, sas_report, failure = outcome.report, outcome.sas_report, outcome.failure
    cap = stack.capture
    q0 = outcome.q_start if outcome.q_start is not None else scenario.initial_q
    trace_path = run_dir / "trace.csv"
    try:
        recorder = RunRecorder(scenario, model, opts.sas, q0, trace_path)
    except OSError as exc:  # a full disk: the run is judged all the same, without its trace
        unwritten.append(f"{trace_path.name}: {exc.strerror or exc}")
        recorder = RunRecorder(scenario, model, opts.sas, q0)
    writer = recorder.writer
    halt_info = (sas_report or {}).get("halt")
    halt = StopReason.from_dict(halt_info) if isinstance(halt_info, dict) else None
    try:
        rejected, last = _judge_commands(recorder, scenario, cap, outcome, halt)
    finally:
        recorder.close()
    if writer is not None and writer.error is not None:
        trace_path.unlink(missing_ok=True)  # no truncated trace is left to pass for a whole one
        unwritten.append(
            f"{trace_path.name} (its {writer.rows + writer.rows_lost - 1} rows):"
            f" {writer.error.strerror or writer.error}"
        )
    controller_stop = _controller_stop(report, cap)
    if controller_stop:
        recorder.external = StopReason.from_dict(controller_stop)
    if halt is not None and recorder.halt is None:
        recorder.halt = halt
    stop_reason = controller_stop.get("message") if controller_stop else None
    completed = failure is None and report.get("status") == "finished"
    summary = recorder.summary(completed, stop_reason or failure)
    judged = {"launcher_rejected": rejected, "last": last, "controller_stop": controller_stop}
    summary.update(_run_fields(opts, model, stack, outcome, run_dir, judged))
    if opts.trace and writer is not None and writer.error is None:
        try:
            opts.trace.write_bytes(trace_path.read_bytes())
        except OSError as exc:
            opts.trace.unlink(missing_ok=True)
            unwritten.append(f"{opts.trace}: {exc.strerror or exc}")
    return summary


def _judge_commands(
    recorder: RunRecorder, scenario, cap: Capture, outcome: Outcome, halt: StopReason | None
) -> tuple[int, int]:
    """Feed each executed command to ``recorder``: (payloads that did not decode, last tick).

    The robot executed the commands up to its last accepted one, not those after a stop; in
    realtime, a tick whose command came late ran on an extrapolated one: not executed.
    """
    report, sas_report, executed = outcome.report, outcome.sas_report, outcome.executed
    commands = executed if executed is not None else cap.commands
    rejected = 0
    last = report.get("last_command_tick") if report else None
    last = max(commands, default=-1) if last is None else int(last)
    missed = set(report.get("missed_ticks") or []) if report else set()
    # commands the SAS re-based on an extrapolation after a miss (sas_base.rejoin)
    rebased = set(((sas_report or {}).get("rejoin") or {}).get("rebased_ticks") or [])
    expected = 0
    decoded: dict[int, CartesianReference] = {}  # planner references, for path_reference
    for tick in sorted(commands):
        if tick > last:
            break
        if tick in missed:
            continue
        cmd = wire.decode_command(commands[tick])
        if isinstance(cmd, wire.Rejection):
            rejected += 1
            continue
        if tick != expected:  # lost on the way to the launcher (not to the robot)
            recorder.gap(cmd.command, tick - expected)
        expected = tick + 1
        # telemetry is best effort (dropped under congestion): the command is judged anyway
        ref = wire.decode_reference(cap.references[tick]) if tick in cap.references else None
        tel = wire.decode_telemetry(cap.telemetry[tick]) if tick in cap.telemetry else None
        if isinstance(ref, wire.Rejection) or isinstance(tel, wire.Rejection):
            rejected += 1
            ref = tel = None
        at_halt = halt if halt is not None and halt.tick == tick else None
        reference = ref.reference if ref is not None else None
        if tel is not None and not (tel.rate == 1.0 and tel.s == tel.t):
            # the hybrid played the path slower: the reference of this tick is the path
            # at the telemetry's s (what the SAS followed), not the planner's of the tick
            reference = path_reference(cap.references, tel, scenario.params.dt, decoded)
        if recorder.record(reference, cmd.command, tel, at_halt, tick in rebased) is not None:
            break
    return rejected, last


def _controller_stop(report: dict[str, Any], cap: Capture) -> dict[str, Any] | None:
    """robot_sim's stop reason: from its report, else (it is gone) from its own stop alarm."""
    if report:
        return report.get("stop_reason")
    stops = [
        a.get("reason")
        for a in cap.alarms
        if a.get("node") == "robot_sim"
        and a.get("kind") == "controller_stop"
        and isinstance(a.get("reason"), dict)
    ]
    return stops[-1] if stops else None


def _run_fields(
    opts, model, stack, outcome: Outcome, run_dir: Path, judged: dict[str, Any]
) -> dict[str, Any]:
    """What the stack's summary adds to the recorder's: the run, its nodes, its access.

    ``judged``: what :func:`_judge_commands` and :func:`_controller_stop` found.
    """
    report, cap = outcome.report, stack.capture
    return {
        "timing": opts.timing,
        "planner": opts.planner,
        "run_dir": str(run_dir),
        "controller": report,
        "controller_stop": judged["controller_stop"],
        "deadline_misses": report.get("deadline_misses"),
        "latency_us": report.get("latency_us"),
        "sas_service": outcome.sas_report,
        "alarms": cap.alarms,
        "alarm_counts": dict(cap.alarm_counts),
        "failure": outcome.failure,
        "exit_codes": outcome.codes,
        "cpu_percent": outcome.cpu,
        "host_steal_percent": outcome.steal,
        "launcher_rejected": judged["launcher_rejected"],
        "record": "robot_sim" if outcome.executed is not None else "bus",
        "max_tracking_error_m": _tracking_error(model, cap, judged["last"]),
        "sas_compute_us": _compute_times(cap),
        "access": {
            "authentication": "mutual TLS" if stack.access.tls else "user/password",
            "access_control": "router and robot_sim",
            "config_dir": str(stack.access.directory),
            "foreign_sessions": dict(stack.links.foreign),
            "watchers": len(stack.links.watchers),
        },
    }


def _tracking_error(model: RobotModel, cap: Capture, last: int) -> float | None:
    """Largest distance [m] of the tool at the emulator's measured joints from the path.

    The reference position of the same tick is the nominal path; this is the path tracking
    error of the paper's Table I (the servo loop lags the command), up to the ``last`` tick
    the robot executed a command of (not while it brakes after a stop). None when no tick has
    both.
    """
    worst = None
    for tick, q in list(cap.measured.items()):
        if tick > last:
            continue
        payload = cap.references.get(tick)
        ref = wire.decode_reference(payload) if payload is not None else None
        if ref is None or isinstance(ref, wire.Rejection):
            continue
        error = float(np.linalg.norm(model.forward(q)[0] - ref.reference.position_tool_in_base))
        worst = error if worst is None else max(worst, error)
    return worst


def _compute_times(cap: Capture) -> dict[str, float]:
    """Percentiles of the SAS cycle's compute time, from its telemetry (best effort)."""
    times = []
    for payload in list(cap.telemetry.values()):
        tel = wire.decode_telemetry(payload)
        if not isinstance(tel, wire.Rejection):
            times.append(tel.compute_ns)
    return percentiles_us(times)


def exit_code(summary: dict[str, Any], failure: str | None) -> int:
    """The run's exit code: 4 a stack failure, 3 not held, 0 held."""
    if failure is not None:
        return node.EXIT_STACK_FAILURE
    if not summary["verdict"]["held"]:
        return node.EXIT_VIOLATION
    return node.EXIT_OK


def print_outcome(summary: dict[str, Any], say) -> None:
    """The run's outcome on the terminal: ``say`` for the lines, stderr for a failure."""
    qd = " ".join(f"{v:.2f}" for v in summary["max_abs_qd"])
    say(
        f"{summary['scenario']}: SAS {summary['sas']}, {summary['timing']}, "
        f"{summary['cycles']} cycles; max |qd| per joint [rad/s]: {qd}"
    )
    stop = summary.get("controller_stop")
    if stop:
        print(f"CONTROLLER STOP: {stop['message']}", file=sys.stderr, flush=True)
    if summary.get("failure"):
        print(f"STACK FAILURE: {summary['failure']}", file=sys.stderr, flush=True)
    lat = summary.get("latency_us") or {}
    if lat and summary.get("timing") == "lockstep":  # the robot waits for each command
        say("command latency: not a deadline measure in lockstep (the robot waits); see realtime")
    elif lat:
        say(
            f"command latency [us]: p50 {lat['p50']:.0f} p99 {lat['p99']:.0f} "
            f"max {lat['max']:.0f}; deadline misses {summary['deadline_misses']}"
        )
    for line in count_lines(summary):
        say(line)
    verdict = summary["verdict"]
    if verdict["held"]:
        say("every joint bound, range and the path held at every tick")
    else:
        print(f"NOT HELD ({verdict['kind']}): {verdict['message']}", file=sys.stderr, flush=True)
