"""The SAS's telemetry sample: the per-tick payload path gives the message path's bytes."""

import numpy as np

from planner.planner import CartesianPlanner
from sas_base import wire
from sas_service.core.cycle import SasCycle, SasState
from sas_service.shell.telemetry import telemetry_of, telemetry_payload
from sas_stack.config import load_scenario
from sas_stack.run.simulate import initial_state


def test_the_payload_path_gives_the_same_bytes_on_a_whole_run(model, rng):
    scenario = load_scenario("paper-test1")
    planner = CartesianPlanner(scenario.planner)
    seen = set()
    for enabled in (True, False):  # LP on (optimal, relaxed, ...) and off
        cycle = SasCycle(model, scenario.params, enabled=enabled)
        state = SasState.initial(initial_state(model, scenario, planner.reference(0)))
        for tick in range(planner.n_ticks):
            out, state = cycle.step(state, planner.reference(tick))
            compute_ns = int(rng.integers(0, 2**40))
            payload = telemetry_payload(out, compute_ns)
            assert payload == wire.encode_telemetry(telemetry_of(out, compute_ns)), tick
            seen.add((out.sd_alarm, telemetry_of(out, 0).lp_status))
            back = wire.decode_telemetry(payload)
            assert back.tick == tick and back.compute_ns == compute_ns
            np.testing.assert_array_equal(back.phi, out.phi)
    assert {(True, "optimal"), (False, "off")} <= seen  # both kinds of tick were compared
