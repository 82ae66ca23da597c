"""Benchmark of the SAS core: per-cycle compute time, LP time and warm-start statistics."""

from __future__ import annotations

import time
from typing import Any

from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference
from sas_base.stats import percentiles_us
from sas_service.core.bounds import build_lp
from sas_service.core.cycle import SasOutput
from sas_service.core.errors import SasError
from sas_service.core.highs_reference import solve_with_highs
from sas_service.core.lp import LinearProgram, solve
from sas_stack.config import Scenario, with_sas_mode
from sas_stack.run.simulate import simulate


def bench(
    scenario: Scenario, model: RobotModel, repeat: int = 3, compare_highs: bool = True
) -> dict[str, Any]:
    """Run ``scenario`` with the SAS ``repeat`` times; timing of every cycle.

    With ``compare_highs`` the LPs of the last run are also built and solved again, with our
    simplex (warm-started as in the cycle) and with HiGHS (if installed), timed in the same
    process, for a same-machine ratio. ``lp_us`` is the cycle's whole compiled EBE call (the
    terms, the LP, the NFS step, q̈ and the checks: :mod:`sas_service.core.chain`).
    """
    cycle_ns: list[int] = []
    lp_ns: list[int] = []
    warm: dict[str, float] = {}
    verdict: dict[str, Any] = {}
    programs: list[LinearProgram] = []

    def keep_lp(_ref: CartesianReference, out: SasOutput) -> None:
        if out.terms is not None:
            programs.append(build_lp(out.terms, scenario.params.k, scenario.params.objective))

    paper = with_sas_mode(scenario, "paper")
    paper_ns: list[int] = []
    paper_verdict: dict[str, Any] = {}
    for run in range(repeat):  # the two modes alternate, so that both see the same machine
        last = run == repeat - 1
        result = simulate(
            scenario, model, sas_enabled=True, observers=[keep_lp] if last and compare_highs else []
        )
        cycle_ns += result.cycle_ns
        lp_ns += result.lp_ns
        warm = result.summary["warm_start"]  # identical each run: the run is deterministic
        verdict = result.summary["verdict"]  # judged by the controller's checks, as every run
        if paper.params != scenario.params:
            result = simulate(paper, model, sas_enabled=True)
            paper_ns += result.cycle_ns
            paper_verdict = result.summary["verdict"]
    report: dict[str, Any] = {
        "scenario": scenario.name,
        "repeat": repeat,
        "sas_cycle_us": percentiles_us(cycle_ns),
        "paper_sas_cycle_us": percentiles_us(paper_ns),
        "paper_verdict": paper_verdict,
        "lp_us": percentiles_us(lp_ns),
        "warm_start": warm,
        "verdict": verdict,
    }
    if programs:
        ours_ns, basis = [], None
        for lp in programs:  # warm-started from the previous basis, as the cycle does
            start = time.perf_counter_ns()
            basis = solve(lp, basis).basis
            ours_ns.append(time.perf_counter_ns() - start)
        report["ours_lp_us"] = percentiles_us(ours_ns)
        try:
            highs_ns = []
            for lp in programs:
                start = time.perf_counter_ns()
                solve_with_highs(lp)
                highs_ns.append(time.perf_counter_ns() - start)
            report["highspy_lp_us"] = percentiles_us(highs_ns)
        except SasError as exc:
            report["highspy_lp_us"] = str(exc)
    return report


def format_report(report: dict[str, Any]) -> str:
    """Human-readable table of :func:`bench`'s report."""
    lines = [f"scenario {report['scenario']}, {report['repeat']} runs"]
    for key, label in (
        ("sas_cycle_us", "SAS cycle (--sas on)"),
        ("paper_sas_cycle_us", "SAS cycle (--sas paper)"),
        ("lp_us", "EBE call in the cycle"),
        ("ours_lp_us", "LP (ours)"),
        ("highspy_lp_us", "LP highspy"),
    ):
        r = report.get(key)
        if not r:
            continue
        if isinstance(r, str):
            lines.append(f"  {label:23s} {r}")
            continue
        lines.append(
            f"  {label:23s} [us]  p50 {r['p50']:8.1f}  p99 {r['p99']:8.1f}"
            f"  p99.9 {r['p999']:8.1f}  max {r['max']:8.1f}  mean {r['mean']:8.1f}  (n={r['n']})"
        )
    on, paper = report.get("sas_cycle_us"), report.get("paper_sas_cycle_us")
    if on and paper:
        lines.append(
            f"  on / paper, same run: p50 x{on['p50'] / paper['p50']:.2f},"
            f" p99 x{on['p99'] / paper['p99']:.2f}"
        )
    w = report["warm_start"]
    lines.append("  warm start: " + ", ".join(f"{name} {100 * w[name]:.2f} %" for name in w))
    for key, label in (("verdict", "verdict (on)"), ("paper_verdict", "verdict (paper)")):
        v = report.get(key) or {}
        if v:
            lines.append(f"  {label}: {'held' if v['held'] else v['kind'] + ': ' + v['message']}")
    return "\n".join(lines)
