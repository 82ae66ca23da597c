"""The planner's sections of a scenario: ``[path]``, ``[time_law]``, ``[orientation]``.

The base reads the file (``sas_base.config.read_scenario``); this module validates the
planner's own part of it, with one-line :class:`~sas_base.errors.ConfigError` messages.
A new path kind or time-law option touches this package only.
"""

from __future__ import annotations

from planner.path import PathError, Polyline
from planner.planner import PlannerSpec
from planner.time_law import TimeLawError, TimeLawLimits
from sas_base.config import ConfigError, ScenarioFile, check_keys, number, rpy_angles
from sas_base.rotations import rpy_to_matrix
from sas_base.wire import DEFAULT_LEAD

# [s]: far beyond the SAS's lead (1 s at 500 Hz): the planner may be starved of CPU for a
# while, and a 0.5 s window left it 0.1 s to catch up before a 0.4 s lead ran out (a 10-minute
# bench stopped that way at 72 s)
DEFAULT_WINDOW = 2.0


def default_window_ticks(dt: float, lead: int = DEFAULT_LEAD) -> int:
    """The default window [ticks]: 2 s, and at least twice the SAS service's lead.

    At 250 Hz, 2 s (500 ticks) would be shorter than the default lead's ``best_ticks`` (501).
    """
    return max(round(DEFAULT_WINDOW / dt), 2 * lead)


PATH_KEYS = {"kind", "points"}  # a scenario's [path]
TIME_LAW_KEYS = {"speed", "acceleration", "jerk", "dwell"}  # its [time_law]
ORIENTATION_KEYS = {"rpy", "rpy_deg", "end_rpy", "end_rpy_deg"}  # its [orientation]


def planner_spec(file: ScenarioFile, dt: float) -> PlannerSpec:
    """The :class:`PlannerSpec` of a scenario, ticking at ``dt`` [s]."""
    where = file.where
    for section in ("path", "time_law", "orientation"):
        file.section(section)  # each must exist, in this order of messages

    path_table = file.section("path")
    check_keys(path_table, PATH_KEYS, f"{where} [path]")
    kind = path_table.get("kind", "line")
    if kind not in ("line", "polyline"):
        raise ConfigError(f"{where} [path].kind: got {kind!r}, allowed: ['line', 'polyline']")
    if "points" not in path_table:
        raise ConfigError(f"{where} [path]: missing key 'points'")
    try:
        polyline = Polyline.through(path_table["points"])
    except PathError as exc:
        raise ConfigError(f"{where} [path].{exc}") from None
    if kind == "line" and len(polyline.points) != 2:
        raise ConfigError(
            f"{where} [path].points: a line has 2 points, got {len(polyline.points)}"
            ' (use kind = "polyline")'
        )

    law = file.section("time_law")
    law_where = f"{where} [time_law]"
    check_keys(law, TIME_LAW_KEYS, law_where)
    try:
        limits = TimeLawLimits(
            speed=number(law, "speed", law_where),
            acceleration=number(law, "acceleration", law_where, 2.0),
            jerk=number(law, "jerk", law_where, 20.0),
        )
    except TimeLawError as exc:
        raise ConfigError(f"{law_where}.{exc}") from None
    dwell = number(law, "dwell", law_where, 0.1)
    if not 0.0 <= dwell <= 60.0:
        raise ConfigError(f"{law_where}.dwell: must be in [0, 60] s, got {dwell}")

    orientation = file.section("orientation")
    o_where = f"{where} [orientation]"
    check_keys(orientation, ORIENTATION_KEYS, o_where)
    start = rpy_angles(orientation, "rpy", o_where, required=True)
    end = rpy_angles(orientation, "end_rpy", o_where, required=False)
    o_r_start = rpy_to_matrix(start)
    o_r_end = o_r_start if end is None else rpy_to_matrix(end)
    return PlannerSpec(
        path=polyline, limits=limits, oRstart=o_r_start, oRend=o_r_end, dwell=dwell, dt=dt
    )
