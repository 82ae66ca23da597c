"""A whole scenario, composed from the sections each package validates.

The base reads the file and the shared sections (bounds, ``[robot]``, the tick); the planner
validates its path, time law and orientation (``planner.config``), the SAS its parameters
(``sas_service.core.config``). :class:`Scenario` is what the application's runners (``simulate``,
``run``, ``check``, ``scan``, ``bench``) work with.

Layer: application.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from planner.config import planner_spec
from planner.planner import PlannerSpec
from sas_base.config import (
    ConfigError,
    read_scenario,
    robot_settings,
    scenario_bounds,
    scenario_dt,
)
from sas_base.joint_bounds import JointBounds
from sas_service.core.config import sas_params
from sas_service.core.cycle import SasParams
from sas_service.core.errors import ParameterError
from sas_service.core.modes import mode_params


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
            feasible one nearest it, :mod:`sas_stack.run.preflight`) or a branch name such as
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


def load_scenario(name_or_path: str, bounds_name: str | None = None) -> Scenario:
    """Read and validate a scenario; ``bounds_name`` overrides its bound set."""
    file = read_scenario(name_or_path)
    planner = planner_spec(file, scenario_dt(file))
    robot = robot_settings(file)
    joint_bounds, bounds_name = scenario_bounds(file, bounds_name)
    params = sas_params(file, joint_bounds)
    return Scenario(
        name=file.name,
        source=file.source,
        description=str(file.table.get("description", "")),
        planner=planner,
        params=params,
        bounds_name=bounds_name,
        initial_q=robot.initial_q,
        branch=robot.branch,
    )


def with_sas_mode(scenario: Scenario, mode: str) -> Scenario:
    """The scenario with its SAS parameters as ``mode`` runs them.

    The modes are :mod:`sas_service.core.modes`'s.
    """
    return replace(scenario, params=mode_params(scenario.params, mode))


def with_time_scaling(scenario: Scenario, on: bool) -> Scenario:
    """The scenario with the hybrid's time scaling switched on or off (``--time-scaling``)."""
    hybrid = replace(scenario.params.time_scaling, enabled=on)
    return replace(scenario, params=replace(scenario.params, time_scaling=hybrid))


def with_max_deviation(scenario: Scenario, degrees: float) -> Scenario:
    """The scenario with the hybrid's deviation budget [deg] (``--max-deviation``).

    Raises:
        ConfigError: The budget is outside [0, 45] degrees.
    """
    try:
        hybrid = replace(scenario.params.time_scaling, max_deviation_deg=float(degrees))
    except ParameterError as exc:
        raise ConfigError(str(exc)) from None
    return replace(scenario, params=replace(scenario.params, time_scaling=hybrid))


def with_bounds(scenario: Scenario, joint_bounds: JointBounds, name: str) -> Scenario:
    """The scenario with another bound set."""
    return replace(
        scenario, params=replace(scenario.params, joint_bounds=joint_bounds), bounds_name=name
    )
