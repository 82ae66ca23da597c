"""``sas-stack scan``: families of lines near the wrist singularity, each run and verified.

Two families, both with the nominal orientation, time law and SAS parameters of a base
scenario (paper-test1 by default):

- ``fig7``: the paper's Fig. 7 lines, [0.65, 0.83, z] → [-0.2, 0.83, z], for a range of
  heights z and speeds;
- ``random``: N random 3-D lines whose closest point to the singular point p̄ lies at a
  distance drawn uniformly in a range, with random directions, speeds and bound sets, from a
  seed (the same seed gives the same lines).

Each line is a full ``simulate`` run (pre-flight, SAS, the controller's checks) in one of
``jobs`` worker processes. Its commanded joints are then verified independently of the run's
own bookkeeping, from the executed commands alone: backward differences of q against the
bounds, joint ranges, and forward kinematics against the path. A run that the verdict calls
held but that this verification rejects is a *silent pass*; the scan reports how many (it must
be zero) and exits 3 if there is any.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import multiprocessing
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.path import Polyline
from sas_base import wire
from sas_base.config import ConfigError, load_bounds, urdf_path
from sas_base.kinematics import RobotModel
from sas_stack.config import (
    Scenario,
    load_scenario,
    with_bounds,
    with_max_deviation,
    with_sas_mode,
    with_time_scaling,
)
from sas_stack.lab.csas import backward_differences, simulate_csas
from sas_stack.run.simulate import PATH_TOLERANCE, simulate

SINGULAR_POINT = np.array([0.0, 0.83, 1.077])  # p̄ of the paper [m]
FIG7_X = (0.65, -0.2)  # [m]
FIG7_Y = 0.83  # [m]
CSAS_MODES = {"csas": "nearest", "csas-continuous": "continuous"}  # mode -> csas end choice
_ROUND = 1e-9  # [rad/s, rad/s²]: the independent check's allowance for float rounding


@dataclass(frozen=True)
class ScanCase:
    """One line of a scan.

    Attributes:
        index: Position in the scan.
        family: "fig7" or "random".
        start: Start point [m], (3,).
        end: End point [m], (3,).
        speed: Cruise speed [m/s].
        bounds: Bound-set name.
        sas: a SAS mode (:mod:`sas_service.core.modes`: "on", "paper", "preview", "off") or a
        baseline:
            "csas" / "csas-continuous" (:mod:`sas_stack.lab.csas`, nearest / continuous end).
        distance: Distance of the line from p̄ [m].
        time_scaling: The hybrid on or off (None: as the base scenario's configuration).
        max_deviation_deg: The hybrid's deviation budget [deg] (None: the configuration's).
    """

    index: int
    family: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    speed: float
    bounds: str
    sas: str
    distance: float
    time_scaling: bool | None = None
    max_deviation_deg: float | None = None


def distance_to_singular_point(start: np.ndarray, end: np.ndarray) -> float:
    """Distance [m] of the infinite line through ``start`` and ``end`` from p̄."""
    direction = (end - start) / np.linalg.norm(end - start)
    offset = SINGULAR_POINT - start
    return float(np.linalg.norm(offset - (offset @ direction) * direction))


def fig7_cases(
    heights: Sequence[float], speeds: Sequence[float], bounds: Sequence[str], sas: Sequence[str]
) -> list[ScanCase]:
    """The paper's Fig. 7 lines at every height [m], speed [m/s], bound set and SAS mode."""
    out = []
    for mode in sas:
        for name in bounds:
            for speed in speeds:
                for z in heights:
                    start = np.array([FIG7_X[0], FIG7_Y, z])
                    end = np.array([FIG7_X[1], FIG7_Y, z])
                    out.append(
                        ScanCase(
                            len(out),
                            "fig7",
                            tuple(start.tolist()),
                            tuple(end.tolist()),
                            float(speed),
                            name,
                            mode,
                            distance_to_singular_point(start, end),
                        )
                    )
    return out


def random_cases(
    count: int,
    seed: int,
    distance: tuple[float, float],
    speed: tuple[float, float],
    bounds: Sequence[str],
    sas: Sequence[str],
    length: float = 0.5,
) -> list[ScanCase]:
    """``count`` random lines of ``length`` [m] centred on their closest point to p̄."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        normal = np.cross(direction, rng.normal(size=3))
        normal /= np.linalg.norm(normal)
        d = float(rng.uniform(*distance))
        centre = SINGULAR_POINT + d * normal
        start, end = centre - 0.5 * length * direction, centre + 0.5 * length * direction
        case_speed = float(rng.uniform(*speed))
        name = str(bounds[int(rng.integers(len(bounds)))])
        for mode in sas:
            out.append(
                ScanCase(
                    len(out),
                    "random",
                    tuple(start.tolist()),
                    tuple(end.tolist()),
                    case_speed,
                    name,
                    mode,
                    d,
                )
            )
    return out


def scenario_of(base: Scenario, case: ScanCase) -> Scenario:
    """The base scenario with the case's line, speed and bound set."""
    spec = dataclasses.replace(
        base.planner,
        path=Polyline.through([list(case.start), list(case.end)]),
        limits=dataclasses.replace(base.planner.limits, speed=case.speed),
    )
    scenario = dataclasses.replace(base, planner=spec, name=f"{case.family}-{case.index}")
    if case.sas not in CSAS_MODES:  # "paper", "preview": the SAS's parameters for that mode
        scenario = with_sas_mode(scenario, case.sas)
    if case.time_scaling is not None:
        scenario = with_time_scaling(scenario, case.time_scaling)
    if case.max_deviation_deg is not None:
        scenario = with_max_deviation(scenario, case.max_deviation_deg)
    return with_bounds(scenario, load_bounds(case.bounds), case.bounds)


def verify_commands(
    model: RobotModel, scenario: Scenario, q_start: np.ndarray, q: np.ndarray, p: np.ndarray
) -> tuple[bool, float, float]:
    """Independent check of executed commands: (ok, worst velocity ratio, worst acc. ratio).

    From the commanded positions ``q`` (n, 6) alone, at rest at ``q_start`` before them:
    backward differences against the bounds, ranges, and FK against the path ``p`` (n, 3).
    """
    b, dt = scenario.params.joint_bounds, scenario.params.dt
    if len(q) == 0:
        return True, 0.0, 0.0
    velocity, acceleration = backward_differences(q, q_start, dt)
    v_ratio = np.where(velocity >= 0, velocity / b.qd_upper, velocity / b.qd_lower)
    a_ratio = np.where(acceleration >= 0, acceleration / b.qdd_upper, acceleration / b.qdd_lower)
    in_range = bool(np.all(q >= model.lower) and np.all(q <= model.upper))
    within = bool(
        np.all(velocity <= b.qd_upper + _ROUND)
        and np.all(velocity >= b.qd_lower - _ROUND)
        and np.all(acceleration <= b.qdd_upper + _ROUND)
        and np.all(acceleration >= b.qdd_lower - _ROUND)
    )
    errors = np.array(
        [math.dist(model.tool_position(qk), pk) for qk, pk in zip(q, p.tolist(), strict=True)]
    )
    on_path = bool(np.all(errors <= PATH_TOLERANCE))
    return in_range and within and on_path, float(v_ratio.max()), float(a_ratio.max())


_WORKER: dict[str, Any] = {}


def _init_worker(base_name: str, branch: str | None) -> None:
    base = load_scenario(base_name)
    if branch is not None:
        base = dataclasses.replace(base, branch=branch)
    _WORKER.update(model=RobotModel(urdf_path()), base=base)


def run_case(case: ScanCase) -> dict[str, Any]:
    """Run one case (in a worker) and return its CSV row."""
    model, base = _WORKER["model"], _WORKER["base"]
    scenario = scenario_of(base, case)
    row: dict[str, Any] = {
        "index": case.index,
        "family": case.family,
        "start": " ".join(f"{v:.6f}" for v in case.start),
        "end": " ".join(f"{v:.6f}" for v in case.end),
        "distance_mm": round(1e3 * case.distance, 6),
        "speed": case.speed,
        "bounds": case.bounds,
        "sas": case.sas,
        "time_scaling": scenario.params.time_scaling.enabled,
    }
    commands: list[np.ndarray] = []
    positions: list[np.ndarray] = []

    def keep(ref, out) -> None:
        commands.append(out.command.q)
        positions.append(ref.position_tool_in_base)

    def keep_csas(ref, cmd, phi) -> None:
        commands.append(cmd.q)
        positions.append(ref.position_tool_in_base)

    try:
        if case.sas in CSAS_MODES:
            end = CSAS_MODES[case.sas]
            result = simulate_csas(scenario, model, observers=[keep_csas], end=end)
        else:
            result = simulate(scenario, model, sas_enabled=case.sas != "off", observers=[keep])
    except ConfigError as exc:  # the start pose has no IK solution
        row.update(verdict="start_unreachable", message=str(exc), independent_ok=True, silent=False)
        return row
    s = result.summary
    verdict = s["verdict"]
    executed = s["cycles"]  # the rejected command, if any, was not executed
    chosen = (s["preflight"] or {}).get("chosen") or (s["preflight"] or {}).get("configured")
    q_start = np.radians(chosen["q_start_deg"])
    ok, v_ratio, a_ratio = verify_commands(
        model, scenario, q_start, np.array(commands[:executed]), np.array(positions[:executed])
    )
    row.update(
        verdict=verdict["kind"],
        branch=chosen["branch"],
        tick=verdict.get("tick", ""),
        joint=verdict.get("joint", ""),
        quantity=verdict.get("quantity", ""),
        value=verdict.get("value", ""),
        bound=verdict.get("bound", ""),
        message=verdict.get("message", ""),
        cycles=executed,
        max_deviation_deg=s["max_deviation_deg"],
        time_lost_s=s["time_scaling"]["time_lost_s"],
        min_rate=s["time_scaling"]["min_rate"],
        independent_ok=ok,
        independent_qd_ratio=v_ratio,
        independent_qdd_ratio=a_ratio,
        silent=bool(verdict["held"] and not ok),
    )
    for name, values in s["max_bound_ratio"].items():
        for j, value in enumerate(values, start=1):
            row[f"{name}_ratio_j{j}"] = value
    for status in wire.SAS_STATUS_CODES:
        row[f"ticks_{status}"] = s["sas_status_ticks"].get(status, 0)
    return row


def columns() -> list[str]:
    """The CSV header."""
    head = ["index", "family", "start", "end", "distance_mm", "speed", "bounds", "sas"]
    head += ["time_scaling", "time_lost_s", "min_rate"]
    head += ["verdict", "branch", "tick", "joint", "quantity", "value", "bound", "message"]
    head += ["cycles", "max_deviation_deg", "independent_ok", "independent_qd_ratio"]
    head += ["independent_qdd_ratio", "silent"]
    for name in ("qd", "qdd", "qd_difference", "qdd_difference"):
        head += [f"{name}_ratio_j{j}" for j in range(1, 7)]
    head += [f"ticks_{status}" for status in wire.SAS_STATUS_CODES]
    return head


def run_scan(
    cases: Sequence[ScanCase],
    out: Path,
    base: str = "paper-test1",
    branch: str | None = None,
    jobs: int = 2,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run every case on ``jobs`` processes, write the CSV to ``out``; the rows, in order."""
    rows = parallel_map(run_case, cases, base, branch, jobs, progress, "run")
    rows.sort(key=lambda r: r["index"])
    write_csv(out, rows, columns())
    return rows


def parallel_map(
    function: Callable[[Any], dict[str, Any]],
    items: Sequence[Any],
    base: str,
    branch: str | None,
    jobs: int,
    progress: bool,
    unit: str,
) -> list[dict[str, Any]]:
    """``function`` over ``items`` on ``jobs`` worker processes, with a progress bar.

    Each worker loads the base scenario and the robot model once; the results come in the
    order of ``items``.
    """
    from tqdm import tqdm

    context = multiprocessing.get_context("spawn")
    with context.Pool(jobs, initializer=_init_worker, initargs=(base, branch)) as pool:
        results: Iterable[dict[str, Any]] = pool.imap(function, items)
        return list(tqdm(results, total=len(items), disable=not progress, unit=unit))


def write_csv(path: Path, rows: Sequence[dict[str, Any]], fieldnames: Sequence[str]) -> None:
    """``rows`` as CSV with a header (missing fields empty)."""
    with open(path, "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(fieldnames), restval="")
        writer.writeheader()
        writer.writerows(rows)


def report(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Lines for the terminal: counts per verdict, worst ratios, silent passes."""
    lines = []
    groups: dict[tuple, Counter] = {}
    for row in rows:
        key = (
            row["family"],
            row["sas"],
            row["bounds"],
            row["speed"] if row["family"] == "fig7" else "",
        )
        groups.setdefault(key, Counter())[row["verdict"]] += 1
    for (family, sas, bounds, speed), counts in sorted(groups.items(), key=str):
        label = f"{family} SAS {sas} {bounds}" + (f" {speed} m/s" if speed != "" else "")
        text = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        lines.append(f"{label}: {text}")
    executed = [r for r in rows if r["verdict"] != "start_unreachable"]
    for name in ("qd_difference", "qdd_difference"):
        held = [r for r in executed if r["verdict"] == "held"]
        worst = max(
            (max(r[f"{name}_ratio_j{j}"] for j in range(1, 7)) for r in held), default=math.nan
        )
        lines.append(f"worst {name} ratio to bound over held runs: {worst:.4f}")
    silent = sum(bool(r["silent"]) for r in rows)
    lines.append(f"silent passes (held, but the independent check fails): {silent}")
    return lines
