"""Configuration files: bad input gives a one-line ConfigError naming file and key."""

import numpy as np
import pytest

from sas_base.config import ConfigError, load_bounds, scenario_names
from sas_service.core.bounds import Objective
from sas_stack.config import load_scenario

GOOD = """
description = "test"
bounds = "B1"
[path]
kind = "line"
points = [[0.65, 0.83, 1.12], [-0.2, 0.83, 1.12]]
[time_law]
speed = 0.4
[orientation]
rpy_deg = [90.0, 0.0, 90.0]
"""


def write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


def test_builtin_scenarios_and_bound_sets():
    assert "paper-test1" in scenario_names()
    scenario = load_scenario("paper-test1")
    assert scenario.params.joint_bounds.qd_upper.tolist() == [10.0] * 6
    assert scenario.params.joint_bounds.qdd_upper.tolist() == [100.0] * 6
    b1, b2 = load_bounds("B1"), load_bounds("B2")
    assert (b1.qd_upper[0], b1.qdd_upper[0], b2.qd_upper[0], b2.qdd_upper[0]) == (8, 40, 10, 25)
    assert load_scenario("paper-test1", bounds_name="B2").bounds_name == "B2"


def test_scenario_file_and_overrides(tmp_path):
    text = GOOD + "[sas.detector]\na1 = 0.3\n[sas.bounds_evaluator]\nobjective = 'paper_widths'\n"
    scenario = load_scenario(write(tmp_path, text))
    assert scenario.params.detector.a1 == 0.3
    assert scenario.params.objective is Objective.PAPER_WIDTHS
    assert scenario.bounds_name == "B1"
    np.testing.assert_allclose(scenario.planner.path.points[0], [0.65, 0.83, 1.12])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("speed = 0.4", "speed = -1"), r"\[time_law\]\.speed: must be a positive number"),
        (("speed = 0.4", "speed = 'fast'"), r"speed: expected a finite number, got 'fast'"),
        (('kind = "line"', 'kind = "spline"'), r"kind: got 'spline', allowed: \['line'"),
        (("[0.65, 0.83, 1.12], [-0.2", "[0.65, 0.83], [-0.2"), r"points"),
        (('bounds = "B1"', 'bounds = "B9"'), r"no bound set 'B9' \(allowed: \['B1', 'B2'"),
        (("rpy_deg", "rpy_degs"), r"unknown key 'rpy_degs'"),
        (("[time_law]", "[time_laws]"), r"unknown key 'time_laws'"),
        (("speed = 0.4", "speed = 0.4\nspeed = 0.5"), r"invalid TOML"),
    ],
)
def test_bad_scenarios(tmp_path, change, message):
    with pytest.raises(ConfigError, match=message) as info:
        load_scenario(write(tmp_path, GOOD.replace(*change)))
    assert "\n" not in str(info.value)
    assert "s.toml" in str(info.value)


def test_bad_sas_override(tmp_path):
    with pytest.raises(ConfigError, match=r"\[sas.detector\]: unknown key 'z'"):
        load_scenario(write(tmp_path, GOOD + "[sas.detector]\nz = 1\n"))
    with pytest.raises(ConfigError, match="a2 < a1"):
        load_scenario(write(tmp_path, GOOD + "[sas.detector]\na1 = 0.1\n"))
    with pytest.raises(ConfigError, match="objective: got 'best'"):
        load_scenario(write(tmp_path, GOOD + "[sas.bounds_evaluator]\nobjective = 'best'\n"))


def test_unknown_scenario_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario 'nope'"):
        load_scenario("nope")
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(str(tmp_path / "missing.toml"))
