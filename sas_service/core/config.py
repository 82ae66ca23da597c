"""The SAS's sections of the configuration: ``config/sas.toml`` and a scenario's ``[sas]``.

The base reads and merges the files (``sas_base.config.merged_sections``); this module
validates the SAS's own parameters, with one-line :class:`~sas_base.errors.ConfigError`
messages. A new SAS parameter touches this package only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from sas_base.config import (
    CYCLE_KEYS,
    ConfigError,
    ScenarioFile,
    merged_sections,
    number,
    scenario_dt,
)
from sas_base.joint_bounds import JointBounds
from sas_service.core.bounds import Objective
from sas_service.core.cycle import SasParams
from sas_service.core.detector import DetectorParams
from sas_service.core.errors import ParameterError
from sas_service.core.modifier import NEEDS, ModifierParams
from sas_service.core.time_scaling import TimeScalingParams

T = TypeVar("T")

SECTIONS = {
    "detector": {"a1", "a2", "b"},
    "modifier": {
        "radius",
        "c1",
        "c2",
        "c3",
        "preview",
        "q5_margin",
        "levels",
        "need",
        "continuous",
    },
    "bounds_evaluator": {"k", "objective", "margin"},
    "time_scaling": {
        "enabled",
        "max_deviation_deg",
        "min_rate",
        "max_rate_change",
        "share",
        "time_constant",
        "plan_ticks",
        "rewind_ticks",
        "cap_factor",
        "release_ticks",
        "max_rewinds",
        "planned",
        "law_margin",
        "law_window",
        "max_laws",
        "law_ticks",
    },
    "cycle": CYCLE_KEYS,  # the stack's tick, validated by the base
}


def sas_params(file: ScenarioFile, joint_bounds: JointBounds) -> SasParams:
    """The SAS parameters of ``sas.toml`` with the scenario's ``[sas]`` overrides."""
    merged, where_of = merged_sections(file, SECTIONS)
    dt = scenario_dt(file)
    det, mod, ebe = (merged[s] for s in ("detector", "modifier", "bounds_evaluator"))
    ts, ts_where = merged["time_scaling"], where_of["time_scaling"]
    objectives = tuple(o.value for o in Objective)
    where = where_of["bounds_evaluator"]
    objective = _choice(ebe, "objective", where, "half_widths", objectives)
    detector = _section(
        where_of["detector"],
        lambda: DetectorParams(
            a1=number(det, "a1", where_of["detector"], 0.25),
            a2=number(det, "a2", where_of["detector"], 0.16),
            b=number(det, "b", where_of["detector"], 0.65),
        ),
    )
    modifier = _section(
        where_of["modifier"],
        lambda: ModifierParams(
            radius=number(mod, "radius", where_of["modifier"], 1e-3),
            c1=number(mod, "c1", where_of["modifier"], 7 / 450),
            c2=number(mod, "c2", where_of["modifier"], 2 / 4500),
            c3=number(mod, "c3", where_of["modifier"], 17 / 1000),
            preview=_ticks(mod, "preview", where_of["modifier"]),
            q5_margin=number(mod, "q5_margin", where_of["modifier"], 2.0),
            levels=_whole(mod, "levels", where_of["modifier"], 4),
            need=_choice(mod, "need", where_of["modifier"], "speed", NEEDS),
            continuous=_flag(mod, "continuous", where_of["modifier"], False),
        ),
    )
    time_scaling = _section(
        ts_where,
        lambda: TimeScalingParams(
            enabled=_flag(ts, "enabled", ts_where, True),
            max_deviation_deg=number(ts, "max_deviation_deg", ts_where, 10.0),
            min_rate=number(ts, "min_rate", ts_where, 0.02),
            max_rate_change=number(ts, "max_rate_change", ts_where, 4.0),
            share=number(ts, "share", ts_where, 0.5),
            time_constant=number(ts, "time_constant", ts_where, 0.1),
            plan_ticks=_whole(ts, "plan_ticks", ts_where, 250),
            rewind_ticks=_whole(ts, "rewind_ticks", ts_where, 150),
            cap_factor=number(ts, "cap_factor", ts_where, 0.85),
            release_ticks=_whole(ts, "release_ticks", ts_where, 150),
            max_rewinds=_whole(ts, "max_rewinds", ts_where, 24),
            planned=_flag(ts, "planned", ts_where, True),
            law_margin=number(ts, "law_margin", ts_where, 0.85),
            law_window=_whole(ts, "law_window", ts_where, 10),
            max_laws=_whole(ts, "max_laws", ts_where, 6),
            law_ticks=_whole(ts, "law_ticks", ts_where, 250),
        ),
    )
    return _section(
        where,
        lambda: SasParams(
            detector=detector,
            modifier=modifier,
            k=number(ebe, "k", where, 10.0),
            margin=number(ebe, "margin", where, 0.02),
            objective=Objective(objective),
            time_scaling=time_scaling,
            dt=dt,
            joint_bounds=joint_bounds,
        ),
    )


def _section(where: str, build: Callable[[], T]) -> T:
    """``build()``; a value its validation refuses is reported where it was set, in one line."""
    try:
        return build()
    except ParameterError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _ticks(section: dict, key: str, where: str) -> tuple[int, ...]:
    value = section.get(key, [])
    if not isinstance(value, list) or not all(
        isinstance(v, int) and not isinstance(v, bool) for v in value
    ):
        raise ConfigError(f"{where}.{key}: expected a list of whole ticks, got {value!r}")
    return tuple(value)


def _whole(section: dict, key: str, where: str, default: int) -> int:
    value = section.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(f"{where}.{key}: expected a whole number, got {value!r}")
    return value


def _choice(section: dict, key: str, where: str, default: str, allowed: tuple[str, ...]) -> str:
    value = section.get(key, default)
    if value not in allowed:
        raise ConfigError(f"{where}.{key}: got {value!r}, allowed: {list(allowed)}")
    return value


def _flag(section: dict, key: str, where: str, default: bool) -> bool:
    value = section.get(key, default)
    if not isinstance(value, bool):
        raise ConfigError(f"{where}.{key}: expected true or false, got {value!r}")
    return value
