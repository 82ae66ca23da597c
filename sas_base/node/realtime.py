"""The control path's real-time settings: scheduling class, CPUs, GIL hand-over, the heap."""

from __future__ import annotations

import gc
import logging
import os
import sys

from sas_base.node.exits import NodeError

log = logging.getLogger("sas_base.node")


CONTROL_SWITCH_INTERVAL = 5e-4  # [s]: GIL hand-over of a control-path process (Python: 5 ms)


def control_path_threads() -> None:
    """Let a Zenoh callback thread take the GIL within 0.5 ms instead of Python's 5 ms.

    The control path's callbacks (a state, a command) must not wait a whole switch interval
    behind the node's own compute thread.
    """
    sys.setswitchinterval(CONTROL_SWITCH_INTERVAL)


SWITCH_INTERVAL = float(os.environ.get("SAS_SWITCH_INTERVAL", "2e-4"))  # [s]


def realtime_priority(priority: int) -> bool:
    """Run this process (and the threads it creates later, Zenoh's included) under SCHED_FIFO.

    The paper's PC ran an RTAI real-time kernel; on Linux the nearest is a real-time scheduling
    class. Needs root or CAP_SYS_NICE; without them it logs a warning and returns False. Call
    it before opening the Zenoh session, so its threads inherit the policy.
    """
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        log.warning(
            "real-time priority %d not granted (%s): running as a normal process", priority, exc
        )
        return False
    log.info("running with SCHED_FIFO priority %d", priority)
    return True


def pin_cpus(cpus: set[int] | None) -> None:
    """Run this process (and the threads it creates later) on ``cpus`` only (Linux).

    Call it before opening the Zenoh session, so its threads inherit the affinity.
    """
    if cpus is None or not hasattr(os, "sched_setaffinity"):
        return
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        raise NodeError(f"--cpus {sorted(cpus)}: not allowed here ({exc.strerror})") from None
    log.info("running on CPUs %s", sorted(cpus))


def freeze_heap() -> None:
    """Move every object allocated so far out of the garbage collector's reach.

    Called once a node has loaded its models and warmed up: the start-up heap (pinocchio,
    PyBullet, numpy, zenoh) is then never traversed again, so collections during the motion
    stay short instead of pausing the 2 ms loop for milliseconds.
    """
    gc.collect()
    gc.freeze()


def pause_collector() -> None:
    """Collect now, then keep Python's cyclic garbage collector off (a motion starts).

    A collection holds the GIL for as long as it takes; in the sync link's SAS a state that came
    meanwhile waited for it (15 ms spikes, once every two seconds or so, measured). Objects
    without cycles are still freed at once by reference counting; :func:`resume_collector`
    says how many the collector would have had to find.
    """
    gc.collect()
    gc.disable()


def resume_collector() -> int:
    """Turn the collector back on (the motion is over); the unreachable objects it found."""
    found = gc.collect()
    gc.enable()
    return found
