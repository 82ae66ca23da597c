"""A flood of far-future references cannot grow the SAS service's memory (issue 26)."""

import threading
import time

import numpy as np
import psutil
import zenoh
from stack_helpers import long_scenario, options, run, stack_session

from sas_base import wire
from sas_base.messages import CartesianReference
from sas_stack.run.capture import query

BLOCK = zenoh.CongestionControl.BLOCK


def stack_report(stack) -> dict:
    return query(stack.session, f"{stack.keys.prefix}/sas/report", b"") or {}


FLOOD = 100_000  # distinct ticks, all beyond the window the contract allows


def test_far_future_references_are_dropped_with_an_alarm_and_memory_stays_bounded(tmp_path):
    # lockstep: the robot waits while the SAS decodes the flood (in realtime an authorised
    # planner's flood may cost the motion its deadlines: a controlled stop), and the motion
    # lasts longer than the flood takes to send (8 legs were too few once the cycle got faster)
    opts = options(tmp_path, scenario=long_scenario(tmp_path, legs=14), monitor=False)
    keys = wire.Keys(opts.prefix)
    rss: dict[str, int] = {}

    def flood(stack):
        sas = psutil.Process(stack.processes["sas_service"].pid)
        rss["before"] = sas.memory_info().rss
        peak = [rss["before"]]
        done = threading.Event()

        def watch():
            while not done.is_set():
                try:
                    peak[0] = max(peak[0], sas.memory_info().rss)
                except psutil.NoSuchProcess:
                    return
                time.sleep(0.05)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        session = stack_session(stack, "planner")
        rotation = np.eye(3)
        zero = np.zeros(3)
        far = 10 * wire.MAX_REFERENCES_AHEAD
        for k in range(far, far + FLOOD):  # well-formed, each a tick of its own
            ref = CartesianReference(k, k * 0.002, zero + 0.5, zero, zero, rotation, zero, zero)
            session.put(keys.reference, wire.encode_reference(ref))
        rss["rejected"] = stack_report(stack)["rejected_payloads"]
        for _ in range(2):  # and messages far larger than any of the contract's (64 MiB)
            session.put(keys.reference, bytes(64 * 2**20), congestion_control=BLOCK)
        time.sleep(2.0)  # the SAS decodes them meanwhile
        session.close()
        done.set()
        watcher.join()
        rss["peak"] = peak[0]

    result = run(opts, on_running=flood)
    s = result.summary
    assert s["completed"] and "peak" in rss, s["verdict"]
    grown = (rss["peak"] - rss["before"]) / 2**20
    # measured: 85-99 MiB (its FIFO channel and Zenoh's buffers), 370-670 MiB when they were
    # decoded; each 64 MiB message is dropped where it enters (the links' 4 MiB limit)
    assert grown < 200, f"the SAS service grew by {grown:.0f} MiB"
    assert s["alarm_counts"].get("reference_beyond_window", 0) >= 1, s["alarm_counts"]
    assert s["sas_service"]["far_references"] >= 1000
    assert result.exit_code == 0, s["verdict"]  # the motion itself is untouched
    # the 64 MiB messages never reached the SAS: the links reassemble about 4 MiB at most
    assert s["sas_service"]["rejected_payloads"] == rss["rejected"], [
        a for a in s["alarms"] if a["kind"] == "rejected_payload"
    ]
