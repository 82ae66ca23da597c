"""``sas-robot-sim``: the PyBullet Smart SiX and its controller, clock master of the link.

Each tick it publishes the robot state and expects the joint command for that tick. In
``lockstep`` timing it waits for it (deterministic runs); in ``realtime`` timing the tick is
2 ms of wall clock and a late command is a missed deadline, handled by the configured
:class:`~robot_sim.core.controller.DeadlinePolicy` (extrapolate, stop after so many misses).
Commands are kept in a queue keyed by tick (up to ``queue`` ticks ahead), so a SAS service may
send them before their tick comes (the ``lead`` link mode, ``docs/wire.md``). The emulator's own
loop overruns (a state published late on its schedule) are counted apart from the link's
misses, and a late state gives the link its whole period from the moment it was published.
``<prefix>/robot/info`` answers dt, bounds, ranges and the link's rules at any time.
Any command that breaks a bound stops it too (:mod:`robot_sim.core.controller`). Motion starts
only after a reset (``{"op": "reset", "q": [...]}`` then ``{"op": "start"}`` on the control
queryable) whose first command equals the reset pose.
"""

from __future__ import annotations

import logging
from pathlib import Path

from robot_sim.core.controller import (
    DEADLINE_POLICIES,
    DEFAULT_DEADLINE_POLICY,
    CommandChecker,
    deadline_policy,
)
from robot_sim.shell.robot import DEFAULT_QUEUE, NAME, RobotSimNode
from sas_base import node
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel

log = logging.getLogger("robot_sim")


def _parser():
    """The arguments of ``sas-robot-sim``."""
    p = node.parser("sas-robot-sim", "PyBullet Smart SiX emulator and controller")
    node.add_zenoh_arguments(p)
    p.add_argument("--timing", default="lockstep", help="lockstep or realtime")
    p.add_argument("--bounds", default="paper", help="bound set of config/bounds.toml")
    p.add_argument("--rate", type=float, default=500.0, help="tick rate [Hz] (default 500)")
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=10.0,
        help="lockstep: stop if no command arrives within this [s]",
    )
    p.add_argument(
        "--deadline-policy",
        default=DEFAULT_DEADLINE_POLICY,
        help=f"realtime: what a missed deadline does, one of {sorted(DEADLINE_POLICIES)}"
        f" (default {DEFAULT_DEADLINE_POLICY}; docs/wire.md)",
    )
    p.add_argument(
        "--queue",
        type=int,
        default=DEFAULT_QUEUE,
        help=f"commands accepted ahead of the current tick [ticks] (default {DEFAULT_QUEUE})",
    )
    p.add_argument(
        "--inject-stall",
        default=None,
        metavar="TICK:COUNT",
        help="fault injection: treat the commands of COUNT ticks from TICK as late",
    )
    p.add_argument("--gui", action="store_true", help="PyBullet GUI instead of DIRECT")
    p.add_argument("--urdf", type=Path, default=None, help="robot model (default config/)")
    return p


def _stall(text: str | None) -> tuple[int, int] | None:
    """``--inject-stall TICK:COUNT``, checked (None: none)."""
    if text is None:
        return None
    try:
        first, count = (int(x) for x in text.split(":"))
    except ValueError:
        raise node.NodeError(f"--inject-stall: expected TICK:COUNT, got {text!r}") from None
    if first < 1 or not 1 <= count <= 10_000:
        raise node.NodeError(f"--inject-stall: TICK >= 1, COUNT in [1, 10000]: {first}:{count}")
    return first, count


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``sas-robot-sim``."""
    args = _parser().parse_args(argv)
    node.setup_logging(args.verbose, NAME)
    if args.timing not in ("lockstep", "realtime"):
        raise node.NodeError(f"--timing: got {args.timing!r}, allowed: ['lockstep', 'realtime']")
    node.check_rate(args.rate)
    try:
        policy = deadline_policy(args.deadline_policy)
    except ValueError as exc:
        raise node.NodeError(f"--deadline-policy: {exc}") from None
    if not 0 <= args.queue <= 100_000:
        raise node.NodeError(f"--queue: must be in [0, 100000] ticks, got {args.queue}")
    if not args.lockstep_timeout > 0:
        raise node.NodeError(f"--lockstep-timeout: must be > 0, got {args.lockstep_timeout}")
    stall = _stall(args.inject_stall)
    bounds, keys = node.bounds_and_keys(args.bounds, args.prefix)
    config = node.zenoh_config(args)
    urdf = args.urdf or urdf_path()
    model = RobotModel(urdf)
    dt = 1.0 / args.rate
    # PyBullet prints a banner when imported: import it only once the arguments are valid
    from robot_sim.core.emulator import EmulatorError, SmartSixEmulator, connect

    try:
        emulator = SmartSixEmulator(
            connect(args.gui), urdf, dt=dt, substeps=max(2, round(dt / 1e-3))
        )
    except EmulatorError as exc:
        raise node.NodeError(str(exc)) from None
    node.realtime_priority(args.rt_priority)
    node.control_path_threads()
    node.die_with_parent(args.parent_pid)
    stop = node.StopFlag()
    node.pin_cpus(node.parse_cpus(args.cpus))
    session = node.open_session(config, io_priority=args.io_priority)
    sim = RobotSimNode(
        session,
        keys,
        emulator,
        CommandChecker(model.lower, model.upper, bounds, dt),
        args.timing,
        dt,
        args.lockstep_timeout,
        policy,
        args.queue,
        stall,
    )
    watch = None
    if args.supervised:

        def launcher_lost(reason: str) -> None:
            sim.request_halt(f"supervision: {reason}")
            stop.set()

        watch = node.LauncherWatch(session, keys.alive(node.LAUNCHER), launcher_lost)
    node.freeze_heap()
    log.info(
        "robot_sim up: %s timing, %.0f Hz, bounds %s, deadline policy %s",
        args.timing,
        args.rate,
        args.bounds,
        policy.describe(dt),
    )
    try:
        sim.run(stop)
    finally:
        if watch is not None:
            watch.close()
        sim.close()
        node.close_session(session)
    return node.EXIT_OK


def entry() -> None:
    """Console script."""
    node.run(main)


if __name__ == "__main__":
    entry()
