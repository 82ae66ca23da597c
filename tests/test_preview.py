"""The SAS's look-ahead (``[modifier] preview``, beyond the paper): config, core and stack."""

import pytest
from stack_helpers import cli, line_scenario, options, run

from sas_base.config import ConfigError
from sas_service.core.errors import ParameterError
from sas_service.core.modifier import ModifierParams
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


def test_sas_paper_is_the_sas_without_a_preview(tmp_path):
    """``--sas paper`` is the default SAS with an empty preview: eqs. (5)-(10) on the current
    reference only, the same trace bit for bit; the default (``on``) looks ahead."""
    paper, empty, on = tmp_path / "paper.csv", tmp_path / "empty.csv", tmp_path / "on.csv"
    text = open(load_scenario("paper-test1").source).read() + "[sas.modifier]\npreview = []\n"
    (tmp_path / "empty.toml").write_text(text)
    assert cli("simulate", "paper-test1", "--sas", "paper", "--trace", str(paper)).returncode == 0
    assert cli("simulate", str(tmp_path / "empty.toml"), "--trace", str(empty)).returncode == 0
    assert cli("simulate", "paper-test1", "--trace", str(on)).returncode == 0
    assert paper.read_text() == empty.read_text()
    assert on.read_text() != paper.read_text()


VERTICAL_5MM = line_scenario(
    (0.005, 0.83, 0.90),
    (0.005, 0.83, 1.25),
    0.4,
    "B1",
    "Table I, experiment 5-B1: the vertical line 5 mm from p-bar at 0.4 m/s",
)


def test_the_look_ahead_holds_b1_where_the_papers_sas_stops_and_the_stack_agrees(tmp_path):
    """Table I's 5-B1 (vertical, 5 mm, 0.4 m/s): the paper's SAS ends in a controlled stop;
    the default SAS (the look-ahead) holds every bound, in simulate and through the stack
    (lockstep: the same trace, bit for bit)."""
    scenario = tmp_path / "vertical.toml"
    scenario.write_text(VERTICAL_5MM)
    off = cli("simulate", str(scenario), "--sas", "paper")
    assert off.returncode == 3 and "bound_stop" in off.stderr + off.stdout
    simulated = tmp_path / "sim.csv"
    done = cli("simulate", str(scenario), "--trace", str(simulated))
    assert done.returncode == 0, done.stderr
    trace = tmp_path / "stack.csv"
    result = run(options(tmp_path, scenario=str(scenario), trace=trace, monitor=False))
    assert result.exit_code == 0, result.summary["verdict"]
    assert trace.read_text() == simulated.read_text()
    ratios = result.summary["max_bound_ratio"]
    assert max(max(v) for v in ratios.values()) <= 1.0


def test_horizon_bends_are_the_wrist_bends_of_every_candidate_at_every_pose():
    """The vectorised look-ahead search against a plain loop, on seeded random poses."""
    import numpy as np

    from sas_base.config import urdf_path
    from sas_base.kinematics import RobotModel
    from sas_base.rotations import rpy_to_matrix
    from sas_service.core.modifier import horizon_bends, search_directions

    model = RobotModel(urdf_path())
    rng = np.random.default_rng(7)
    directions = search_directions()
    for _ in range(5):
        q = np.radians([36.0, 0.0, -4.0, 93.0, 54.0, -95.0]) + rng.normal(0, 0.2, 6)
        p0, r0 = model.forward(q)
        positions = p0 + rng.normal(0, 0.02, (4, 3))
        rotations = np.array([r0 @ rpy_to_matrix(rng.normal(0, 0.05, 3)) for _ in range(4)])
        gain, levels = float(rng.uniform(0.02, 0.3)), 3
        bends = horizon_bends(model, positions, rotations, q, gain, levels)
        for m in range(4):
            one = model.wrist_bend(
                (positions[m] + rotations[m] @ model.wrist_center_in_tool)[None],
                (rotations[m] @ model.flange_axis_in_tool)[None],
                q,
            )
            assert np.isclose(bends.nominal[m], one[0], atol=1e-12)
        for level in range(levels):
            for i in (0, 7, 25):
                phi = bends.candidate(level, i)
                assert np.isclose(np.linalg.norm(phi), gain * (level + 1) / levels)
                assert np.allclose(phi / np.linalg.norm(phi), directions[i])
                worst = min(
                    model.wrist_bend(
                        (
                            positions[m]
                            + rotations[m] @ rpy_to_matrix(phi) @ model.wrist_center_in_tool
                        )[None],
                        (rotations[m] @ rpy_to_matrix(phi) @ model.flange_axis_in_tool)[None],
                        q,
                    )[0]
                    for m in range(4)
                )
                assert np.isclose(bends.worst[level, i], worst, atol=1e-12)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"q5_margin": 0.0}, "modifier.q5_margin"),
        ({"q5_margin": -1.0}, "modifier.q5_margin"),
        ({"levels": 0}, "modifier.levels"),
        ({"levels": 2.5}, "modifier.levels"),
        ({"levels": True}, "modifier.levels"),
    ],
)
def test_bad_look_ahead_parameters_are_refused_with_their_value(bad, match):
    with pytest.raises(ParameterError, match=match):
        ModifierParams(**bad)


def test_a_wrongly_typed_level_count_in_a_scenario_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        open(load_scenario("paper-test1").source).read() + '[sas.modifier]\nlevels = "4"\n'
    )
    with pytest.raises(ConfigError, match=r"levels: expected a whole number, got '4'"):
        load_scenario(bad)


HORIZONTAL_35MM_B2 = (
    line_scenario(
        (0.65, 0.83, 1.0805),
        (-0.2, 0.83, 1.0805),
        0.4,
        "B2",
        "Table I, experiment 11-B2: the horizontal line 3.5 mm above p-bar at 0.4 m/s",
    )
    + "[sas.modifier]\npreview = [25, 50, 75, 100, 125, 150, 175, 200, 225, 250]\n"
)


def test_the_look_ahead_holds_the_hardest_table1_row_where_the_papers_sas_stops(tmp_path):
    """11-B2 (horizontal, 3.5 mm, 0.4 m/s, ±25 rad/s²): the paper's SAS stops (joint 4's
    acceleration); the look-ahead holds every bound, judged by the controller's checks."""
    scenario = tmp_path / "h.toml"
    scenario.write_text(HORIZONTAL_35MM_B2)
    paper_sas = tmp_path / "paper.toml"
    paper_sas.write_text(HORIZONTAL_35MM_B2.replace("preview = [", "preview = []  # ["))
    stopped = cli("simulate", str(paper_sas))
    assert stopped.returncode == 3 and "bound_stop" in stopped.stdout + stopped.stderr
    held = cli("simulate", str(scenario))
    assert held.returncode == 0, held.stdout + held.stderr
