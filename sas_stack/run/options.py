"""What ``sas-stack run`` is asked for and what it returns: options, result, failure."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sas_base import wire
from sas_stack.run.capture import Capture


class StackFailure(Exception):
    """A process crashed, hung or never came up (exit code 4)."""


@dataclass
class StackOptions:
    """What ``sas-stack run`` was asked for."""

    scenario: str
    sas: str = "on"
    time_scaling: str | None = None  # "on", "off" or None: the configuration's
    max_deviation: float | None = None  # [deg] the hybrid's budget; None: the configuration's
    timing: str = "lockstep"
    planner: str = "line"
    bounds: str | None = None
    trace: Path | None = None
    summary: Path | None = None
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    prefix: str = "sas"
    start_sim: bool = True
    runs_dir: Path = Path("runs")
    startup_timeout: float = 30.0
    compile_timeout: float = 120.0  # the SAS service's first start compiles its kernels
    hang_timeout: float = 15.0
    quiet: bool = False
    rt_priority: int = 20
    lockstep_timeout: float = 10.0
    monitor: bool = True
    view: bool = False
    serve_web: bool = False
    web_host: str = "127.0.0.1"  # --serve-web: the address the web viewer and relay bind
    web_port: int | None = None  # None: a free port
    grpc_port: int | None = None
    extra_env: dict[str, str] = field(default_factory=dict)
    # per role, more Zenoh ids admitted as it: sessions started on purpose with a copy of its
    # config and one of these ids (a fault injector); any other copy of a config gets nothing
    extra_zids: dict[str, list[str]] = field(default_factory=dict)
    link: str = "lead"  # the SAS service's link mode (docs/wire.md): lead or sync
    lead: int = wire.DEFAULT_LEAD  # lead link: ticks computed ahead [ticks]
    deadline_policy: str = "franka"  # robot_sim's missed-deadline policy (realtime)
    inject_stall: str | None = None  # tests: "TICK:COUNT" commands robot_sim treats as late
    planner_window: int | None = None  # the planner's window [ticks] (None: its default)
    planner_command: list[str] | None = None  # with planner "none": started with {config}
    capture_bus: bool = False  # the launcher also captures the 500 Hz streams (check-planner)
    isolate_sas: bool = True  # realtime: the SAS service alone on a CPU (cpu_plan)
    cpu_plan: dict[str, set[int]] | None = None  # computed before the CLI pins itself
    keys_dir: Path | None = None  # certificates of ``sas-stack keys``: mutual TLS
    zenoh_config: Path | None = None  # the router's base Zenoh config (``run --config``)
    robot_endpoint: str | None = None  # with --no-sim: robot_sim's private listener


@dataclass
class StackResult:
    """Outcome of :func:`run_stack`."""

    exit_code: int
    summary: dict[str, Any]
    run_dir: Path
    capture: Capture | None = None  # what the launcher saw on the bus (None: refused)
    unwritten: list[str] = field(default_factory=list)  # records not written (disk full), why
