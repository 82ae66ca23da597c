"""The compiled front of the cycle (sas_service.core.front) against the separate steps it fuses."""

import math

import numpy as np
import pytest

from sas_base.kinematics import IkStatus
from sas_base.messages import CartesianReference
from sas_base.rotations import rpy_to_matrix
from sas_service.core.cycle import SasCycle, SasState
from sas_service.core.detector import singularity_alarm
from sas_service.core.filters import FilterState
from sas_service.core.front import (
    FAULT,
    FOUND,
    HOLD_BAND,
    HOLD_COSINE,
    NOMINAL_CODE,
    PHI_HAT,
    Q_NOM,
    R_MOD,
    SD,
    Q,
    front_kernel,
)
from sas_stack.config import load_scenario

_CODES = {IkStatus.OK: 0, IkStatus.UNREACHABLE: 1, IkStatus.JOINT_LIMIT: 2}


def _reference(model, q, tick, shift=(0.0, 0.0, 0.0)):
    position, rotation = model.forward(q)
    values = (*(position + shift), *[0.3, -0.1, 0.05], *[0.0] * 3, *rotation.ravel(), *[0.0] * 6)
    return CartesianReference.from_checked_values(tick, tick * 0.002, values)


def _held(new, last):
    """The hold, as docs/sas.md states it: the last Φ̂ while the new one is in its direction
    and at most HOLD_BAND smaller."""
    if last is None:
        return new
    n_new, n_last = float(np.linalg.norm(new)), float(np.linalg.norm(last))
    if n_new == 0.0 or n_last == 0.0:
        return new
    same = float(new @ last) / (n_new * n_last) > HOLD_COSINE
    return last if same and n_last * (1.0 - HOLD_BAND) <= n_new <= n_last else new


def _draw(model, rng):
    """A state and a reference horizon near a random configuration, with a fault at times."""
    lower, upper = model.lower, model.upper
    q = rng.uniform(0.5 * np.maximum(lower, -3.0), 0.5 * np.minimum(upper, 3.0))
    q[4] = rng.choice([-1.0, 1.0]) * rng.uniform(0.0, 0.6)  # near the wrist singularity
    kind = rng.choice(["plain", "plain", "jump", "range", "beyond", "unreachable"])
    q_command = q + rng.normal(0.0, 1e-3, 6)
    j = int(rng.integers(6))
    if kind == "jump":
        q_command[j] += rng.choice([-1.0, 1.0]) * 0.5  # [rad] in one tick
    elif kind == "range":  # racing toward a range limit it could not stop before
        q[j] = upper[j] - 5e-4
        q_command[j] = upper[j] - 1e-2
    elif kind == "beyond":  # the branch's solution leaves the range
        q[j] = upper[j] + 1e-2
        q_command[j] = q[j] - 1e-3
    shift = (5.0, 0.0, 0.0) if kind == "unreachable" else (0.0, 0.0, 0.0)
    step = rng.normal(0.0, 0.01, 6)
    rows = [
        _reference(model, q + k * step, 100 + 25 * k, shift) for k in range(int(rng.integers(1, 6)))
    ]
    phi = np.zeros(3) if rng.random() < 0.5 else rng.normal(0.0, 1e-3, 3)
    last = None if rng.random() < 0.5 else rng.normal(0.0, 0.05, 3)
    state = SasState(
        FilterState(phi, np.zeros(3), np.zeros(3)),
        q + rng.normal(0.0, 1e-3, 6),
        q_command,
        first=bool(rng.random() < 0.1),
        q_command_before=q_command,
        branch=model.branch_of(q),
        phi_hat=last,
    )
    return state, rows, kind


@pytest.mark.parametrize("enabled", [True, False])
def test_the_front_kernel_gives_the_separate_steps_results(model, enabled):
    """Seeded draws, faults among them: the nominal IK, the SD, the look-ahead and its hold,
    the modified IK and the fault tests agree with the Python steps, to the bit."""
    params = load_scenario("paper-test1").params
    cycle = SasCycle(model, params, enabled=enabled)
    look = cycle._look_ahead
    rng = np.random.default_rng(2512)
    seen = {"fault": 0, "found": 0, "sd": 0, "ok": 0}
    for _ in range(400):
        state, rows, _kind = _draw(model, rng)
        ref, later = rows[0], rows[1:]
        branch = state.branch
        s_now = float(ref.tick) - rng.uniform(0.0, 0.9)
        horizon = np.array([r.values() for r in rows]) if enabled else ref.values().reshape(1, 24)
        ticks = np.array([s_now, *[r.tick for r in later]], dtype=float)[: horizon.shape[0]]
        code, out = front_kernel(
            horizon,
            ticks,
            s_now,
            state.q_nominal,
            state.q_command,
            state.filter.position,
            np.zeros(3) if state.phi_hat is None else state.phi_hat,
            state.first,
            enabled,
            look.packed(branch),
            look.consts,
            cycle._front_consts,
            look.directions,
            look.flags,
        )
        p, o_r_t = ref.position_tool_in_base, ref.oRtool
        nominal = cycle.ik(p, o_r_t, state.q_nominal, branch, check_ranges=False)
        assert code & NOMINAL_CODE == _CODES[nominal.status]
        np.testing.assert_array_equal(out[Q_NOM], nominal.q)
        sd, phi_hat = False, None
        if enabled and nominal.ok:
            q5_dot = 0.0 if state.first else (nominal.q[4] - state.q_nominal[4]) / params.dt
            sd = singularity_alarm(nominal.q[4], q5_dot, params.detector)
            if later:
                phi_hat = look(horizon, ticks, nominal.q, s_now, sd, branch)
                if phi_hat is not None and params.modifier.continuous:
                    phi_hat = _held(phi_hat, state.phi_hat)
        assert bool(code & SD) == sd
        assert bool(code & FOUND) == (phi_hat is not None)
        if phi_hat is not None:
            np.testing.assert_array_equal(out[PHI_HAT], phi_hat)
        fault, q, o_r_mod = cycle.stops.modified_fault(state, ref, branch)
        assert bool(code & FAULT) == (fault is not None), fault
        if fault is None:
            np.testing.assert_array_equal(out[Q], q)
            np.testing.assert_allclose(out[R_MOD].reshape(3, 3), o_r_mod, rtol=0, atol=1e-15)
        seen["fault"] += fault is not None
        seen["found"] += phi_hat is not None
        seen["sd"] += bool(sd)
        seen["ok"] += fault is None
    assert seen["fault"] > 60 and seen["ok"] > 100, seen
    if enabled:
        assert seen["found"] > 20 and seen["sd"] > 40, seen


def test_a_packed_horizon_gives_the_cycle_the_same_commands_as_its_preview(model):
    """The playback's ring (``PlaybackTick.horizon``) against the preview's references, along
    paper-test1 at full speed: the same command, Φ and Φ̂ at every tick, the end's ticks
    (the preview capped at the last tick) packed too."""
    from sas_service.core.time_scaling import Playback
    from sas_stack.run.simulate import references_of, run_preflight

    scenario = load_scenario("paper-test1")
    params = scenario.params
    references = references_of(scenario)
    check = run_preflight(model, scenario, references)
    q0 = (check.chosen or check.configured).q_start
    by_tick = {r.tick: r for r in references}
    last = references[-1].tick
    playback = Playback(params.time_scaling, params.modifier, params.dt, references[0].tick)
    packed_cycle, listed_cycle = SasCycle(model, params), SasCycle(model, params)
    packed = listed = SasState.initial(q0)
    used = 0
    for tick, ref in enumerate(references):
        at = playback.tick(by_tick, tick, last)
        later = [by_tick[t] for t in params.modifier.preview_ticks(ref.tick, last)]
        out_a, packed = packed_cycle.step(packed, at.reference, at.preview, at.s, at.horizon)
        out_b, listed = listed_cycle.step(listed, ref, later)
        used += at.horizon is not None
        np.testing.assert_array_equal(out_a.command.q, out_b.command.q)
        np.testing.assert_array_equal(out_a.phi_hat, out_b.phi_hat)
        assert out_a.status is out_b.status
        playback.advance(1.0, out_a.command.qd, out_a.command.qdd, *_acc(params), last)
        if out_a.status.stops:
            break
    assert used == tick + 1 == len(references), (used, tick)
    assert not math.isnan(float(out_a.command.q[0]))


def _acc(params):
    b = params.joint_bounds
    return b.qdd_lower, b.qdd_upper


def test_a_turned_reference_is_in_the_packed_result(model):
    """⁰R_T̃ = ⁰R_T R(Φ) is what the kernel returns with Φ applied."""
    params = load_scenario("paper-test1").params
    cycle = SasCycle(model, params)
    look = cycle._look_ahead
    q = 0.5 * (model.lower + model.upper)
    q[4] = 0.4
    ref = _reference(model, q, 10)
    phi = np.array([0.01, -0.02, 0.005])
    _, out = front_kernel(
        ref.values().reshape(1, 24),
        np.zeros(1),
        10.0,
        q,
        q,
        phi,
        np.zeros(3),
        False,
        True,
        look.packed(model.branch_of(q)),
        look.consts,
        cycle._front_consts,
        look.directions,
        look.flags,
    )
    np.testing.assert_allclose(
        out[R_MOD].reshape(3, 3), ref.oRtool @ rpy_to_matrix(phi), rtol=0, atol=1e-14
    )
