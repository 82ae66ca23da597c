"""``sas-stack bench --stack``: the distributed stack in realtime timing, measured.

It runs a long back-and-forth version of paper-test1 (through the wrist singularity on every
leg, SAS on) at the requested tick rate for about the requested time, then reports the command
latency (from the latest robot state published to the command's arrival at the robot, on the
emulator's clock), deadline misses (the link's), the emulator's own loop overruns (apart),
controller stops, the CPU share of every process, and the share of each CPU's time the
hypervisor gave to others (steal: on a virtual machine, the floor under the emulator's
overruns; compare with ``cyclictest``, README).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from sas_stack.run.launcher import new_run_dir, run_stack
from sas_stack.run.options import StackOptions
from sas_stack.run.scheduling import pin_launcher

LEG = ([0.65, 0.83, 1.12], [-0.2, 0.83, 1.12])  # paper-test1's line
LEG_SECONDS = 2.4  # one leg at 0.4 m/s with its rise and stop, about


def bench_scenario(seconds: float, rate: float) -> str:
    """TOML of a polyline going back and forth along paper-test1's line for ``seconds``."""
    legs = max(1, math.ceil(seconds / LEG_SECONDS))
    points = [LEG[i % 2] for i in range(legs + 1)]
    return "\n".join(
        [
            f'description = "bench: {legs} legs of paper-test1 at {rate:g} Hz"',
            'bounds = "paper"',
            "[path]",
            'kind = "polyline"',
            f"points = {json.dumps(points)}",
            "[time_law]",
            "speed = 0.4",
            "acceleration = 2.0",
            "jerk = 20.0",
            "dwell = 0.1",
            "[orientation]",
            "rpy_deg = [90.0, 0.0, 90.0]",
            "[robot]",
            "initial_q_deg = [36.0, 0.0, -4.0, 93.0, 54.0, -95.0]",
            "[sas.cycle]",
            f"dt = {1.0 / rate!r}",
            "",
        ]
    )


def bench_stack(
    seconds: float,
    rate: float,
    listen: str,
    json_path: Path | None,
    monitor: bool = True,
    floor: bool = True,
    time_scaling: str | None = None,
    max_deviation: float | None = None,
    **link: Any,
) -> int:
    """Run the benchmark and print (and optionally write) its figures; returns the exit code.

    ``link`` holds :class:`StackOptions`' link fields (``link``, ``lead``,
    ``deadline_policy``, ``planner_window``). ``floor``: with the sync link, also measure the
    host's floor right after (:func:`_floor`). ``time_scaling`` ("on", "off", None: the
    configuration's) and ``max_deviation`` [deg] set the hybrid, as ``sas-stack run``'s flags;
    the report says whether it ran (the run's summary).
    """
    folder = new_run_dir(Path("runs"))
    scenario = folder / "bench-scenario.toml"
    scenario.write_text(bench_scenario(seconds, rate))
    opts = StackOptions(
        scenario=str(scenario),
        timing="realtime",
        listen=[listen],
        runs_dir=folder,
        quiet=False,
        monitor=monitor,
        time_scaling=time_scaling,
        max_deviation=max_deviation,
        **link,
    )
    pin_launcher(opts)
    result = run_stack(opts)
    report = _report(result, opts, rate, monitor)
    _print_report(report, opts, rate, monitor)
    if opts.link == "sync" and floor:
        report.update(_floor(opts, rate, report["seconds"], report["deadline_miss_fraction"]))
    if json_path:
        json_path.write_text(json.dumps(report, indent=2) + "\n")
    return result.exit_code


def _report(result, opts: StackOptions, rate: float, monitor: bool) -> dict[str, Any]:
    """The bench's figures from the run's summary."""
    s = result.summary
    stop = s.get("controller_stop") or {}
    controller = s.get("controller") or {}
    ticks = int(controller.get("tick") or s["cycles"])
    cpu = s.get("cpu_percent", {})
    report: dict[str, Any] = {
        "rate_hz": rate,
        "link": opts.link,
        "lead_ticks": opts.lead if opts.link == "lead" else 0,
        "deadline_policy": opts.deadline_policy,
        "monitor": monitor,
        "time_scaling": bool((s.get("time_scaling") or {}).get("enabled")),  # what ran
        "ticks": ticks,
        "seconds": ticks / rate,
        "latency_us": s.get("latency_us") or {},
        "deadline_misses": s.get("deadline_misses"),
        "deadline_miss_fraction": (s.get("deadline_misses") or 0) / max(1, ticks),
        "overruns": controller.get("overruns"),
        "overrun_fraction": (controller.get("overruns") or 0) / max(1, ticks),
        "lateness_us": controller.get("lateness_us") or {},
        "sas_compute_us": s.get("sas_compute_us") or {},
        "slack_us": controller.get("slack_us") or {},
        "early_commands": controller.get("early_commands"),
        "controller_stops": int(bool(stop)),
        "watchdog_stops": int(stop.get("kind") == "communication"),
        "controller_stop": stop or None,
        "cpu_percent": cpu,
        "cpu_percent_total": sum(cpu.values()),
        "host_steal_percent": s.get("host_steal_percent") or {},
        "completed": s["completed"],
        "run_dir": str(result.run_dir),
    }
    return report


def _print_report(report: dict[str, Any], opts: StackOptions, rate: float, monitor: bool) -> None:
    """The bench's figures on the terminal."""
    stop = report["controller_stop"] or {}
    cpu = report["cpu_percent"]
    print(
        f"stack bench: {rate:g} Hz, {report['ticks']} ticks ({report['seconds']:.1f} s),"
        f" {opts.link} link"
        + (f" (lead {opts.lead})" if opts.link == "lead" else "")
        + f", deadline policy {opts.deadline_policy}, monitor {'on' if monitor else 'off'},"
        f" time scaling {'on' if report['time_scaling'] else 'off'}"
    )
    for label, key in (
        ("command latency", "latency_us"),
        ("emulator lateness", "lateness_us"),
        ("SAS compute", "sas_compute_us"),
    ):
        lat = report[key]
        if lat:
            print(
                f"  {label} [us]: p50 {lat['p50']:.0f}  p99 {lat['p99']:.0f}  "
                f"p99.9 {lat['p999']:.0f}  max {lat['max']:.0f}"
            )
    slack = report["slack_us"]
    if slack:
        print(
            f"  command slack before its deadline [us]: min {slack['min']:.0f}  p0.1"
            f" {slack['p001']:.0f}  p1 {slack['p01']:.0f}  p50 {slack['p50']:.0f}"
        )
    print(
        f"  deadline misses: {report['deadline_misses']} "
        f"({100 * report['deadline_miss_fraction']:.4f} %), emulator overruns:"
        f" {report['overruns']} ({100 * report['overrun_fraction']:.4f} %),"
        f" controller stops: {report['controller_stops']}"
        + (f" ({stop.get('message')})" if stop else "")
    )
    print(
        "  CPU [% of one core]: "
        + ", ".join(f"{name} {value:.1f}" for name, value in sorted(cpu.items()))
        + f"; total {report['cpu_percent_total']:.1f}"
    )
    steal = report["host_steal_percent"]
    if steal:
        # a stolen virtual CPU stops even real-time threads: overruns then are the host's
        print(
            "  CPU time stolen by the hypervisor [%]: "
            + ", ".join(f"{name} {value:.2f}" for name, value in sorted(steal.items()))
        )


def _floor(opts: StackOptions, rate: float, seconds: float, stack_fraction: float) -> dict:
    """The host's floor (:mod:`sas_stack.run.floor`), right after the stack, as the stack ran.

    The same rate and deadline, the same CPUs (robot_sim's and the SAS service's) and the same
    priorities (robot_sim's SCHED_FIFO; the SAS's, on its Zenoh threads), for as long as
    the stack ran. Printed beside the stack's misses; the ratio is the stack's own share.
    """
    from sas_stack.run.floor import measure_floor
    from sas_stack.run.stack import free_port

    plan = opts.cpu_plan or {}
    robot_priority = min(99, opts.rt_priority + 10) if opts.rt_priority > 0 else 0
    reply_priority = opts.rt_priority  # its Zenoh threads' (the SAS's --io-priority if isolated)
    try:
        floor = measure_floor(
            max(1.0, seconds),
            rate,
            plan.get("robot_sim"),
            plan.get("sas_service"),
            robot_priority,
            reply_priority,
            free_port(),
        )
    except RuntimeError as exc:
        print(f"  floor: not measured ({exc})")
        return {"floor_error": str(exc)}
    stack_percent = 100.0 * stack_fraction
    ratio = stack_percent / floor.miss_percent if floor.miss_percent > 0 else None
    lat = floor.latency_us
    print(
        f"  floor (bare Zenoh state → reply, same rate, CPUs, priorities, {floor.ticks} ticks):"
        f" misses {floor.misses} ({floor.miss_percent:.4f} %); reply latency [us] p50"
        f" {lat.get('p50', 0):.0f}  p99 {lat.get('p99', 0):.0f}  p99.9 {lat.get('p999', 0):.0f}"
        f"  max {lat.get('max', 0):.0f}"
    )
    print(
        f"  stack misses {stack_percent:.4f} % against the floor's {floor.miss_percent:.4f} %:"
        + (f" x{ratio:.2f}" if ratio is not None else " the floor missed none")
    )
    return {
        "floor_ticks": floor.ticks,
        "floor_misses": floor.misses,
        "floor_miss_percent": floor.miss_percent,
        "floor_latency_us": lat,
        "stack_miss_percent": stack_percent,
        "stack_to_floor_miss_ratio": ratio,
    }
