"""``sas-stack paper pareto`` (sas_stack.lab.pareto): the deviation traded for time."""

from __future__ import annotations

from sas_stack.lab.pareto import run_pareto


def test_the_table_has_every_line_at_every_budget_and_budget_zero_changes_no_orientation(
    tmp_path,
):
    table = run_pareto(
        tmp_path,
        (0.0, 3.0),
        speeds=(0.4,),
        slopes=(0.0,),
        jobs=1,
        progress=False,
        experiments=["5-B2"],
    )
    assert [r["line"] for r in table] == [
        "5-B2",
        "fig9 0.4 m/s m=0 above",
        "fig9 0.4 m/s m=0 below",
    ]
    row = table[0]
    assert row["held_0"] and row["deg_0"] == 0.0 and row["lost_0"] > 0.0  # the time law alone
    assert row["held_3"] and 0.0 < row["deg_3"] <= 3.0 and row["lost_3"] < row["lost_0"]
    assert row["topp_status"] == "ok" and row["paper_deg"] == 6.22
    text = (tmp_path / "pareto.md").read_text()
    assert "| 5-B2 | 6.22 |" in text and "budget 0 (the time law alone) against TOPP-RA" in text
    assert (tmp_path / "pareto.csv").read_text().count("\n") == 4
