"""``sas-stack run``: the whole stack as separate processes over Zenoh, with one command.

It opens an embedded Zenoh router (on 127.0.0.1 by default), starts ``sas-robot-sim``,
``sas-service`` and a planner with their logs in ``runs/<timestamp>/``, waits for their
liveliness tokens, switches the SAS on or off with a query, resets the robot to the IK of the
first reference and starts it, records every reference, command and telemetry sample, and
ends when the controller reports FINISHED or STOPPED. A process that dies or a stack that makes
no progress ends the run with a clear message and exit code 4; SIGINT/SIGTERM stop everything.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planner.csv_replay import ReplayError, load_references
from sas_base import node, wire
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference
from sas_service.core.modes import enabled
from sas_stack.config import (
    Scenario,
    load_scenario,
    with_max_deviation,
    with_sas_mode,
    with_time_scaling,
)
from sas_stack.run.capture import query, write_measured
from sas_stack.run.options import StackFailure, StackOptions, StackResult
from sas_stack.run.preflight import Preflight
from sas_stack.run.records import RECORD_TIMEOUT, Records, collect_records, halted_records
from sas_stack.run.scheduling import host_cpu_times, steal_percent
from sas_stack.run.simulate import (
    RunRecorder,
    references_of,
    run_preflight,
    start_configurations,
)
from sas_stack.run.stack import Stack
from sas_stack.run.summary import Outcome, exit_code, print_outcome, summarize, write_summary

RUN_DIR_MODE = 0o700  # a run folder: its owner's only (logs, records, the nodes' Zenoh configs)
LOST_EXIT_WAIT = 0.5  # [s] a node whose token went is given this long to be reaped (lockstep)


RECORD_UMASK = 0o077  # while a run is under way: every file the stack writes is 0600, each


def new_run_dir(root: Path) -> Path:
    """``root/<UTC timestamp>``, unique, mode :data:`RUN_DIR_MODE` whatever the umask."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    run_dir = root / stamp
    root.mkdir(parents=True, exist_ok=True)
    run_dir.mkdir(mode=RUN_DIR_MODE, exist_ok=False)
    os.chmod(run_dir, RUN_DIR_MODE)  # mkdir's mode passes through the umask
    return run_dir


@contextlib.contextmanager
def record_umask() -> Iterator[None]:
    """Within: the process's umask is :data:`RECORD_UMASK` (the nodes started inherit it)."""
    previous = os.umask(RECORD_UMASK)
    try:
        yield
    finally:
        os.umask(previous)


def _check_endpoints(opts: StackOptions) -> None:
    """Every endpoint of ``opts`` is a Zenoh endpoint (before any folder or process exists)."""
    named = [("--listen", e) for e in opts.listen]
    named += [("--robot-endpoint", opts.robot_endpoint)] if opts.robot_endpoint else []
    for option, endpoint in named:
        if not node.valid_endpoint(endpoint):
            raise node.NodeError(
                f"{option} {endpoint!r}: not a zenoh endpoint (e.g. tcp/127.0.0.1:7447)"
            )


def run_stack(
    opts: StackOptions,
    stop: node.StopFlag | None = None,
    on_running: Callable[[Stack], None] | None = None,
) -> StackResult:
    """Run a scenario through the distributed stack (see module docstring).

    ``on_running`` is called (in a thread) once the robot has started, with the stack: tests
    use it to inject faults. Every file and folder the run writes is its owner's only
    (:func:`record_umask`).
    """
    with record_umask():
        return _run_stack(opts, stop, on_running)


def _run_stack(
    opts: StackOptions,
    stop: node.StopFlag | None,
    on_running: Callable[[Stack], None] | None,
) -> StackResult:
    scenario = with_sas_mode(load_scenario(opts.scenario, bounds_name=opts.bounds), opts.sas)
    if opts.time_scaling is not None:
        scenario = with_time_scaling(scenario, opts.time_scaling == "on")
    if opts.max_deviation is not None:
        scenario = with_max_deviation(scenario, opts.max_deviation)
    model = RobotModel(urdf_path())
    _check_endpoints(opts)
    known = _known_references(opts, scenario)
    # the pre-flight, before any process starts or anything moves
    check = run_preflight(model, scenario, known) if known is not None else None
    run_dir = new_run_dir(opts.runs_dir)
    say = (lambda *a: None) if opts.quiet else (lambda *a: print(*a, flush=True))
    if check is not None and not check.ok:
        say(f"run folder: {run_dir}")
        return _refused(opts, scenario, model, check, run_dir, say)
    stop = stop or node.StopFlag()
    try:
        stack = Stack(opts, scenario, run_dir)
    except node.NodeError:
        shutil.rmtree(run_dir, ignore_errors=True)  # nothing ran: no folder left behind
        raise
    say(f"run folder: {run_dir}")
    if opts.planner == "none":
        planner_config = stack.access.node_configs["planner"]
        say(f"waiting for your planner; give it the Zenoh config {planner_config}")
    failure: str | None = None
    interrupted = False
    records = Records()
    motion = _Motion()
    try:
        _start_motion(stack, model, check, stop, say, motion)
        _follow_motion(stack, stop, on_running, motion)
        records = collect_records(stack, RECORD_TIMEOUT)
    except StackFailure as exc:
        failure = str(exc)
        # a robot still moving (a lockstep robot waits for the dead node) brakes first
        records = halted_records(stack, f"the launcher stops the run: {failure}"[:200])
    except KeyboardInterrupt:
        interrupted = True
        records = halted_records(stack, "operator interrupt (Ctrl-C or SIGTERM)")
    finally:
        codes = stack.stop()
        stack.close()
    if interrupted or stop.is_set():
        say("interrupted: every process stopped")
        failure = failure or "interrupted"
    records.fill_references(stack.capture, known)
    outcome = Outcome(
        records.report,
        records.sas_report,
        failure,
        codes,
        motion.cpu,
        motion.steal,
        motion.q_start,
        records.executed,
    )
    return _judged(opts, scenario, model, stack, outcome, check, records, say)


@dataclass
class _Motion:
    """What the launcher measured of the motion: start pose, CPU shares, the host's steal."""

    q_start: Any = None
    cpu: dict[str, float] = field(default_factory=dict)
    steal: dict[str, float] = field(default_factory=dict)


def _start_motion(
    stack: Stack, model: RobotModel, check: Preflight | None, stop, say, motion: _Motion
) -> None:
    """Start the nodes, switch the SAS, reset and start the robot (its pose in ``motion``)."""
    opts, scenario = stack.opts, stack.scenario
    if opts.monitor:
        stack.start_monitor()
        stack.wait_alive(["monitor"], stop)
    stack.start()
    names = ["sas_service", "planner", "robot_sim"]  # with --no-sim: started elsewhere
    names += ["monitor"] if opts.monitor else []
    stack.wait_alive(names, stop)
    say(f"stack alive: {', '.join(sorted(names))}")
    switch = b"on" if enabled(opts.sas) else b"off"  # "paper" is on, with its parameters
    answer = query(stack.session, stack.keys.sas_enabled, switch)
    if not answer or answer.get("enabled") != enabled(opts.sas):
        raise StackFailure(f"sas_service did not switch the SAS {opts.sas}: {answer}")
    ref0 = _wait_first_reference(stack, stop)
    if check is not None:
        seed = check.chosen.q_start
    else:  # the planner's path is not known in advance: the start pose only
        seed = start_configurations(model, ref0, scenario.initial_q, str(scenario.source))[0]
    motion.q_start = seed
    for request in ({"op": "reset", "q": seed.tolist()}, {"op": "start"}):
        answer = query(stack.session, stack.keys.robot_control, wire.encode_json(request))
        if not answer or not answer.get("ok"):
            raise StackFailure(f"robot_sim refused {request['op']}: {answer}")


def _follow_motion(stack: Stack, stop, on_running, motion: _Motion) -> None:
    """Wait for the motion's end; the CPU each process used and the host's steal meanwhile."""
    started = time.monotonic()
    cpu0, host0 = stack.cpu_seconds(), host_cpu_times()
    if on_running is not None:
        threading.Thread(target=on_running, args=(stack,), daemon=True).start()
    _wait_end(stack, stop)
    stack.check_monitor()  # a monitor that died near the end is still an alarm
    elapsed = time.monotonic() - started
    cpu1 = stack.cpu_seconds()
    motion.cpu = {k: 100.0 * (cpu1[k] - cpu0.get(k, 0.0)) / elapsed for k in cpu1}
    motion.steal = steal_percent(host0, host_cpu_times())


def _judged(opts, scenario, model, stack, outcome, check, records, say) -> StackResult:
    """The verdict and the run folder's records: summary, trace, measured joints."""
    unwritten: list[str] = []
    summary = summarize(opts, scenario, model, stack, outcome, stack.run_dir, unwritten)
    run_dir = stack.run_dir
    try:
        write_measured(stack.capture, run_dir / "measured.csv")
    except OSError as exc:
        (run_dir / "measured.csv").unlink(missing_ok=True)
        unwritten.append(f"measured.csv: {exc.strerror or exc}")
    summary["preflight"] = check.as_dict() if check is not None else None
    summary["records"] = records.sources  # where each record of the trace came from
    summary["unwritten"] = list(unwritten)
    unwritten += write_summary(opts, summary, run_dir)
    code = exit_code(summary, outcome.failure)
    print_outcome(summary, say)
    if unwritten:
        code = node.EXIT_STACK_FAILURE  # the run's record is not whole: never a plain verdict
    return StackResult(code, summary, run_dir, stack.capture, unwritten)


def _known_references(opts: StackOptions, scenario: Scenario) -> list[CartesianReference] | None:
    """The references the run's own planner will send, when known in advance (else None)."""
    if opts.planner == "line":
        return references_of(scenario)
    if opts.planner.startswith("csv:"):
        try:
            return load_references(Path(opts.planner[4:]), scenario.params.dt)
        except ReplayError as exc:
            raise node.NodeError(f"--planner {opts.planner}: {exc}") from None
    return None  # an external planner's path is not known before it is sent


def _refused(opts, scenario, model, check: Preflight, run_dir: Path, say) -> StackResult:
    """The pre-flight failed: nothing is started, the summary says why."""
    recorder = RunRecorder(scenario, model, opts.sas, check.configured.q_start)
    recorder.external = check.reason
    recorder.preflight = check.as_dict()
    summary = recorder.summary(False, check.reason.message)
    summary.update({"timing": opts.timing, "planner": opts.planner, "run_dir": str(run_dir)})
    summary.update({"controller_stop": None, "failure": None, "alarms": [], "exit_codes": {}})
    unwritten = write_summary(opts, summary, run_dir)
    print(summary["verdict"]["message"], file=sys.stderr, flush=True)
    for line in check.lines():
        say(f"  {line}")
    code = node.EXIT_STACK_FAILURE if unwritten else node.EXIT_VIOLATION
    return StackResult(code, summary, run_dir, unwritten=unwritten)


def _wait_first_reference(stack: Stack, stop: node.StopFlag):
    deadline = time.monotonic() + stack.opts.startup_timeout
    while 0 not in stack.capture.references:
        stack.check_processes()
        if stop.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise StackFailure("no reference for tick 0 from the planner")
        time.sleep(0.01)
    decoded = wire.decode_reference(stack.capture.references[0])
    if isinstance(decoded, wire.Rejection):
        raise StackFailure(f"first reference rejected: {decoded.reason}")
    return decoded.reference


def _exited(stack: Stack, names: set[str]) -> bool:
    """Whether one of the nodes ``names`` (their tokens gone) exits within LOST_EXIT_WAIT.

    A killed node's token may go before its process is reaped: its exit code says more.
    """
    deadline = time.monotonic() + LOST_EXIT_WAIT
    while time.monotonic() < deadline:
        if any(stack.processes[n].poll() is not None for n in names if n in stack.processes):
            return True
        time.sleep(0.01)
    return False


def _wait_end(stack: Stack, stop: node.StopFlag) -> None:
    last_progress = time.monotonic()
    while True:
        state = stack.capture.state
        if state is not None and state.status in (
            wire.RobotStatus.FINISHED,
            wire.RobotStatus.STOPPED,
        ):
            if state.status is wire.RobotStatus.STOPPED:
                time.sleep(0.1)  # let the stop alarm arrive
                # a control-path node that died is why the watchdog stopped the robot: the
                # failure, not a plain controller stop (the process may be noticed only now)
                for name, process in stack.processes.items():
                    code = process.poll()
                    if name != "monitor" and code not in (None, 0):
                        log_path = stack.run_dir / (name + ".log")
                        raise StackFailure(f"{name} exited with code {code} (log: {log_path})")
            return
        if stop.is_set():
            raise KeyboardInterrupt
        try:
            stack.check_processes(motion=True)
        except StackFailure:
            # a node died: give the controller's watchdog time to stop the robot, then fail;
            # in the lead link the robot first runs out the commands it holds (`lead` ticks)
            queued = stack.opts.lead * stack.scenario.params.dt if stack.opts.link == "lead" else 0
            deadline = time.monotonic() + 0.5 + queued
            while time.monotonic() < deadline:
                state = stack.capture.state
                if state is not None and state.status is wire.RobotStatus.STOPPED:
                    break
                time.sleep(0.01)
            raise
        lost = stack.capture.lost & {"robot_sim", "sas_service"}
        if lost and stack.opts.timing == "lockstep":
            if _exited(stack, lost):
                continue  # a killed node: check_processes says so, with its exit code
            raise StackFailure(f"node lost: {', '.join(sorted(lost))}")
        if stack.capture.progress.wait(0.1):
            stack.capture.progress.clear()
            last_progress = time.monotonic()
        elif time.monotonic() - last_progress > stack.opts.hang_timeout:
            raise StackFailure(f"no progress for {stack.opts.hang_timeout:.0f} s (hung process?)")
