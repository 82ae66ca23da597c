"""Where and how the nodes run: their environment, CPUs, scheduling classes, the host's steal."""

from __future__ import annotations

import os
from collections.abc import Mapping

import psutil

from sas_base import node
from sas_stack.run.options import StackOptions

# BLAS thread pools spin on their cores: under SCHED_FIFO on 2 cores they slow a node's 6x6
# linear algebra tenfold. Every node runs its math on its own thread.
SINGLE_THREADED_MATH = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


# glibc gives arrays over 128 KiB their own mmap and unmaps them when freed: the monitor's
# per-flush columns cost it 3,800-4,500 page faults a second (zeroed pages, kernel time on the
# emulator's CPU). Keeping them in the heap: 330-340 a second, the monitor 22 -> 19-20 % of a
# core (60-s benches at 500 Hz, back to back). A user's own MALLOC_* settings win
HEAP_REUSE = {
    "MALLOC_MMAP_THRESHOLD_": str(256 << 20),
    "MALLOC_TRIM_THRESHOLD_": str(512 << 20),
    "MALLOC_TOP_PAD_": str(64 << 20),
}


def node_environment(base: Mapping[str, str], extra: Mapping[str, str]) -> dict[str, str]:
    """The environment of a node: ``base`` (the launcher's), then the stack's settings.

    Single-threaded math and unbuffered output always; heap reuse (:data:`HEAP_REUSE`) unless
    ``base`` sets those variables itself; ``extra`` (``StackOptions.extra_env``) last.
    """
    return {**HEAP_REUSE, **base, "PYTHONUNBUFFERED": "1", **SINGLE_THREADED_MATH, **extra}


def cpu_plan(opts: StackOptions) -> dict[str, set[int]]:
    """In realtime with ``isolate_sas`` and 2+ CPUs: the SAS service alone on the last CPU.

    The SAS cycle is the stack's heaviest work, and what ends a run is the SAS running out of
    its lead, so it keeps a CPU to itself. Every other node gets the other CPUs (robot_sim,
    under a higher SCHED_FIFO priority, first). With the planner beside it (measured at 500
    Hz), the SAS's compute p50 rose from 702 to 832-986 µs, and a 10-minute bench ended at
    37 s when it ran out of its 1 s lead.
    """
    available = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if opts.timing != "realtime" or not opts.isolate_sas or len(available) < 2:
        return {}
    sas, others = {available[-1]}, set(available[:-1])
    return {"sas_service": sas, "robot_sim": others, "planner": others, "monitor": others}


def host_cpu_times() -> list[tuple[float, float]]:
    """Per CPU: (time stolen by the hypervisor, total time) so far [s]; empty off Linux."""
    times = psutil.cpu_times(percpu=True)
    if not times or not hasattr(times[0], "steal"):
        return []
    # guest time is counted in user time already
    fields = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    return [(t.steal, sum(getattr(t, f, 0.0) for f in fields)) for t in times]


def steal_percent(
    before: list[tuple[float, float]], after: list[tuple[float, float]]
) -> dict[str, float]:
    """Share of each CPU's time the hypervisor gave to others between two samples [%].

    A virtual CPU that is stolen from stops every thread on it, real-time ones included: the
    emulator's overruns then come from the host, not from the stack.
    """
    out = {}
    for index, ((steal0, total0), (steal1, total1)) in enumerate(zip(before, after, strict=False)):
        if total1 > total0:
            out[f"cpu{index}"] = 100.0 * (steal1 - steal0) / (total1 - total0)
    return out


PASSIVE_NICENESS = 10  # realtime: the monitor yields its CPU to every other node


def child_scheduling(niceness: int) -> None:
    """The normal class, then ``niceness`` added: a node's process, or a launcher thread.

    A node asks for its own real-time class (``--rt-priority``); it must not inherit the
    launcher's. The passive monitor runs niced, so that it never delays the control path.
    """
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if niceness:
        os.nice(niceness)


def pin_launcher(opts: StackOptions) -> None:
    """The launcher (and its router) off the SAS service's CPU: for the CLI's own process.

    The plan is computed first and kept in ``opts`` (the nodes it starts inherit the
    launcher's affinity, and are then pinned to their own CPUs by ``--cpus``). In realtime
    the router carries every state and command, so it runs under SCHED_FIFO too (below
    robot_sim, above the SAS service): a busy monitor or planner on its CPU must not delay
    the control path. The nodes it starts do not inherit that (``spawn`` resets it).
    """
    opts.cpu_plan = cpu_plan(opts)
    if opts.cpu_plan:
        os.sched_setaffinity(0, opts.cpu_plan["robot_sim"])
    if opts.timing == "realtime" and opts.rt_priority > 0:
        node.realtime_priority(min(99, opts.rt_priority + 5))
