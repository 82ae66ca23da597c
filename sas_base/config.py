"""Reading the TOML files of ``config/`` and routing a scenario's sections.

Every error is a :class:`~sas_base.errors.ConfigError` whose message is one line naming the
file, the key and the allowed values; the CLI prints it and exits with code 2.

The base reads the files and owns what the whole stack shares: the configuration folder and
robot model path, the bound sets (``bounds.toml`` and a scenario's ``bounds``), a scenario's
``[robot]`` section (start configuration) and the tick (``[cycle] dt`` of ``sas.toml``, or
``[sas.cycle]`` of a scenario). Each node validates its own sections: ``planner.config`` the
path, time law and orientation; ``sas_service.core.config`` the SAS parameters.

Layer: base.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sas_base.errors import ConfigError
from sas_base.joint_bounds import JointBounds
from sas_base.kinematics import Branch

__all__ = ["ConfigError"]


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


def check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    """Raise if ``table`` has a key outside ``allowed``; ``where`` names the table."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (allowed: {sorted(allowed)})")


def number(table: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    """``table[key]`` as a finite float (``default`` if absent; required if None)."""
    if key not in table:
        if default is None:
            raise ConfigError(f"{where}: missing key '{key}'")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where}.{key}: expected a finite number, got {value!r}")
    return float(value)


def vector(table: dict[str, Any], key: str, where: str, size: int) -> np.ndarray:
    """``table[key]`` as ``size`` finite floats."""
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
    return bounds_from_table(sets[name], f"{path} [{name}]")


def bounds_from_table(table: Any, where: str) -> JointBounds:
    """A bound set from its table (``velocity`` and ``acceleration``, scalars or 6 values)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table with 'velocity' and 'acceleration'")
    check_keys(table, BOUND_KEYS, where)
    values = []
    for key in ("velocity", "acceleration"):
        if key not in table:
            raise ConfigError(f"{where}: missing key '{key}'")
        raw = table[key]
        if isinstance(raw, list):
            value = vector(table, key, where, 6)
        else:
            value = np.full(6, number(table, key, where))
        if not np.all(value > 0):
            raise ConfigError(f"{where}.{key}: must be > 0, got {value.tolist()}")
        values.append(value)
    return JointBounds(-values[0], values[0], -values[1], values[1])


# ------------------------------------------------------------------ scenario files
SCENARIO_SECTIONS = {"description", "bounds", "path", "time_law", "orientation", "robot", "sas"}
ROBOT_KEYS = {"initial_q_deg", "branch"}  # a scenario's [robot]
BOUND_KEYS = {"velocity", "acceleration"}  # a bound set (config/bounds.toml, a scenario's bounds)


@dataclass(frozen=True)
class ScenarioFile:
    """A scenario file, read but not yet validated (each package validates its sections).

    Attributes:
        name: Scenario name (file stem).
        source: The file.
        table: Its TOML content.
    """

    name: str
    source: Path
    table: dict[str, Any]

    @property
    def where(self) -> str:
        """How error messages name the file."""
        return str(self.source)

    def section(self, name: str) -> dict[str, Any]:
        """The table ``[name]``, which must exist."""
        value = self.table.get(name)
        if not isinstance(value, dict):
            raise ConfigError(f"{self.where}: missing table [{name}]")
        return value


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


def read_scenario(name_or_path: str) -> ScenarioFile:
    """Read a scenario file and check its top-level keys."""
    path = resolve_scenario(name_or_path)
    table = read_toml(path)
    check_keys(table, SCENARIO_SECTIONS, str(path))
    return ScenarioFile(path.stem, path, table)


def scenario_bounds(file: ScenarioFile, bounds_name: str | None = None) -> tuple[JointBounds, str]:
    """The scenario's bound set and its name ("inline" for a table); ``bounds_name`` overrides."""
    if bounds_name is not None:
        return load_bounds(bounds_name), bounds_name
    raw = file.table.get("bounds", "paper")
    if isinstance(raw, dict):
        return bounds_from_table(raw, f"{file.where} bounds"), "inline"
    if isinstance(raw, str):
        return load_bounds(raw), raw
    raise ConfigError(f"{file.where}.bounds: expected a bound-set name or a table, got {raw!r}")


@dataclass(frozen=True)
class RobotSettings:
    """The ``[robot]`` section.

    Attributes:
        initial_q: IK branch seed [rad], (6,).
        branch: "seed", "auto" or a branch name (``front/up/q5+``).
    """

    initial_q: np.ndarray
    branch: str = "seed"


def robot_settings(file: ScenarioFile) -> RobotSettings:
    """The scenario's ``[robot]`` section, validated."""
    robot = file.table.get("robot", {})
    where = f"{file.where} [robot]"
    if not isinstance(robot, dict):
        raise ConfigError(f"{where}: expected a table")
    check_keys(robot, ROBOT_KEYS, where)
    branch = robot.get("branch", "seed")
    if branch not in ("seed", "auto"):
        try:
            branch = Branch.parse(branch).name
        except ValueError as exc:
            raise ConfigError(f'{where}.branch: {exc}; or "seed" (default) or "auto"') from None
    initial_q = (
        np.radians(vector(robot, "initial_q_deg", where, 6))
        if "initial_q_deg" in robot
        else np.radians([0.0, 0.0, 0.0, 0.0, 45.0, 0.0])
    )
    return RobotSettings(initial_q, branch)


def merged_sections(
    file: ScenarioFile, allowed: dict[str, set[str]], defaults: Path | None = None
) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """``sas.toml``'s sections with the scenario's ``[sas.<section>]`` overrides on top.

    Only TOML reading and routing: ``allowed`` (section → keys) comes from the package that
    validates the values. Returns the merged tables and, per section, where its values come
    from (for error messages).
    """
    path = defaults or config_dir() / "sas.toml"
    table = read_toml(path)
    check_keys(table, set(allowed), str(path))
    merged = {section: dict(table.get(section, {})) for section in allowed}
    where_of = {section: f"{path} [{section}]" for section in allowed}
    overrides = file.table.get("sas", {})
    if not isinstance(overrides, dict):
        raise ConfigError(f"{file.where}.sas: expected a table")
    for section, values in overrides.items():
        if section not in allowed:
            raise ConfigError(f"[sas]: unknown section '{section}' (allowed: {sorted(allowed)})")
        if not isinstance(values, dict):
            raise ConfigError(f"[sas.{section}]: expected a table")
        merged[section].update(values)
        where_of[section] = f"[sas.{section}]"
    for section, keys in allowed.items():
        check_keys(merged[section], keys, where_of[section])
    return merged, where_of


CYCLE_KEYS = {"dt"}  # the [cycle] section: the tick of the whole stack


def scenario_dt(file: ScenarioFile, defaults: Path | None = None) -> float:
    """The tick [s] of the whole stack: ``[cycle] dt`` of ``sas.toml``, or ``[sas.cycle]``."""
    path = defaults or config_dir() / "sas.toml"
    cycle, where = dict(read_toml(path).get("cycle", {})), f"{path} [cycle]"
    overrides = file.table.get("sas", {})
    if isinstance(overrides, dict) and isinstance(overrides.get("cycle"), dict):
        cycle.update(overrides["cycle"])
        where = "[sas.cycle]"
    check_keys(cycle, CYCLE_KEYS, where)
    dt = number(cycle, "dt", where, 0.002)
    if not 0.0 < dt <= 0.1:
        raise ConfigError(f"{where}.dt: must be in (0, 0.1] s, got {dt}")
    return dt


def rpy_angles(table: dict[str, Any], key: str, where: str, required: bool) -> np.ndarray | None:
    """RPY angles [rad] given as ``key`` (rad) or ``key_deg`` (degrees), not both."""
    if key in table and f"{key}_deg" in table:
        raise ConfigError(f"{where}: give either '{key}' or '{key}_deg', not both")
    if key in table:
        return vector(table, key, where, 3)
    if f"{key}_deg" in table:
        return np.radians(vector(table, f"{key}_deg", where, 3))
    if required:
        raise ConfigError(f"{where}: missing key '{key}_deg' (or '{key}' in rad)")
    return None
