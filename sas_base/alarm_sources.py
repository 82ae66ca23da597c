"""Who may raise which alarm: attribution by the key an alarm was published on.

Each node publishes its alarms on ``<prefix>/alarm/<node>``, and the access control lets an
identity put only on its own key, so the key names the publisher; the ``node`` field of the
payload is the publisher's own claim. An alarm whose kind its publisher may not raise (a
``controller_stop`` from anything but robot_sim), or whose claimed node is not its publisher,
is *forged*: observers count it as a ``forged_alarm`` of that publisher, never as its kind
(docs/wire.md, "Alarms").
"""

from __future__ import annotations

from typing import Any

ROBOT = "robot_sim"
SAS = "sas_service"
LAUNCHER = "launcher"

# the SAS statuses that start a controlled stop (docs/wire.md)
SAS_STOP_KINDS = frozenset(
    (
        "ik_failed",
        "branch_lost",
        "ik_discontinuous",
        "bound_stop",
        "range_stop",
        "reference_invalid",
        "reference_missing",
        "singular",
    )
)
# kind -> the only publishers that raise it; a kind not listed may come from any node
ALARM_SOURCES: dict[str, frozenset[str]] = {
    "controller_stop": frozenset((ROBOT,)),
    "early_command": frozenset((ROBOT,)),
    "stale_command": frozenset((ROBOT,)),
    "foreign_session": frozenset((LAUNCHER,)),
    "monitor_lost": frozenset((LAUNCHER,)),
    "no_reference": frozenset((SAS,)),
    "rejoin_infeasible": frozenset((SAS,)),
    "reference_beyond_window": frozenset((SAS,)),
    **{kind: frozenset((SAS,)) for kind in SAS_STOP_KINDS},
}
FORGED = "forged_alarm"
MAX_NAME = 64  # [characters] of a kind or node name kept


def publisher(key_expr: str) -> str:
    """The node an alarm key names: the last chunk of ``<prefix>/alarm/<node>``."""
    return str(key_expr).rsplit("/", 1)[-1][:MAX_NAME]


def forged_reason(alarm: dict[str, Any], source: str) -> str | None:
    """Why ``alarm``, published on ``source``'s key, is forged; None when it is not.

    Args:
        alarm: The decoded JSON alarm (its ``kind`` and ``node`` are read).
        source: Its publisher (:func:`publisher`).
    """
    kind = str(alarm.get("kind", ""))[:MAX_NAME]
    claimed = alarm.get("node")
    allowed = ALARM_SOURCES.get(kind)
    if allowed is not None and source not in allowed:
        return f"{source} published a {kind} alarm, which only {', '.join(sorted(allowed))} raises"
    if claimed is not None and str(claimed)[:MAX_NAME] != source:
        return f"{source} published an alarm in the name of {str(claimed)[:MAX_NAME]!r}"
    return None
