"""What every process of the stack shares: Zenoh flags and session, signals, exit codes.

Each process's ``node.py`` builds its own parser with :func:`add_zenoh_arguments`, validates
its arguments at start (one-line errors, exit code 2), opens the session with
:func:`open_session`, declares its liveliness token and runs until :class:`StopFlag` is set by
SIGINT or SIGTERM.

One module per concern: ``exits``, ``process`` (signals, logging, the end), ``arguments``,
``session`` (Zenoh config and session, queries, records), ``publishers`` (alarms, bundles),
``supervision`` (the launcher's token), ``realtime`` (scheduling, CPUs, the heap). Their
names are re-exported here: a node writes ``from sas_base import node`` and ``node.X``.
"""

from __future__ import annotations

from sas_base.node.arguments import (
    add_zenoh_arguments,
    bounds_and_keys,
    check_rate,
    parse_cpus,
    parser,
)
from sas_base.node.exits import (
    EXIT_BAD_INPUT,
    EXIT_OK,
    EXIT_STACK_FAILURE,
    EXIT_VIOLATION,
    NodeError,
)
from sas_base.node.process import (
    StopFlag,
    die_with_parent,
    run,
    setup_logging,
)
from sas_base.node.publishers import (
    AlarmPublisher,
    BundlePublisher,
)
from sas_base.node.realtime import (
    CONTROL_SWITCH_INTERVAL,
    SWITCH_INTERVAL,
    control_path_threads,
    freeze_heap,
    pause_collector,
    pin_cpus,
    realtime_priority,
    resume_collector,
)
from sas_base.node.session import (
    MODES,
    RECORD_CHUNK,
    SECRET_LOG_TARGET,
    SHARED_MEMORY,
    answer_query,
    close_session,
    open_session,
    quiet_secrets,
    record_answer,
    undeclare_all,
    valid_endpoint,
    wait_connected,
    zenoh_config,
    zenoh_error,
)
from sas_base.node.supervision import (
    CONFIRM_DELAY,
    CONFIRM_TIMEOUT,
    LAUNCHER,
    SUPERVISION_GRACE,
    LauncherWatch,
    supervise,
)

__all__ = [
    "AlarmPublisher",
    "BundlePublisher",
    "CONFIRM_DELAY",
    "CONFIRM_TIMEOUT",
    "CONTROL_SWITCH_INTERVAL",
    "EXIT_BAD_INPUT",
    "EXIT_OK",
    "EXIT_STACK_FAILURE",
    "EXIT_VIOLATION",
    "LAUNCHER",
    "LauncherWatch",
    "MODES",
    "NodeError",
    "RECORD_CHUNK",
    "SECRET_LOG_TARGET",
    "SHARED_MEMORY",
    "SUPERVISION_GRACE",
    "SWITCH_INTERVAL",
    "StopFlag",
    "add_zenoh_arguments",
    "answer_query",
    "bounds_and_keys",
    "check_rate",
    "close_session",
    "control_path_threads",
    "die_with_parent",
    "freeze_heap",
    "open_session",
    "parse_cpus",
    "parser",
    "pause_collector",
    "pin_cpus",
    "quiet_secrets",
    "realtime_priority",
    "record_answer",
    "resume_collector",
    "run",
    "setup_logging",
    "supervise",
    "undeclare_all",
    "valid_endpoint",
    "wait_connected",
    "zenoh_config",
    "zenoh_error",
]
