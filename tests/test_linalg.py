"""The compiled kernels of the cycle against NumPy, and no compilation inside a run."""

import json
import subprocess
import sys

import numpy as np
import pytest

from sas_base.rotations import cross3, rpy_rate_matrix, rpy_rate_matrix_dot
from sas_service.core.linalg import (
    cross,
    inverse_or_raise,
    invert,
    matmul,
    matvec,
    rate_matrix,
    rate_matrix_dot,
)


def test_inverse_matches_numpy(rng):
    """2,000 random matrices, 2x2 to 13x13, conditioned up to ~1e6."""
    for _ in range(2000):
        n = int(rng.integers(2, 14))
        matrix = rng.normal(size=(n, n)) + np.diag(rng.uniform(-3, 3, n))
        if np.linalg.cond(matrix) > 1e6:
            continue
        ok, inverse = invert(matrix)
        assert ok
        np.testing.assert_allclose(inverse, np.linalg.inv(matrix), rtol=1e-7, atol=1e-9)


def test_singular_matrices_are_reported():
    ok, _ = invert(np.array([[1.0, 2.0], [2.0, 4.0]]))
    assert not ok
    ok, _ = invert(np.array([[np.nan, 0.0], [0.0, 1.0]]))
    assert not ok
    with pytest.raises(np.linalg.LinAlgError, match="singular 3x3"):
        inverse_or_raise(np.zeros((3, 3)))


def test_products_and_rate_maps_match_numpy(rng):
    for _ in range(500):
        a, b = rng.normal(size=(6, 3)), rng.normal(size=(3, 4))
        x, y = rng.normal(size=3), rng.normal(size=3)
        phi, phi_dot = rng.uniform(-1.5, 1.5, 3), rng.normal(size=3)
        np.testing.assert_allclose(matmul(a, b), a @ b, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(matvec(a, x), a @ x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cross(x, y), cross3(x, y), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rate_matrix(phi), rpy_rate_matrix(phi), atol=1e-15)
        np.testing.assert_allclose(
            rate_matrix_dot(phi, phi_dot), rpy_rate_matrix_dot(phi, phi_dot), atol=1e-14
        )


NO_COMPILE_PROBE = """
import json
import numba
import numpy as np
from sas_base.config import urdf_path
from sas_base.kinematics import RobotModel
from sas_base.messages import CartesianReference
from sas_service.core import bounds, cycle, filters, linalg, lp, synthesizer
from sas_stack.config import load_scenario
from sas_stack.run.simulate import simulate


def signatures():
    out = {}
    for i, k in enumerate(linalg.KERNELS):
        out[k.__name__ + str(i)] = [str(s) for s in k.signatures]
    for module in (bounds, filters, linalg, lp, synthesizer):
        for name, value in vars(module).items():
            if isinstance(value, numba.core.registry.CPUDispatcher):
                out[module.__name__ + "." + name] = [str(s) for s in value.signatures]
    return out


scenario = load_scenario("paper-test1")
model = RobotModel(urdf_path())
sas_cycle = cycle.SasCycle(model, scenario.params)  # warms the kernels up, as every node does
before = signatures()
on = simulate(scenario, model, sas_enabled=True)
off = simulate(scenario, model, sas_enabled=False, stop_on_violation=False)
# references built otherwise: by the validating constructor, Fortran- and C-ordered
q = (model.lower + model.upper) / 2
q[4] = 0.4
p, rotation = model.forward(q)
state = cycle.SasState.initial(q)
for tick, r in enumerate((rotation, np.asfortranarray(rotation), np.ascontiguousarray(rotation))):
    zero = np.zeros(3)
    ref = CartesianReference(tick, 0.002 * tick, p, zero, zero, r, [0, 0, 0], [0, 0, 0])
    out, state = sas_cycle.step(state, ref)
after = signatures()
new = {k: sorted(set(after[k]) - set(before.get(k, []))) for k in after}
print(json.dumps({
    "new": {k: v for k, v in new.items() if v},
    "warmed": sum(len(v) for v in before.values()),
    "held": on.summary["verdict"]["held"],
    "ticks": len(on.cycle_ns) + len(off.cycle_ns),
    "last": out.status.value,
}))
"""


def test_no_kernel_compiles_inside_a_run():
    """In a fresh process, the constructor's warm-up leaves nothing to compile in the cycle.

    A compilation inside the 2 ms cycle would take seconds: paper-test1 with the SAS on (LP,
    filters) and off, and references whose arrays have other layouts, must only use
    signatures compiled before the run.
    """
    done = subprocess.run(
        [sys.executable, "-c", NO_COMPILE_PROBE], capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["held"] and report["ticks"] > 2000 and report["last"] == "ok"
    assert report["warmed"] >= 8
    assert report["new"] == {}


def test_a_changed_source_drops_the_compiled_cache_once(tmp_path, monkeypatch):
    """Numba keys a kernel's cache on its own file: an edit of a module it calls must drop it."""
    from sas_service.core import linalg as module

    package = tmp_path / "pkg"
    cache = package / "__pycache__"
    cache.mkdir(parents=True)
    (package / "a.py").write_text("x = 1\n")
    (cache / "a.f-1.py311.nbi").write_text("stale")
    monkeypatch.setattr(module, "_PACKAGE", package)
    monkeypatch.setattr(module, "_CHECKED", [])
    assert module.drop_stale_cache() and not (cache / "a.f-1.py311.nbi").exists()
    (cache / "a.f-1.py311.nbi").write_text("fresh")
    monkeypatch.setattr(module, "_CHECKED", [])
    assert not module.drop_stale_cache() and (cache / "a.f-1.py311.nbi").exists()  # same sources
    (package / "a.py").write_text("x = 2\n")
    monkeypatch.setattr(module, "_CHECKED", [])
    assert module.drop_stale_cache() and not (cache / "a.f-1.py311.nbi").exists()
    assert not module.drop_stale_cache()  # once per process
