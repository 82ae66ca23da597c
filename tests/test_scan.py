"""sas-stack scan: families of lines, each run judged and independently verified."""

import csv

import numpy as np
from stack_helpers import cli

from sas_stack.config import load_scenario
from sas_stack.lab.scan import (
    SINGULAR_POINT,
    distance_to_singular_point,
    random_cases,
    verify_commands,
)


def test_small_scan_writes_one_verified_row_per_run(tmp_path):
    out = tmp_path / "fig7.csv"
    done = cli(
        "scan",
        "fig7",
        "--z-min",
        "1.06",
        "--z-max",
        "1.12",
        "--z-step",
        "0.03",
        "--speeds",
        "0.4",
        "--sas",
        "both",
        "--out",
        str(out),
        "--jobs",
        "2",
    )
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 6 and [int(r["index"]) for r in rows] == list(range(6))
    by = {(r["sas"], round(float(r["start"].split()[2]), 3)): r for r in rows}
    assert by[("on", 1.12)]["verdict"] == "held"  # paper-test1's line
    assert by[("off", 1.12)]["verdict"] == "violation"
    assert by[("off", 1.12)]["quantity"] == "acceleration" and by[("off", 1.12)]["joint"] == "4"
    assert by[("on", 1.06)]["verdict"] == "preflight"  # below p̄ on the q5+ branch
    for r in rows:
        assert r["silent"] == "False"
        if r["verdict"] == "held":
            assert r["independent_ok"] == "True"
            assert float(r["independent_qdd_ratio"]) <= 1.0
            assert int(r["ticks_ok"]) + int(r["ticks_lp_relaxed"]) == int(r["cycles"])
    assert "silent passes (held, but the independent check fails): 0" in done.stdout
    assert "fig7 SAS on paper 0.4 m/s:" in done.stdout


def test_random_lines_lie_at_the_asked_distance_and_repeat_with_the_seed():
    a = random_cases(20, 7, (0.002, 0.06), (0.1, 0.4), ["paper", "B1"], ["on"])
    b = random_cases(20, 7, (0.002, 0.06), (0.1, 0.4), ["paper", "B1"], ["on"])
    assert a == b
    for case in a:
        d = distance_to_singular_point(np.array(case.start), np.array(case.end))
        assert 0.002 <= d <= 0.06 and abs(d - case.distance) < 1e-9
        middle = 0.5 * (np.array(case.start) + np.array(case.end))
        assert abs(np.linalg.norm(middle - SINGULAR_POINT) - d) < 1e-9
        assert 0.1 <= case.speed <= 0.4


def test_independent_verification_catches_a_jump(model):
    scenario = load_scenario("paper-test1")
    q0 = np.radians([36.0, 0.0, -4.0, 93.0, 54.0, -95.0])
    q = np.repeat(q0[None], 5, axis=0)
    p = np.array([model.forward(qk)[0] for qk in q])
    assert verify_commands(model, scenario, q0, q, p)[0]
    q[3:, 3] -= np.pi  # a wrist flip at tick 3
    ok, velocity_ratio, _ = verify_commands(model, scenario, q0, q, p)
    assert not ok and velocity_ratio > 100
