"""The command line of each node the launcher starts, from the run's options: pure.

Each function returns an argv (``python -m <node> ...``); ``connect`` is a node's Zenoh config,
prefix and supervision flags (``Stack._connect_args``), ``bounds`` and ``rate`` what every
node gets besides (:func:`node_args`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from planner.config import default_window_ticks
from sas_stack.config import Scenario
from sas_stack.run.options import StackOptions

PLANNER_EXAMPLE = (
    Path(__file__).resolve().parents[2] / "planner" / "examples" / "external_planner.py"
)


def node_args(scenario: Scenario) -> tuple[list[str], list[str]]:
    """Arguments every node gets besides its Zenoh config: bound set, tick rate."""
    bounds = ["--bounds", scenario.bounds_name] if scenario.bounds_name != "inline" else []
    rate = ["--rate", repr(1.0 / scenario.params.dt)]  # the tick of the scenario, for all
    return bounds, rate


def monitor_argv(opts: StackOptions, scenario: Scenario, connect: list[str], out: Path) -> list:
    """``monitor.node``, recording to ``out``, with its live views if asked."""
    bounds, rate = node_args(scenario)
    view = ["--view"] if opts.view else []
    if opts.serve_web:
        view += ["--serve-web", "--web-host", opts.web_host]
        view += ["--web-port", str(opts.web_port)] if opts.web_port else []
        view += ["--grpc-port", str(opts.grpc_port)] if opts.grpc_port else []
    out_args = ["--out", str(out)]
    return [sys.executable, "-m", "monitor.node", *connect, *bounds, *rate, *out_args, *view]


def priorities(opts: StackOptions, isolated: bool) -> tuple[list[str], list[str]]:
    """The real-time flags of (robot_sim, sas_service); ``isolated``: the SAS has a CPU.

    The control loop (robot and SAS) runs under SCHED_FIFO in realtime timing, if permitted;
    the emulator (the controller's clock) above the SAS: a SAS catching up on its lead never
    delays the clock. A SAS service with a CPU of its own needs no real-time class, and must
    not have one: catching up on its lead it can compute for a second on end, and Linux
    throttles a real-time CPU hog for 50 ms of every second (sched_rt_runtime_us). (Its Zenoh
    threads do get it, so that a reply is written out at once, not when the SAS's cycle next
    sleeps; in the sync link, which computes one cycle per robot state and never a second on
    end, the compute thread gets the priority below: another process on its CPU must not
    delay a reply, 20 misses in a row stop the robot.)
    """
    realtime = opts.timing == "realtime" and opts.rt_priority > 0
    rt = ["--rt-priority", str(opts.rt_priority)] if realtime and not isolated else []
    if realtime and isolated:
        rt = ["--io-priority", str(opts.rt_priority)]
        if opts.link == "sync":
            rt += ["--rt-priority", str(max(1, opts.rt_priority - 1))]
    rt_robot = ["--rt-priority", str(min(99, opts.rt_priority + 10))] if realtime else []
    return rt_robot, rt


def robot_sim_argv(
    opts: StackOptions, scenario: Scenario, connect: list[str], rt: list[str]
) -> list[str]:
    """``robot_sim.node`` with the run's timing, deadline policy and a queue for the lead."""
    bounds, rate = node_args(scenario)
    return [
        sys.executable,
        "-m",
        "robot_sim.node",
        *connect,
        "--timing",
        opts.timing,
        "--lockstep-timeout",
        repr(opts.lockstep_timeout),
        "--deadline-policy",
        opts.deadline_policy,
        "--queue",  # room for every command the SAS may send ahead
        str(max(2048, opts.lead + 64)),
        *(["--inject-stall", opts.inject_stall] if opts.inject_stall else []),
        *bounds,
        *rate,
        *rt,
    ]


def sas_service_argv(
    opts: StackOptions, scenario: Scenario, connect: list[str], rt: list[str]
) -> list[str]:
    """``sas_service.node`` with the run's scenario, SAS mode, hybrid and link."""
    bounds, _ = node_args(scenario)
    return [
        sys.executable,
        "-m",
        "sas_service.node",
        *connect,
        "--scenario",
        str(scenario.source),
        *bounds,
        "--sas",
        opts.sas,
        *(["--time-scaling", opts.time_scaling] if opts.time_scaling else []),
        *(["--max-deviation", repr(opts.max_deviation)] if opts.max_deviation is not None else []),
        "--link",
        opts.link,
        "--lead",
        str(opts.lead),
        *rt,
    ]


def planner_argv(
    opts: StackOptions, scenario: Scenario, connect: list[str], config: Path
) -> list[str] | None:
    """The planner's command line (None: the user starts their own, ``--planner none``).

    ``config`` is the planner's Zenoh config file, for a command line of the user's
    (``{config}`` in it).
    """
    scen = ["--scenario", str(scenario.source)]
    ticks = opts.planner_window
    if ticks is None:  # the planner's default for this run's lead: twice it, at least
        ticks = default_window_ticks(scenario.params.dt, opts.lead)
    window = ["--window-ticks", str(ticks)]
    planner = [sys.executable, "-m", "planner.node", *connect, *scen, *window]
    if opts.planner == "line":
        return planner
    if opts.planner.startswith("csv:"):
        return [*planner, "--csv", opts.planner[4:]]
    if opts.planner == "external":
        # the example knows only Zenoh's flags, not the project's supervision flags
        plain = connect[: connect.index("--supervised")]
        window = [] if opts.planner_window is None else ["--window", str(opts.planner_window)]
        return [sys.executable, str(PLANNER_EXAMPLE), *plain, *window]
    # "none": the user runs their own planner, which must declare <prefix>/alive/planner,
    # with the planner's Zenoh config (printed by run_stack), or gives its command line
    if opts.planner == "none" and opts.planner_command:
        return [arg.replace("{config}", str(config)) for arg in opts.planner_command]
    return None
