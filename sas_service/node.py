"""``sas-service``: the SAS between the planner and the robot, over Zenoh.

The SAS output depends only on the reference stream (the planner streams it ahead), not on the
measured state, so commands can be computed before the robot asks. Two link modes
(``docs/wire.md``), each its own module of the shell:

- ``lead`` (default, :mod:`sas_service.shell.lead_link`): the command of tick k is published
  as soon as it is computed, up to ``lead`` ticks ahead of the latest robot state; robot_sim
  queues it by tick. The round trip then has ``lead`` ticks of slack instead of one period.
- ``sync`` (:mod:`sas_service.shell.sync_link`): the strict one-reply-per-cycle link of a real
  controller: for each robot state (tick k) the command of tick k, computed up to
  ``SYNC_AHEAD`` ticks ahead and answered from that buffer (``--no-pipeline``: computed on
  request).

References arrive in a FIFO channel drained by the compute thread
(:mod:`sas_service.shell.references`). The SAS is switched on or off at run time with a query
on ``<prefix>/sas/enabled`` (payload ``on`` or ``off``; no payload reads it);
``<prefix>/sas/report`` answers with statistics (:mod:`sas_service.shell.control`).
"""

from __future__ import annotations

import dataclasses
import logging
import time

from sas_base import node, wire
from sas_base.config import ConfigError, read_scenario, scenario_bounds, urdf_path
from sas_base.kinematics import RobotModel
from sas_service.core.config import sas_params
from sas_service.core.cycle import SasCycle
from sas_service.core.modes import SAS_MODES, enabled, mode_params
from sas_service.shell.service import DEFAULT_LEAD, LINKS, NAME, SasServiceNode
from sas_service.shell.sync_link import SYNC_AHEAD

log = logging.getLogger("sas_service")


def _parser():
    """The arguments of ``sas-service``."""
    p = node.parser("sas-service", "Singularity Avoidance System service")
    node.add_zenoh_arguments(p)
    p.add_argument(
        "--scenario", default="paper-test1", help="scenario whose SAS parameters and bounds to use"
    )
    p.add_argument("--bounds", help="bound set of config/bounds.toml (overrides the scenario)")
    p.add_argument(
        "--sas",
        default="on",
        help=f"at start, one of {list(SAS_MODES)} (paper: the paper's SAS, as written)",
    )
    p.add_argument(
        "--time-scaling",
        choices=["on", "off"],
        help="the hybrid (default: [time_scaling] enabled of the configuration, on, with"
        " --sas on; --sas paper and off run without it unless asked)",
    )
    p.add_argument(
        "--max-deviation",
        type=float,
        metavar="DEG",
        help="the hybrid's deviation budget [deg] (default: [time_scaling] max_deviation_deg)",
    )
    p.add_argument(
        "--reference-timeout",
        type=float,
        default=10.0,
        help="how long to wait for the reference of a tick [s]",
    )
    p.add_argument(
        "--no-pipeline",
        action="store_true",
        help=f"sync link: compute each tick on request instead of up to {SYNC_AHEAD} ticks ahead",
    )
    p.add_argument("--link", default="lead", help=f"link mode, one of {list(LINKS)} (docs/wire.md)")
    p.add_argument(
        "--lead",
        type=int,
        default=DEFAULT_LEAD,
        help=f"lead link: ticks computed ahead of the robot (default {DEFAULT_LEAD})",
    )
    p.add_argument(
        "--compile-only",
        action="store_true",
        help="compile the SAS kernels (numba, cached on disk) and exit; scripts/setup runs it",
    )
    return p


def _checked(args) -> tuple:
    """The arguments checked: (SAS parameters, bound set's name, keys); one line if bad."""
    if args.sas not in SAS_MODES:
        raise node.NodeError(f"--sas: got {args.sas!r}, allowed: {list(SAS_MODES)}")
    if args.link not in LINKS:
        raise node.NodeError(f"--link: got {args.link!r}, allowed: {list(LINKS)}")
    if not 1 <= args.lead <= 1000:
        raise node.NodeError(f"--lead: must be in [1, 1000] ticks, got {args.lead}")
    if not args.reference_timeout > 0:
        raise node.NodeError(f"--reference-timeout: must be > 0, got {args.reference_timeout}")
    try:
        scenario = read_scenario(args.scenario)
        joint_bounds, bounds_name = scenario_bounds(scenario, args.bounds)
        params = mode_params(sas_params(scenario, joint_bounds), args.sas)
        if args.time_scaling is not None:
            hybrid = dataclasses.replace(params.time_scaling, enabled=args.time_scaling == "on")
            params = dataclasses.replace(params, time_scaling=hybrid)
        if args.max_deviation is not None:
            hybrid = dataclasses.replace(params.time_scaling, max_deviation_deg=args.max_deviation)
            params = dataclasses.replace(params, time_scaling=hybrid)
        keys = wire.Keys(args.prefix)
    except (ConfigError, ValueError) as exc:
        raise node.NodeError(str(exc)) from None
    return params, bounds_name, keys


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-service``."""
    args = _parser().parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    params, bounds_name, keys = _checked(args)
    config = node.zenoh_config(args)
    started = time.monotonic()
    cycle = SasCycle(RobotModel(urdf_path()), params, enabled=enabled(args.sas))
    log.info("SAS kernels ready in %.1f s (compiled once, then loaded)", time.monotonic() - started)
    if args.compile_only:
        return node.EXIT_OK
    node.realtime_priority(args.rt_priority)
    node.control_path_threads()
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    node.pin_cpus(node.parse_cpus(args.cpus))
    session = node.open_session(config, io_priority=args.io_priority)
    watch = node.supervise(args, session, keys.alive(node.LAUNCHER), lambda _reason: stop.set())
    service = SasServiceNode(
        session,
        keys,
        cycle,
        args.reference_timeout,
        pipeline=not args.no_pipeline,
        link=args.link,
        lead=args.lead,
    )
    node.freeze_heap()
    log.info(
        "sas_service up: SAS %s, bounds %s, %s link (lead %d)",
        args.sas,
        bounds_name,
        args.link,
        args.lead if args.link == "lead" else 0,
    )
    try:
        service.run(stop)
    finally:
        if watch is not None:
            watch.close()
        service.close()
        node.close_session(session)
        log.info("sas_service stopped")
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
