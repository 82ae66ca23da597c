#!/usr/bin/env python3
"""A planner that breaks one rule of the wire contract on purpose (``--break``), for the tests.

It streams a short line (0.3 m at 0.4 m/s, paper-test1's orientation) as the example planner
does, a window ahead of the robot, and breaks the rule it is told to at tick :data:`AT`:

- ``none``: keeps every rule (the control case).
- ``v``: v 1.5 times the time law's from tick AT on (p unchanged).
- ``a``: a 1 m/s² off along x from tick AT on.
- ``t``: every header's t is (tick + 1)·dt.
- ``rotation``: the R of tick AT is not a rotation (scaled by 1.01).
- ``gap``: tick AT is never sent.
- ``silence``: a window of 300 ticks; 2 s of silence once the robot is at tick AT, then the
  rest at once.
- ``short-window``: a window of 25 ticks.
- ``last-early``: the last flag one tick early, and one reference more after it.
- ``early-exit``: sends up to tick 400, exits (code 0) once the robot is at tick AT − 50
  (its references let the SAS go on to about tick AT).
- ``no-token``: never declares its liveliness token.
"""

import argparse
import math
import signal
import sys
import threading
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "planner" / "examples"))
from external_planner import (  # noqa: E402 - the example's layouts and line
    FLAG_LAST,
    HEADER,
    MAGIC,
    REFERENCE,
    STATE_TICK,
    TYPE_REFERENCE,
    VERSION,
    plan,
    robot_dt,
    rotation_rpy,
)

BREAKS = (
    "none",
    "v",
    "a",
    "t",
    "rotation",
    "gap",
    "silence",
    "short-window",
    "last-early",
    "early-exit",
    "no-token",
)
AT = 150  # the tick where the rule is broken (on the cruise: the line takes 476 ticks)
EXIT_AT = 400  # early-exit: the last tick sent (past the look-ahead of tick AT), once at AT
START, END = [0.65, 0.83, 1.12], [0.35, 0.83, 1.12]


def body(flags, p, v, a, rotation):
    return REFERENCE.pack(flags, *p, *v, *a, *rotation, *([0.0] * 6))


def main() -> None:
    """Stream the line, broken as asked, until the line is out (and then until SIGTERM)."""
    parser = argparse.ArgumentParser()
    parser.add_argument("-c", "--config")
    parser.add_argument("--prefix", default="sas")
    parser.add_argument("--break", dest="broken", choices=BREAKS, default="none")
    parser.add_argument("--window", type=int, default=600)
    args = parser.parse_args()
    session = zenoh.open(zenoh.Config.from_file(args.config))
    dt = robot_dt(session, args.prefix)
    samples = list(plan(START, END, 0.4, 2.0, dt))
    n = len(samples)
    rotation = rotation_rpy(math.pi / 2, 0.0, math.pi / 2)
    # short-window: below sas/info's min_ticks (251); silence: a little above it
    window = {"short-window": 25, "silence": 300}.get(args.broken, args.window)
    stop, consumer = threading.Event(), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    robot_tick = [0]

    def on_state(sample):
        robot_tick[0] = STATE_TICK.unpack_from(sample.payload.to_bytes(), 4)[0]

    def on_alive(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            consumer.set()

    pub = session.declare_publisher(
        f"{args.prefix}/planner/reference", congestion_control=zenoh.CongestionControl.BLOCK
    )
    subs = [
        session.declare_subscriber(f"{args.prefix}/robot/state", on_state),
        session.liveliness().declare_subscriber(
            f"{args.prefix}/alive/sas_service", on_alive, history=True
        ),
    ]
    token = None
    if args.broken != "no-token":
        token = session.liveliness().declare_token(f"{args.prefix}/alive/planner")
    consumer.wait(30)
    last_tick = n - 2 if args.broken == "last-early" else n - 1
    k = 0
    while not stop.is_set() and k < n:
        if k > robot_tick[0] + window:
            stop.wait(0.002)
            continue
        if args.broken == "early-exit" and k > EXIT_AT:
            while not stop.is_set() and robot_tick[0] < AT - 50:  # mid-run: the robot moves
                stop.wait(0.002)
            break
        if args.broken == "silence" and k == AT + window:  # the robot is at about tick AT
            time.sleep(2.0)
        p, v, a = samples[k]
        rot = rotation
        if k >= AT and args.broken == "v":
            v = [1.5 * x for x in v]
        if k >= AT and args.broken == "a":
            a = [a[0] + 1.0, a[1], a[2]]
        if k == AT and args.broken == "rotation":
            rot = [1.01 * x for x in rotation]
        t = (k + 1) * dt if args.broken == "t" else k * dt
        if not (k == AT and args.broken == "gap"):
            flags = FLAG_LAST if k == last_tick else 0
            pub.put(HEADER.pack(MAGIC, VERSION, TYPE_REFERENCE, k, t) + body(flags, p, v, a, rot))
        k += 1
    if args.broken != "early-exit":
        stop.wait(60)  # as a planner that stays until told to go
    if token is not None:
        token.undeclare()
    for sub in subs:
        sub.undeclare()
    session.close()


if __name__ == "__main__":
    main()
