"""One hash over the commands of a fixed set of in-process runs: a reshaping must keep it.

Every command (q, q̇, q̈) and Φ̂ of 121 runs: paper-test1; Table I's SAS and SAS-off cases in
every mode (on, paper, preview, off); 60 random lines 0-60 mm from p̄ at 0.05-0.5 m/s with the
bound sets paper, B1 and B2 (seed 7); the hybrid on 20 of them. Prints one line per run (its
hash and verdict) and the total. Run it before and after a change that must not change
behaviour (docs/architecture.md):

    .venv/bin/python scripts/behaviour_hash.py
"""

import dataclasses
import hashlib
import multiprocessing

import numpy as np

from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_stack.config import load_scenario
from sas_stack.lab import scan, table1
from sas_stack.run.simulate import simulate


def cases() -> list:
    """(name, case) of every run; case None: paper-test1 as configured."""
    out = [("paper-test1", None)]
    out += [(None, c) for c in table1.table1_cases() if not c.sas.startswith("csas")]
    lines = scan.random_cases(60, 7, (0.0, 0.06), (0.05, 0.5), ["paper", "B1", "B2"], ["on"])
    out += [(None, c) for c in lines]
    out += [(None, dataclasses.replace(c, time_scaling=True)) for c in lines[:20]]
    return out


def run(item) -> tuple[str, str]:
    """(the run's name, its commands' hash and verdict)."""
    name, case = item
    model = RobotModel(urdf_path())
    base = load_scenario("paper-test1")
    digest = hashlib.sha256()

    def keep(_ref, out) -> None:
        command = out.command
        for values in (command.q, command.qd, command.qdd, out.phi_hat):
            digest.update(np.ascontiguousarray(np.asarray(values, dtype=float)).tobytes())

    if case is None:
        result = simulate(base, model, observers=[keep])
    else:
        name = f"{case.family}-{case.index}-{case.sas}-{case.time_scaling}"
        scenario = scan.scenario_of(base, case)
        result = simulate(scenario, model, sas_enabled=case.sas != "off", observers=[keep])
    return name, f"{digest.hexdigest()[:16]} {result.summary['verdict']['kind']}"


if __name__ == "__main__":
    with multiprocessing.Pool(2) as pool:
        results = pool.map(run, cases())
    total = hashlib.sha256()
    for name, digest in results:
        print(name, digest)
        total.update(f"{name} {digest}\n".encode())
    print("RUNS", len(results), "TOTAL", total.hexdigest())
