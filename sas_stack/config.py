"""Loading and validating the TOML files of ``config/``.

Every error is a :class:`ConfigError` whose message is one line naming the file, the key and
the allowed values; the CLI prints it and exits with code 2.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from planner.path import PathError, Polyline
from planner.planner import PlannerSpec
from planner.time_law import TimeLawError, TimeLawLimits
from sas_service.bounds import JointBounds, Objective
from sas_service.detector import DetectorParams
from sas_service.errors import ParameterError
from sas_service.kinematics import Branch
from sas_service.modifier import ModifierParams
from sas_service.rotations import rpy_to_matrix
from sas_service.sas import SasParams


class ConfigError(Exception):
    """A configuration file or value is invalid (one-line message)."""


def config_dir() -> Path:
    """The configuration folder: ``$SAS_STACK_CONFIG`` or the repository's ``config/``."""
    env = os.environ.get("SAS_STACK_CONFIG")
    return Path(env) if env else Path(__file__).resolve().parents[1] / "config"


def urdf_path() -> Path:
    """The robot model."""
    return config_dir() / "smart_six.urdf"


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file, turning every failure into a one-line :class:`ConfigError`."""
    try:
        with open(path, "rb") as stream:
            return tomllib.load(stream)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (allowed: {sorted(allowed)})")


def _number(table: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in table:
        if default is None:
            raise ConfigError(f"{where}: missing key '{key}'")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where}.{key}: expected a finite number, got {value!r}")
    return float(value)


def _vector(table: dict[str, Any], key: str, where: str, size: int) -> np.ndarray:
    value = table[key]
    if (
        not isinstance(value, list)
        or len(value) != size
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        or not all(math.isfinite(v) for v in value)
    ):
        raise ConfigError(f"{where}.{key}: expected {size} finite numbers, got {value!r}")
    return np.array(value, dtype=float)


# ------------------------------------------------------------------ bounds
def bound_set_names(path: Path | None = None) -> list[str]:
    """Names of the bound sets in ``bounds.toml``."""
    return sorted(read_toml(path or config_dir() / "bounds.toml"))


def load_bounds(name: str, path: Path | None = None) -> JointBounds:
    """The bound set ``name`` of ``bounds.toml``."""
    path = path or config_dir() / "bounds.toml"
    sets = read_toml(path)
    if name not in sets:
        raise ConfigError(f"{path}: no bound set '{name}' (allowed: {sorted(sets)})")
    return _bounds_from_table(sets[name], f"{path} [{name}]")


def _bounds_from_table(table: Any, where: str) -> JointBounds:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table with 'velocity' and 'acceleration'")
    _check_keys(table, {"velocity", "acceleration"}, where)
    values = []
    for key in ("velocity", "acceleration"):
        if key not in table:
            raise ConfigError(f"{where}: missing key '{key}'")
        raw = table[key]
        if isinstance(raw, list):
            value = _vector(table, key, where, 6)
        else:
            value = np.full(6, _number(table, key, where))
        if not np.all(value > 0):
            raise ConfigError(f"{where}.{key}: must be > 0, got {value.tolist()}")
        values.append(value)
    return JointBounds(-values[0], values[0], -values[1], values[1])


# ------------------------------------------------------------------ SAS parameters
_SAS_KEYS = {
    "detector": {"a1", "a2", "b"},
    "modifier": {"radius", "c1", "c2", "c3"},
    "bounds_evaluator": {"k", "objective", "margin"},
    "cycle": {"dt"},
}


def load_sas_params(
    joint_bounds: JointBounds, path: Path | None = None, overrides: dict[str, Any] | None = None
) -> SasParams:
    """SAS parameters of ``sas.toml``, with ``overrides`` (same layout) applied on top."""
    path = path or config_dir() / "sas.toml"
    table = read_toml(path)
    merged = {section: dict(table.get(section, {})) for section in _SAS_KEYS}
    _check_keys(table, set(_SAS_KEYS), str(path))
    where_of = {section: f"{path} [{section}]" for section in _SAS_KEYS}
    for section, values in (overrides or {}).items():
        if section not in _SAS_KEYS:
            raise ConfigError(f"[sas]: unknown section '{section}' (allowed: {sorted(_SAS_KEYS)})")
        if not isinstance(values, dict):
            raise ConfigError(f"[sas.{section}]: expected a table")
        merged[section].update(values)
        where_of[section] = f"[sas.{section}]"
    for section, keys in _SAS_KEYS.items():
        _check_keys(merged[section], keys, where_of[section])
    det, mod, ebe, cyc = (merged[s] for s in ("detector", "modifier", "bounds_evaluator", "cycle"))
    objective = ebe.get("objective", "half_widths")
    allowed = [o.value for o in Objective]
    if objective not in allowed:
        where = where_of["bounds_evaluator"]
        raise ConfigError(f"{where}.objective: got {objective!r}, allowed: {allowed}")
    try:
        return SasParams(
            detector=DetectorParams(
                a1=_number(det, "a1", where_of["detector"], 0.25),
                a2=_number(det, "a2", where_of["detector"], 0.16),
                b=_number(det, "b", where_of["detector"], 0.65),
            ),
            modifier=ModifierParams(
                radius=_number(mod, "radius", where_of["modifier"], 1e-3),
                c1=_number(mod, "c1", where_of["modifier"], 7 / 450),
                c2=_number(mod, "c2", where_of["modifier"], 2 / 4500),
                c3=_number(mod, "c3", where_of["modifier"], 17 / 1000),
            ),
            k=_number(ebe, "k", where_of["bounds_evaluator"], 10.0),
            margin=_number(ebe, "margin", where_of["bounds_evaluator"], 0.02),
            objective=Objective(objective),
            dt=_number(cyc, "dt", where_of["cycle"], 0.002),
            joint_bounds=joint_bounds,
        )
    except ParameterError as exc:
        raise ConfigError(f"{path}: {exc}") from None


# ------------------------------------------------------------------ scenarios
@dataclass(frozen=True)
class Scenario:
    """A scenario file: what to plan and with which SAS settings.

    Attributes:
        name: Scenario name (file stem).
        source: File it was read from.
        description: Free text.
        planner: The planner specification.
        params: SAS parameters, bounds included.
        bounds_name: Name of the bound set (or "inline").
        initial_q: IK branch seed [rad], (6,).
        branch: Start configuration: "seed" (the one nearest ``initial_q``), "auto" (the
            feasible one nearest it, :mod:`sas_stack.preflight`) or a branch name such as
            "front/up/q5+".
    """

    name: str
    source: Path
    description: str
    planner: PlannerSpec
    params: SasParams
    bounds_name: str
    initial_q: np.ndarray
    branch: str = "seed"


def scenario_names() -> list[str]:
    """Built-in scenarios (``config/scenarios/*.toml``)."""
    return sorted(p.stem for p in (config_dir() / "scenarios").glob("*.toml"))


def resolve_scenario(name_or_path: str) -> Path:
    """Path of a built-in scenario name, or the given path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or os.sep in name_or_path:
        if not candidate.is_file():
            raise ConfigError(f"scenario {name_or_path}: no such file")
        return candidate
    builtin = config_dir() / "scenarios" / f"{name_or_path}.toml"
    if not builtin.is_file():
        raise ConfigError(f"unknown scenario '{name_or_path}' (built-in: {scenario_names()})")
    return builtin


_SCENARIO_KEYS = {"description", "bounds", "path", "time_law", "orientation", "robot", "sas"}


def load_scenario(name_or_path: str, bounds_name: str | None = None) -> Scenario:
    """Read and validate a scenario; ``bounds_name`` overrides its bound set."""
    path = resolve_scenario(name_or_path)
    table = read_toml(path)
    where = str(path)
    _check_keys(table, _SCENARIO_KEYS, where)
    for section in ("path", "time_law", "orientation"):
        if not isinstance(table.get(section), dict):
            raise ConfigError(f"{where}: missing table [{section}]")

    path_table = table["path"]
    _check_keys(path_table, {"kind", "points"}, f"{where} [path]")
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

    law = table["time_law"]
    law_where = f"{where} [time_law]"
    _check_keys(law, {"speed", "acceleration", "jerk", "dwell"}, law_where)
    try:
        limits = TimeLawLimits(
            speed=_number(law, "speed", law_where),
            acceleration=_number(law, "acceleration", law_where, 2.0),
            jerk=_number(law, "jerk", law_where, 20.0),
        )
    except TimeLawError as exc:
        raise ConfigError(f"{law_where}.{exc}") from None
    dwell = _number(law, "dwell", law_where, 0.1)
    if not 0.0 <= dwell <= 60.0:
        raise ConfigError(f"{law_where}.dwell: must be in [0, 60] s, got {dwell}")

    orientation = table["orientation"]
    o_where = f"{where} [orientation]"
    _check_keys(orientation, {"rpy", "rpy_deg", "end_rpy", "end_rpy_deg"}, o_where)
    start = _rpy(orientation, "rpy", o_where, required=True)
    end = _rpy(orientation, "end_rpy", o_where, required=False)
    o_r_start = rpy_to_matrix(start)
    o_r_end = o_r_start if end is None else rpy_to_matrix(end)

    robot = table.get("robot", {})
    _check_keys(robot, {"initial_q_deg", "branch"}, f"{where} [robot]")
    branch = robot.get("branch", "seed")
    if branch not in ("seed", "auto"):
        try:
            branch = Branch.parse(branch).name
        except ValueError as exc:
            raise ConfigError(
                f'{where} [robot].branch: {exc}; or "seed" (default) or "auto"'
            ) from None
    initial_q = (
        np.radians(_vector(robot, "initial_q_deg", f"{where} [robot]", 6))
        if "initial_q_deg" in robot
        else np.radians([0.0, 0.0, 0.0, 0.0, 45.0, 0.0])
    )

    if bounds_name is None:
        raw = table.get("bounds", "paper")
        if isinstance(raw, dict):
            joint_bounds, bounds_name = _bounds_from_table(raw, f"{where} bounds"), "inline"
        elif isinstance(raw, str):
            joint_bounds, bounds_name = load_bounds(raw), raw
        else:
            raise ConfigError(f"{where}.bounds: expected a bound-set name or a table, got {raw!r}")
    else:
        joint_bounds = load_bounds(bounds_name)
    sas = table.get("sas", {})
    if not isinstance(sas, dict):
        raise ConfigError(f"{where}.sas: expected a table")
    params = load_sas_params(joint_bounds, overrides=sas)
    spec = PlannerSpec(
        path=polyline, limits=limits, oRstart=o_r_start, oRend=o_r_end, dwell=dwell, dt=params.dt
    )
    description = table.get("description", "")
    return Scenario(
        name=path.stem,
        source=path,
        description=str(description),
        planner=spec,
        params=params,
        bounds_name=bounds_name,
        initial_q=initial_q,
        branch=branch,
    )


def _rpy(table: dict[str, Any], key: str, where: str, required: bool) -> np.ndarray | None:
    if key in table and f"{key}_deg" in table:
        raise ConfigError(f"{where}: give either '{key}' or '{key}_deg', not both")
    if key in table:
        return _vector(table, key, where, 3)
    if f"{key}_deg" in table:
        return np.radians(_vector(table, f"{key}_deg", where, 3))
    if required:
        raise ConfigError(f"{where}: missing key '{key}_deg' (or '{key}' in rad)")
    return None


def with_bounds(scenario: Scenario, joint_bounds: JointBounds, name: str) -> Scenario:
    """The scenario with another bound set."""
    return replace(
        scenario, params=replace(scenario.params, joint_bounds=joint_bounds), bounds_name=name
    )
