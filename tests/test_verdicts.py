"""simulate and run judge the same commands with the same checks: same verdict, same trace."""

import json

import pytest
from stack_helpers import cli, options, run

from sas_base.config import config_dir

PAPER = (config_dir() / "scenarios" / "paper-test1.toml").read_text()
BELOW = PAPER.replace("1.12]", "1.05]")  # the line 27 mm below p̄: the wrist flip of old
assert BELOW != PAPER


def scenario_file(tmp_path, name, text):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


CASES = {
    # name: (scenario text, sas, bounds, expected verdict kind)
    "sas-off": (PAPER, "off", None, "violation"),
    "b1-stop": (PAPER, "paper", "B1", "bound_stop"),  # the paper's SAS as written
    "b1-held": (PAPER, "on", "B1", "held"),  # the default SAS holds it
    "below-seed": (BELOW, "on", None, "preflight"),
    "below-auto": (BELOW.replace("[robot]", '[robot]\nbranch = "auto"'), "on", None, "held"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_simulate_and_run_give_the_same_verdict(tmp_path, name):
    text, sas, bounds, kind = CASES[name]
    path = scenario_file(tmp_path, name, text)
    extra = ["--bounds", bounds] if bounds else []
    sim_trace, sim_summary = tmp_path / "sim.csv", tmp_path / "sim.json"
    done = cli(
        "simulate",
        str(path),
        "--sas",
        sas,
        *extra,
        "--trace",
        str(sim_trace),
        "--summary",
        str(sim_summary),
    )
    simulated = json.loads(sim_summary.read_text())
    stack_trace = tmp_path / "stack.csv"
    result = run(
        options(
            tmp_path, scenario=str(path), sas=sas, bounds=bounds, trace=stack_trace, monitor=False
        )
    )
    assert simulated["verdict"]["kind"] == kind, simulated["verdict"]
    assert result.summary["verdict"] == simulated["verdict"]  # kind, tick, joint, value...
    assert result.exit_code == done.returncode == (0 if kind == "held" else 3), done.stderr
    if kind != "preflight":  # what the robot executed, tick by tick, bit for bit
        assert stack_trace.read_text() == sim_trace.read_text()
        assert result.summary["sas_status_ticks"] == simulated["sas_status_ticks"]
    else:  # nothing was started
        assert result.summary["exit_codes"] == {} and "front/up/q5-" in done.stderr


def test_unreachable_start_pose_is_bad_input(tmp_path):
    text = PAPER.replace("[0.65, 0.83, 1.12]", "[2.65, 0.83, 1.12]")
    path = scenario_file(tmp_path, "far", text)
    for command in ("simulate", "check", "run"):
        done = (
            cli(command, str(path), "--runs-dir", str(tmp_path))
            if command == "run"
            else cli(command, str(path))
        )
        assert done.returncode == 2, (command, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "start pose" in lines[0] and "out of the arm's reach" in lines[0]
        assert "Traceback" not in done.stderr


def test_check_names_the_feasible_start_configuration(tmp_path):
    done = cli("check", str(scenario_file(tmp_path, "below", BELOW)))
    assert done.returncode == 3
    assert "configured (seed): front/up/q5+" in done.stdout
    assert "joint 4 leaves its range" in done.stdout
    assert "front/up/q5- (initial_q_deg = [" in done.stdout and "): feasible" in done.stdout
    assert 'set [robot] branch = "front/up/q5-" or "auto"' in done.stderr
    auto = cli("check", str(scenario_file(tmp_path, "auto", CASES["below-auto"][0])))
    assert auto.returncode == 0, auto.stderr
    assert "start configuration: front/up/q5-" in auto.stdout
    assert "every joint bound, range and the path held" in auto.stdout
