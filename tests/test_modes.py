"""SAS modes (``sas_service.core.modes``): what ``--sas on|paper|off`` and the comparisons run."""

import dataclasses

import pytest
from stack_helpers import cli

from sas_base.config import ConfigError
from sas_service.core.errors import ParameterError
from sas_service.core.modes import PREVIEW_TICKS, SAS_MODES, enabled, mode_params
from sas_service.core.modifier import ModifierParams
from sas_stack.config import load_scenario


def test_on_is_the_configured_look_ahead_and_paper_is_the_papers_sas():
    params = load_scenario("paper-test1").params
    on = mode_params(params, "on")
    assert on == params and on.modifier.preview == PREVIEW_TICKS
    assert on.modifier.need == "sweep" and on.modifier.continuous
    paper = mode_params(params, "paper")
    assert paper.modifier.preview == ()  # eqs. (5)-(10) on the current reference only
    assert (paper.modifier.c1, paper.modifier.c2, paper.modifier.c3) == (
        params.modifier.c1,
        params.modifier.c2,
        params.modifier.c3,
    )
    old = mode_params(params, "preview").modifier  # issue 10's look-ahead
    assert old.preview == PREVIEW_TICKS and old.need == "speed" and not old.continuous
    assert old.q5_margin == 2.0
    off = mode_params(params, "off")
    assert off.modifier == params.modifier and not enabled("off")
    assert all(enabled(m) for m in SAS_MODES if m != "off")


def test_the_hybrid_is_the_project_sas_s_and_the_baselines_run_without_it():
    params = load_scenario("paper-test1").params
    assert params.time_scaling.enabled  # on by default (config/sas.toml)
    assert mode_params(params, "on").time_scaling.enabled
    assert mode_params(params, "preview").time_scaling.enabled
    for baseline in ("paper", "off"):
        assert not mode_params(params, baseline).time_scaling.enabled
        rest = mode_params(params, baseline).time_scaling
        assert dataclasses.replace(rest, enabled=True) == params.time_scaling


def test_an_unknown_mode_names_the_allowed_ones():
    with pytest.raises(ParameterError, match=r"allowed: \['on', 'paper', 'off', 'preview'\]"):
        mode_params(load_scenario("paper-test1").params, "maybe")


@pytest.mark.parametrize(
    "bad, match",
    [({"need": "fast"}, "modifier.need"), ({"continuous": 1}, "modifier.continuous")],
)
def test_bad_need_or_continuous_is_refused_with_its_value(bad, match):
    with pytest.raises(ParameterError, match=match):
        ModifierParams(**bad)


@pytest.mark.parametrize(
    "line, match",
    [('need = "fast"', r"need: got 'fast', allowed"), ("continuous = 1", r"continuous: expected")],
)
def test_a_bad_need_in_a_scenario_is_a_one_line_error(tmp_path, line, match):
    bad = tmp_path / "bad.toml"
    bad.write_text(open(load_scenario("paper-test1").source).read() + f"[sas.modifier]\n{line}\n")
    with pytest.raises(ConfigError, match=match):
        load_scenario(bad)


def test_the_cli_and_the_node_take_the_modes_and_refuse_others():
    bad = cli("simulate", "paper-test1", "--sas", "maybe")
    assert bad.returncode == 2 and "'on', 'paper', 'off'" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_paper_test1_within_b2_holds_by_default_not_with_the_papers_sas():
    """paper-test1 within B2 (±10 rad/s, ±25 rad/s²): the default SAS holds, the paper's SAS
    as written ends in a controlled stop."""
    on = cli("simulate", "paper-test1", "--bounds", "B2", "--sas", "on")
    assert on.returncode == 0 and "every joint bound, range and the path held" in on.stdout
    paper = cli("simulate", "paper-test1", "--bounds", "B2", "--sas", "paper")
    assert paper.returncode == 3 and "bound_stop" in paper.stdout + paper.stderr


def test_the_vertical_line_through_the_singular_point_turns_joint_4_the_way_that_stays_in_range():
    """Fig. 9's vertical line through p̄ at 0.1 m/s: joint 4 starts at +180° (range ±210°) and
    turns by about π past p̄; the default SAS deviates to the side whose turn ends in range.
    Verified from the commanded q, as every scan run."""
    import math

    from sas_stack.lab import fig9, paper, scan

    scan._init_worker("paper-test1", paper.BRANCH)
    start, end = fig9.fig9_line(math.inf, 1, 0.0)
    row = scan.run_case(scan.ScanCase(0, "fig9", tuple(start), tuple(end), 0.1, "paper", "on", 0))
    assert row["verdict"] == "held" and row["independent_ok"] and not row["silent"], row


def test_the_look_ahead_holds_its_target_through_small_decreases():
    """A new Φ̂ up to 5 % smaller in the same direction keeps the last one; a larger one, another
    direction or none replaces it (the NFS no longer chases every tick's rounding)."""
    import numpy as np

    from sas_service.core.front import _held  # compiled; "no last Φ̂" is passed as zeros

    last = np.array([0.0, 0.05, 0.0])
    assert np.array_equal(_held(0.97 * last, last), last)
    larger = 1.01 * last
    assert np.array_equal(_held(larger, last), larger)
    assert np.allclose(_held(0.9 * last, last), 0.9 * last)
    other = np.array([0.05, 0.0, 0.0])
    assert np.array_equal(_held(other, last), other)
    assert np.array_equal(_held(last, np.zeros(3)), last)


def test_the_default_sas_is_smoother_than_without_the_hold():
    """paper-test1: joint 4's acceleration (backward differences of the commanded q) changes by
    less per tick with the hold than the issue-10 look-ahead's, and every bound holds."""
    import dataclasses

    import numpy as np

    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel
    from sas_service.core.modes import mode_params
    from sas_stack.run.simulate import simulate

    model, scenario = RobotModel(urdf_path()), load_scenario("paper-test1")

    def chatter(params):
        q = []
        keep = [lambda ref, out: q.append(out.command.q)]
        result = simulate(dataclasses.replace(scenario, params=params), model, observers=keep)
        assert result.summary["verdict"]["held"]
        qdd4 = np.diff(np.array(q)[:, 3], 2) / scenario.params.dt**2
        return float(np.abs(np.diff(qdd4)).mean())

    assert chatter(scenario.params) < 0.7 * chatter(mode_params(scenario.params, "preview"))
