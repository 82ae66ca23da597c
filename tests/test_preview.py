"""The SAS's look-ahead (``[modifier] preview``, beyond the paper): config, core and stack."""

import pytest
from stack_helpers import cli, options, run

from sas_base.config import ConfigError
from sas_service.errors import ParameterError
from sas_service.modifier import ModifierParams
from sas_stack.config import load_scenario

PREVIEW_SCENARIO = """
[sas.modifier]
preview = [50, 100, 150]
"""


def scenario_with_preview(tmp_path, bounds="paper"):
    text = (
        open(load_scenario("paper-test1").source)
        .read()
        .replace('bounds = "paper"', f'bounds = "{bounds}"')
    )
    path = tmp_path / f"preview-{bounds}.toml"
    path.write_text(text + PREVIEW_SCENARIO)
    return path


@pytest.mark.parametrize("bad", [(0,), (50, 50), (100, 50), (1001,), (True,), (2.5,)])
def test_a_bad_preview_is_refused_with_its_value(bad):
    with pytest.raises(ParameterError, match="modifier.preview"):
        ModifierParams(preview=bad)


def test_preview_ticks_are_clamped_to_the_path_and_never_the_tick_itself():
    params = ModifierParams(preview=(50, 100, 150))
    assert params.preview_ticks(10, None) == [60, 110, 160]
    assert params.preview_ticks(10, 120) == [60, 110, 120]
    assert params.preview_ticks(119, 120) == [120]
    assert params.preview_ticks(120, 120) == []
    assert ModifierParams().preview_ticks(10, 120) == []


def test_the_scenario_sets_the_preview_and_a_wrong_type_is_a_one_line_error(tmp_path):
    assert load_scenario(scenario_with_preview(tmp_path)).params.modifier.preview == (50, 100, 150)
    bad = tmp_path / "bad.toml"
    bad.write_text(
        open(load_scenario("paper-test1").source).read() + '[sas.modifier]\npreview = "50"\n'
    )
    with pytest.raises(ConfigError, match=r"preview: expected a list of whole ticks"):
        load_scenario(bad)


def test_without_a_preview_the_sas_is_the_papers(tmp_path):
    """An empty preview changes nothing: the same trace as before the look-ahead existed."""
    plain, empty = tmp_path / "plain.csv", tmp_path / "empty.csv"
    text = open(load_scenario("paper-test1").source).read() + "[sas.modifier]\npreview = []\n"
    (tmp_path / "empty.toml").write_text(text)
    assert cli("simulate", "paper-test1", "--trace", str(plain)).returncode == 0
    assert cli("simulate", str(tmp_path / "empty.toml"), "--trace", str(empty)).returncode == 0
    assert plain.read_text() == empty.read_text()


VERTICAL_5MM = """
description = "Table I, experiment 5-B1: the vertical line 5 mm from p-bar at 0.4 m/s"
bounds = "B1"

[path]
kind = "line"
points = [[0.005, 0.83, 0.90], [0.005, 0.83, 1.25]]

[time_law]
speed = 0.4
acceleration = 2.0
jerk = 20.0
dwell = 0.1

[orientation]
rpy_deg = [90.0, 0.0, 90.0]

[robot]
initial_q_deg = [36.0, 0.0, -4.0, 93.0, 54.0, -95.0]
branch = "auto"
"""


def test_the_look_ahead_holds_b1_where_the_papers_sas_stops_and_the_stack_agrees(tmp_path):
    """Table I's 5-B1 (vertical, 5 mm, 0.4 m/s): the paper's SAS ends in a controlled stop;
    with the preview every bound holds, in simulate and through the stack (lockstep: the
    same trace, bit for bit)."""
    paper_sas = tmp_path / "paper.toml"
    paper_sas.write_text(VERTICAL_5MM)
    off = cli("simulate", str(paper_sas))
    assert off.returncode == 3 and "bound_stop" in off.stderr + off.stdout
    scenario = tmp_path / "preview.toml"
    scenario.write_text(VERTICAL_5MM + PREVIEW_SCENARIO)
    simulated = tmp_path / "sim.csv"
    done = cli("simulate", str(scenario), "--trace", str(simulated))
    assert done.returncode == 0, done.stderr
    trace = tmp_path / "stack.csv"
    result = run(options(tmp_path, scenario=str(scenario), trace=trace, monitor=False))
    assert result.exit_code == 0, result.summary["verdict"]
    assert trace.read_text() == simulated.read_text()
    ratios = result.summary["max_bound_ratio"]
    assert max(max(v) for v in ratios.values()) <= 1.0
