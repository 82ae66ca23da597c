"""The processes of one run and the router they connect to (:class:`Stack`).

The launcher's session is the run's router: it starts each node with its own Zenoh config
and supervision flags, watches every link (:mod:`sas_stack.run.link_watch`) and forwards the
operator's SAS switch (:mod:`sas_stack.run.switch`).
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
import zenoh

from sas_base import node, wire
from sas_stack.config import Scenario
from sas_stack.run.access import Access, local_access, router_config
from sas_stack.run.capture import Capture
from sas_stack.run.keys import keyed_access
from sas_stack.run.link_watch import LinkWatch
from sas_stack.run.node_commands import (
    monitor_argv,
    planner_argv,
    priorities,
    robot_sim_argv,
    sas_service_argv,
)
from sas_stack.run.options import StackFailure, StackOptions
from sas_stack.run.scheduling import PASSIVE_NICENESS, child_scheduling, cpu_plan, node_environment
from sas_stack.run.switch import SasSwitch

log = logging.getLogger("sas_stack.run.launcher")


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (for robot_sim's private listener)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Stack:
    """The processes of one run and the router they connect to."""

    def __init__(self, opts: StackOptions, scenario: Scenario, run_dir: Path) -> None:
        self.opts, self.scenario, self.run_dir = opts, scenario, run_dir
        self.keys = wire.Keys(opts.prefix)
        self.processes: dict[str, subprocess.Popen] = {}
        self.monitor_lost = False
        self._logs: list = []
        self.access = self._access()
        self.cpus = opts.cpu_plan if opts.cpu_plan is not None else cpu_plan(opts)
        config = self._router_config()
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise node.NodeError(
                f"cannot start the zenoh router on {', '.join(opts.listen)}:"
                f" {node.zenoh_error(exc)}"
            ) from None
        self.capture = Capture(self.session, self.keys, bus=opts.capture_bus)
        self.alarm = node.AlarmPublisher(self.session, self.keys.alarm("launcher"), "launcher", log)
        self.links = LinkWatch(
            self.session, opts, self.access, self.keys, self.alarm, lambda: self.processes
        )
        # the nodes it starts are supervised: they stop when this token goes away
        self.token = self.session.liveliness().declare_token(self.keys.alive(node.LAUNCHER))
        # the run-time SAS switch for operators (sas-stack sas on|off, the observer identity):
        # only this session may query sas/enabled, so it forwards the request
        self.switch = SasSwitch(self.session, self.keys)

    def _access(self) -> Access:
        """The run's credentials and node configs, in ``<run>/zenoh/`` (see :mod:`access`)."""
        opts = self.opts
        endpoints = []
        for endpoint in opts.listen:  # where the local nodes reach the router
            proto, address = endpoint.split("/", 1)
            host, port = address.rsplit(":", 1)
            host = "127.0.0.1" if host in ("0.0.0.0", "[::]") else host
            endpoints.append(f"{proto}/{host}:{port}")
        robot = opts.robot_endpoint
        if opts.start_sim:  # the control loop's private link, on loopback
            proto = "tls" if opts.keys_dir is not None else "tcp"
            robot = f"{proto}/127.0.0.1:{free_port()}"
        directory = self.run_dir / "zenoh"
        extra = opts.extra_zids
        if opts.keys_dir is not None:
            return keyed_access(
                opts.keys_dir, directory, opts.prefix, endpoints, robot, extra, opts.start_sim
            )
        return local_access(directory, opts.prefix, endpoints, robot, extra)

    def _router_config(self) -> zenoh.Config:
        try:
            return router_config(self.access, self.opts.listen, self.opts.zenoh_config)
        except ValueError as exc:
            raise node.NodeError(str(exc)) from None

    def _connect_args(self, role: str) -> list[str]:
        """A node's Zenoh config (its credentials, endpoints, access control) and supervision."""
        config = ["-c", str(self.access.node_configs[role])]
        supervision = ["--supervised", "--parent-pid", str(os.getpid())]
        cpus = self.cpus.get(role)
        pinned = ["--cpus", ",".join(map(str, sorted(cpus)))] if cpus else []
        return [*config, "--prefix", self.opts.prefix, *supervision, *pinned]

    def spawn(self, name: str, command: list[str], to_terminal: bool = False) -> None:
        """Start one process with its log in the run folder.

        With ``to_terminal`` its stdout is the launcher's and only its log lines go to the file.
        """
        log_file = open(self.run_dir / f"{name}.log", "w")  # noqa: SIM115 - closed in stop()
        self._logs.append(log_file)
        if command[:2] == [sys.executable, "-m"]:
            # -P: not the working directory first on the module path, so the node runs the
            # code the launcher runs (a folder here holding another copy of the project, such
            # as a worktree of another version, was imported instead)
            command = [sys.executable, "-P", *command[1:]]
        env = node_environment(os.environ, self.opts.extra_env)
        stdout = None if to_terminal else log_file
        stderr = log_file if to_terminal else subprocess.STDOUT
        niceness = PASSIVE_NICENESS if name == "monitor" and self.opts.timing == "realtime" else 0
        self.processes[name] = subprocess.Popen(
            command,
            stdout=stdout,
            stderr=stderr,
            stdin=subprocess.DEVNULL,
            env=env,
            preexec_fn=lambda: child_scheduling(niceness),
            # a Ctrl-C in the terminal reaches the launcher only: it brakes the robot and
            # takes the records before it stops the nodes (they still die with it: --parent-pid)
            process_group=0,
        )

    def start_monitor(self) -> None:
        """Start the monitor (first, so it records from the first reference on)."""
        connect = self._connect_args("monitor")
        out = self.run_dir / "recording.rrd"
        argv = monitor_argv(self.opts, self.scenario, connect, out)
        self.spawn("monitor", argv, to_terminal=True)

    def start(self) -> None:
        """Start the simulator, the SAS service and the planner."""
        opts, scenario = self.opts, self.scenario
        rt_robot, rt_sas = priorities(opts, isolated="sas_service" in self.cpus)
        if opts.start_sim:
            connect = self._connect_args("robot_sim")
            self.spawn("robot_sim", robot_sim_argv(opts, scenario, connect, rt_robot))
        connect = self._connect_args("sas_service")
        self.spawn("sas_service", sas_service_argv(opts, scenario, connect, rt_sas))
        config = self.access.node_configs["planner"]
        planner = planner_argv(opts, scenario, self._connect_args("planner"), config)
        if planner is not None:
            self.spawn("planner", planner)

    def check_processes(self, motion: bool = False) -> None:
        """Raise :class:`StackFailure` if a process of the control path has exited.

        The monitor is passive: once the motion runs, its death is an alarm
        (``monitor_lost``) and the run goes on. A planner may exit (code 0) once the motion
        runs.
        """
        if self.links.impostor is not None:  # a stolen identity of the control path: stop
            raise StackFailure(f"foreign session: {self.links.impostor}")
        for name, process in self.processes.items():
            code = process.poll()
            if code is None:
                continue
            log_path = self.run_dir / (name + ".log")
            if name == "monitor" and motion:
                self.check_monitor()
                continue
            if name == "planner" and code == 0 and (motion or self.capture.reference_first_ns):
                continue  # done streaming: the SAS service holds its references (docs/wire.md)
            why = f"; {self.links.planner_diagnosis()}" if name == "planner" else ""
            raise StackFailure(f"{name} exited with code {code} (log: {log_path}){why}")

    def check_monitor(self) -> None:
        """A monitor that has exited is one ``monitor_lost`` alarm (it is passive)."""
        process = self.processes.get("monitor")
        code = process.poll() if process is not None else None
        if code is None or self.monitor_lost:
            return
        self.monitor_lost = True
        log_path = self.run_dir / "monitor.log"
        message = f"the monitor exited with code {code}; the run goes on ({log_path})"
        log.warning("ALARM monitor_lost: %s", message)
        self.capture.alarms.append({"node": "launcher", "kind": "monitor_lost", "message": message})

    def wait_alive(self, names: list[str], stop: node.StopFlag) -> None:
        """Wait for the liveliness tokens of ``names``.

        Each node gets ``startup_timeout``; the SAS service gets ``compile_timeout`` if longer,
        for the first start after an install, when it compiles its kernels (numba).
        """
        start = time.monotonic()
        allowed = {
            name: max(self.opts.startup_timeout, self.opts.compile_timeout)
            if name == "sas_service"
            else self.opts.startup_timeout
            for name in names
        }
        while not set(names) <= self.capture.alive | self._came_and_went():
            self.check_processes()
            if stop.is_set():
                raise KeyboardInterrupt
            waited = time.monotonic() - start
            up = self.capture.alive | self._came_and_went()
            late = sorted(n for n in set(names) - up if waited > allowed[n])
            if late:
                why = f": {self.links.planner_diagnosis()}" if "planner" in late else ""
                raise StackFailure(
                    f"{', '.join(late)} not alive after {max(allowed[n] for n in late):.0f} s" + why
                )
            self.capture.changed.wait(0.1)
            self.capture.changed.clear()

    def _came_and_went(self) -> set[str]:
        """The nodes that came alive and went away, and count as having come alive.

        Only a planner that sent references: a short path, or a planner done before the rest
        of the stack was up.
        """
        seen = {name for _, name, alive in list(self.capture.alive_events) if alive}
        return {"planner"} & seen if self.capture.reference_first_ns is not None else set()

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time used so far by each process (and the launcher with its router)."""
        out = {}
        for name, process in self.processes.items():
            try:
                times = psutil.Process(process.pid).cpu_times()
                out[name] = times.user + times.system
            except psutil.Error:
                pass
        times = psutil.Process().cpu_times()
        out["launcher_router"] = times.user + times.system
        return out

    def stop(self, grace: float = 2.0) -> dict[str, int | None]:
        """SIGTERM every process, SIGKILL what is left after ``grace`` [s]; exit codes.

        The monitor goes first (given more time to write its recording), so the others
        leaving is not reported as nodes lost.
        """
        codes: dict[str, int | None] = {}
        self.links.stopping = True
        monitor = self.processes.get("monitor")
        if monitor is not None:
            if monitor.poll() is None:
                monitor.terminate()
            try:
                codes["monitor"] = monitor.wait(10.0)
            except subprocess.TimeoutExpired:
                monitor.kill()
                codes["monitor"] = monitor.wait()
        for name, process in self.processes.items():
            if name != "monitor" and process.poll() is None:
                process.terminate()
        deadline = time.monotonic() + grace
        for name, process in self.processes.items():
            if name == "monitor":
                continue
            try:
                codes[name] = process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                codes[name] = process.wait()
                log.warning("%s did not stop within %.0f s: killed", name, grace)
        for log_file in self._logs:
            log_file.close()
        return codes

    def close(self) -> None:
        """Close the router."""
        self.switch.close()
        node.undeclare_all([self.token, *self.links.declared(), self.alarm])
        self.capture.close()
        self.session.close()
