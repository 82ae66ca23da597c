"""``sas-stack paper``: Table I, Figs. 3-6, 7 and 9 beside the paper's, with the baselines."""

import csv
import math

import numpy as np
import pytest
from stack_helpers import cli

from sas_stack.lab import fig3_6, fig7, fig9, paper, scan
from sas_stack.lab import table1 as table_one


def test_table1_cases_are_the_papers_lines_and_speeds():
    cases = table_one.table1_cases()
    # 16 SAS rows and the 4 CSAS ones; then each SAS row as the paper wrote it and with issue
    # 10's look-ahead, each CSAS row with the other end choice
    assert len(table_one.PAPER_TABLE1) == 20 and len(cases) == 20 + 12 + 4 + 12
    assert [c.sas for c in cases].count("paper") == 12
    vertical = [c for c in cases if c.family == "table1-vertical"]
    horizontal = [c for c in cases if c.family == "table1-horizontal"]
    assert {round(c.distance * 1e3, 6) for c in vertical} == {5.0}  # Section VII: 5 mm
    assert {round(c.distance * 1e3, 6) for c in horizontal} == {3.5}  # and 3.5 mm
    assert all(c.start[1] == c.end[1] == 0.83 for c in cases)  # in the plane y = 0.83
    on = sorted({(c.family, c.speed) for c in cases if c.sas == "on"})
    assert on == [
        ("table1-horizontal", 0.03),
        ("table1-horizontal", 0.2),
        ("table1-horizontal", 0.4),
        ("table1-vertical", 0.1),
        ("table1-vertical", 0.2),
        ("table1-vertical", 0.4),
    ]


# the vertical line's SAS-off, SAS and CSAS rows at their hardest speed (the whole table takes
# minutes: `sas-stack paper table1`; the hardest horizontal row is in test_preview.py)
TABLE1_ROWS = ("2", "5-B1", "6-B1")


@pytest.fixture(scope="module")
def table1(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1")
    done = cli(
        "paper",
        "table1",
        "--experiments",
        ",".join(TABLE1_ROWS),
        "--time-scaling",
        "on",
        "--out",
        str(out),
        "--no-progress",
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    with open(out / "table1.csv") as stream:
        rows = list(csv.DictReader(stream))
    return out, rows, done.stdout


def test_every_row_is_verified_independently_and_printed_beside_the_paper(table1):
    out, rows, stdout = table1
    expected = table_one.table1_rows(table_one.select_rows(TABLE1_ROWS))
    assert [(r["experiment"], r["sas"]) for r in rows] == [(p.experiment, m) for p, m in expected]
    assert [r["sas"] for r in rows] == [
        "off", "on", "csas", "paper", "csas-continuous", "preview"
    ]  # fmt: skip
    off, on, csas, paper_sas, continuous, preview = rows
    assert off["verdict"] == "violation"  # the paper's experiment 2: stopped by the controller
    assert paper_sas["verdict"] == "bound_stop"  # the paper's SAS: a controlled stop here
    # the project's SAS, issue 10's look-ahead and the CSAS-like baseline hold, verified
    for row in (on, preview, csas, continuous):
        assert row["verdict"] == "held" and row["independent_ok"] == "True"
    # within the paper's deviation on this row (6.58°)
    assert float(on["deviation_deg"]) < 6.58
    for row in rows:
        if row["verdict"] == "held":
            assert row["independent_ok"] == "True"  # no silent pass
    text = (out / "table1.md").read_text()
    assert "| 5-B1 | vertical | on | B1 | 0.4 | 6.58 |" in text and text in stdout
    assert "| 6-B1 | vertical | csas | B1 | 0.4 | 15.61 |" in text


def test_the_hybrid_columns_sit_beside_toppra_and_the_uniform_slowdown(table1):
    """--time-scaling on: the SAS row also runs with the hybrid, beside TOPP-RA's law."""
    out, rows, _ = table1
    on = next(r for r in rows if r["sas"] == "on")
    # the SAS alone holds 5-B1: the hybrid loses nothing there
    assert on["hybrid_verdict"] == "held" and on["hybrid_independent_ok"] == "True"
    assert float(on["hybrid_lost_s"]) == 0.0
    # the time-optimal law of the nominal orientation slows down, less than the uniform one
    assert on["topp_status"] == "ok"
    assert 0.0 < float(on["topp_lost_s"]) < float(on["time_scaling_lost_s"])
    assert float(on["topp_qdd_ratio"]) < 1.01  # sampled at dt, by backward differences
    for row in rows:
        if row["sas"] != "on":
            assert row["hybrid_verdict"] == ""  # only the SAS rows run with the hybrid
    text = (out / "table1.md").read_text()
    assert "hybrid: verdict, time lost [s]" in text and "TOPP-RA time lost [s]" in text
    assert "| held, 0.00 |" in text


def test_time_scaling_is_refused_where_no_table_has_its_columns():
    done = cli("paper", "fig7", "--time-scaling", "on")
    assert done.returncode == 2 and "--time-scaling: only table1 and fig9" in done.stderr


def test_a_table1_row_that_does_not_exist_is_a_one_line_error():
    done = cli("paper", "table1", "--experiments", "5-B1,13")
    assert done.returncode == 2 and "allowed: 1, 2, 3-B1" in done.stderr
    assert "Traceback" not in done.stderr


def test_the_time_scaling_baseline_is_the_fastest_held_speed(table1):
    _, rows, _ = table1
    scan._init_worker("paper-test1", paper.BRANCH)  # this process runs the checks itself
    speeds = {(r["line"], r["bounds"]): float(r["time_scaling_speed"]) for r in rows}
    for (line, bounds), speed in speeds.items():
        assert 0.01 <= speed < 0.4
        # the speed found holds with the SAS off; 2 % faster does not
        assert table_one._held(line, speed, bounds)[0]
        assert not table_one._held(line, speed * 1.02, bounds)[0]
    for row in rows:
        if row["sas"] in table_one.SAS_ROW_MODES:
            assert float(row["time_scaling_lost_s"]) > 0  # slower than the case's speed


def test_precluded_heights_are_the_runs_of_consecutive_failures():
    rows = [{"z": 1.05 + 0.001 * i, "held": h, "step": 0.001} for i, h in enumerate("yynnnyny")]
    rows = [{**r, "held": r["held"] == "y"} for r in rows]
    assert fig7.precluded(rows) == [(1.052, 1.054), (1.056, 1.056)]
    assert fig7.precluded([{**r, "held": True} for r in rows]) == []


def test_fig7_writes_the_band_beside_the_papers(tmp_path):
    done = cli(
        "paper",
        "fig7",
        "--speeds",
        "0.4",
        "--z-step",
        "0.035",
        "--out",
        str(tmp_path),
        "--no-progress",
        timeout=600,
    )  # z = 1.05, 1.085, 1.12
    assert done.returncode == 0, done.stderr[-2000:]
    text = (tmp_path / "fig7.md").read_text()
    assert "| 0.4 | on | [1.065, 1.092] |" in text and text in done.stdout
    assert (tmp_path / "fig7.png").stat().st_size > 1000
    with open(tmp_path / "fig7_runs.csv") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 15 and all(r["silent"] == "False" for r in rows)  # 3 heights × 5 modes


def test_fig9_stops_each_approach_at_its_first_line_that_does_not_hold(tmp_path):
    done = cli(
        "paper",
        "fig9",
        "--speeds",
        "0.4",
        "--slopes",
        "inf",
        "--out",
        str(tmp_path),
        "--no-progress",
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    with open(tmp_path / "fig9.csv") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == 8  # the vertical, above and below p̄: SAS on, paper, off, CSAS-like
    scan._init_worker("paper-test1", paper.BRANCH)
    for row in rows:
        if row["mm"] in ("", "0"):
            continue
        slope, side, mm, sas = float(row["slope"]), int(row["side"]), int(row["mm"]), row["sas"]
        assert fig9._fig9_held(slope, side, mm, 0.4, sas)  # the distance reported holds
        assert not fig9._fig9_held(slope, side, mm - 1, 0.4, sas)  # 1 mm closer does not
    text = (tmp_path / "fig9.md").read_text()
    assert "| 0.4 | ∞ |" in text and "SAS on: at least 3 times closer than SAS off in" in text
    assert fig9._three_times_closer(0, 12) and fig9._three_times_closer(4, 12)
    assert not fig9._three_times_closer(5, 12) and not fig9._three_times_closer(None, 12)


def test_fig3_6_compares_the_sas_no_sas_and_the_csas_like_baseline(tmp_path):
    done = cli("paper", "fig3-6", "--out", str(tmp_path), timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    for name in ("fig3_joint4", "fig3_joint6", "fig4_alpha", "fig5_beta", "fig6_gamma"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    text = (tmp_path / "fig3_6.md").read_text()
    assert text in done.stdout
    with open(tmp_path / "fig3_6.csv") as stream:
        rows = list(csv.DictReader(stream))
    by_mode = {m: [r for r in rows if r["mode"] == m] for m in fig3_6.FIG3_6_MODES}
    bound_v, bound_a = 10.0, 100.0  # paper-test1's bounds
    for mode, trace in by_mode.items():
        qd4 = max(abs(float(r["qd4"])) for r in trace)
        qdd4 = max(abs(float(r["qdd4"])) for r in trace)
        if mode == "off":  # Fig. 3's dashed lines: joint 4 leaves its bounds
            assert qd4 > bound_v and qdd4 > bound_a
        else:
            assert qd4 <= bound_v and qdd4 <= bound_a + 1e-9
    # the SAS leaves γ alone on this path, as the paper notes; the CSAS-like one deviates
    # for longer and starts far from p̄ (Figs. 4-6)
    assert max(abs(float(r["gamma"])) for r in by_mode["paper"]) < 1e-9

    def deviated(trace):  # (ticks with |Φ| > 0.05°, the tool's distance from p̄ at the first)
        rows = [
            r
            for r in trace
            if max(abs(float(r[a])) for a in ("alpha", "beta", "gamma"))
            > math.radians(fig3_6.DEVIATED_DEG)
        ]
        first = np.array([float(rows[0][k]) for k in ("x", "y", "z")])
        return len(rows), float(np.linalg.norm(first - paper.P_BAR))

    (csas_ticks, csas_from), (sas_ticks, sas_from) = (
        deviated(by_mode["csas"]),
        deviated(by_mode["on"]),
    )
    assert csas_ticks > 2 * sas_ticks and csas_from > 2 * sas_from


def test_results_blocks_are_replaced_between_their_markers_only(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "table1.md").write_text("| new | table |\n")
    results = tmp_path / "results.md"
    results.write_text(
        "intro\n<!-- sas-stack paper table1 -->\n| old |\n<!-- end table1 -->\noutro\n"
    )
    paper.update_results(results, "table1", out)
    assert results.read_text() == (
        "intro\n<!-- sas-stack paper table1 -->\n| new | table |\n<!-- end table1 -->\noutro\n"
    )
    with pytest.raises(ValueError, match="needs one '<!-- sas-stack paper fig7 -->'"):
        paper.update_results(results, "fig7", out)
    done = cli("paper", "fig7", "--results", str(results), "--out", str(out))
    assert done.returncode == 2 and "--results" in done.stderr and "Traceback" not in done.stderr
