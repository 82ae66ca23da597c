#!/usr/bin/env python3
"""An external planner that speaks the wire contract only: no import from this project.

It plans the paper's first test (a straight line at 0.4 m/s with a trapezoidal speed profile,
constant orientation RPY [pi/2, 0, pi/2]) and streams it to the SAS service, a window ahead of
the robot. Copy it to start your own planner: everything it needs is eclipse-zenoh, ``struct``
and ``math``, and the layouts of docs/wire.md.

    python planner/examples/external_planner.py -c runs/<time>/zenoh/planner.json5 [--prefix sas]

The Zenoh config (``-c``) carries the planner's credentials: ``sas-stack run`` writes one per
run, ``sas-stack keys`` one per certificate (docs/wire.md, "Joining a run"). It waits for the
router (``--wait``, one line and exit 1 if it never answers), sends a window ahead of the
robot's tick (by default ``sas/info``'s ``best_ticks``) and exits 0 once the robot reports
FINISHED or STOPPED after its motion started.
"""

import argparse
import json
import math
import signal
import struct
import sys
import threading
import time

import zenoh

HEADER = struct.Struct("<HBBQd")  # magic, version, type, tick, t
REFERENCE = struct.Struct("<I24d")  # flags, p v a R(row-major) w alpha
STATE_TICK = struct.Struct("<Q")  # tick field of any message: offset 4
STATE_STATUS = struct.Struct("<I")  # status field of a STATE: offset 20 (after the header)
MAGIC, VERSION, TYPE_REFERENCE, FLAG_LAST = 0x5A53, 1, 1, 1
RUNNING, STOPPED, FINISHED = 2, 3, 4  # robot/state status values (docs/wire.md)
DT = 0.002  # [s], until robot/info answers with the robot's dt
WINDOW = 250  # [ticks] ahead of the robot, if sas/info does not answer


def plan(start, end, speed, accel, dt=DT):
    """Yield (position, velocity, acceleration) every dt [s] along a trapezoidal line."""
    length = math.dist(start, end)
    u = [(e - s) / length for s, e in zip(start, end, strict=True)]
    t_acc = speed / accel
    d_acc = 0.5 * accel * t_acc * t_acc
    t_cruise = (length - 2 * d_acc) / speed
    total = 2 * t_acc + t_cruise
    n = int(math.ceil(total / dt)) + 1
    for k in range(n):
        t = min(k * dt, total)
        if t < t_acc:
            s, v, a = 0.5 * accel * t * t, accel * t, accel
        elif t < t_acc + t_cruise:
            s, v, a = d_acc + speed * (t - t_acc), speed, 0.0
        else:
            r = total - t
            s, v, a = length - 0.5 * accel * r * r, accel * r, -accel
        if k == n - 1:
            s, v, a = length, 0.0, 0.0
        yield (
            [p + s * d for p, d in zip(start, u, strict=True)],
            [v * d for d in u],
            [a * d for d in u],
        )


def rotation_rpy(alpha, beta, gamma):
    """Rx(alpha) Ry(beta) Rz(gamma), row-major."""
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    return [
        cb * cg,
        -cb * sg,
        sb,
        ca * sg + sa * sb * cg,
        ca * cg - sa * sb * sg,
        -sa * cb,
        sa * sg - ca * sb * cg,
        sa * cg + ca * sb * sg,
        ca * cb,
    ]


def robot_dt(session, prefix, timeout=30.0):
    """The robot's tick [s], from its <prefix>/robot/info queryable (answered before start)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in session.get(f"{prefix}/robot/info", timeout=2.0):
            if reply.ok is not None:
                return float(json.loads(reply.ok.payload.to_bytes())["dt"])
        time.sleep(0.2)
    print(f"no answer from {prefix}/robot/info: assuming dt = {DT} s")
    return DT


def sas_window(session, prefix, timeout=30.0):
    """The window ``sas/info`` advises (``window.best_ticks``), or None if it never answers."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:  # the SAS service may still be starting
        for reply in session.get(f"{prefix}/sas/info", timeout=2.0):
            if reply.ok is not None:
                try:
                    return int(json.loads(reply.ok.payload.to_bytes())["window"]["best_ticks"])
                except (ValueError, KeyError, TypeError):
                    return None
        time.sleep(0.2)
    return None


def open_session(config, wait):
    """Open the Zenoh session, retrying for ``wait`` [s] until the router answers."""
    deadline = time.monotonic() + wait
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                fail(
                    f"cannot join the run after {wait:g} s ({one_line(exc)}): is the stack up,"
                    " is -c this run's planner config (credentials), is no other process using"
                    " it?"
                )
            time.sleep(0.5)


def one_line(exc):
    """A Zenoh error as one line: its source path and a JSON5 excerpt's drawing left out."""
    lines = [line.strip() for line in str(exc).split(" at /")[0].splitlines() if line.strip()]
    where = [line[3:].strip() for line in lines if line.startswith("-->")]
    what = [line[1:].strip() for line in lines if line.startswith("=")]
    if where and what:
        return f"line:column {where[0]}: {what[0]}"
    return lines[0] if lines else type(exc).__name__


def fail(message, code=1):
    """One line on stderr, then exit."""
    print(f"external_planner: {message}", file=sys.stderr)
    sys.exit(code)


def main():
    """Plan, then stream the references until the robot is done or SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-c", "--config", help="Zenoh JSON5 config (credentials, endpoints)")
    parser.add_argument("-e", "--connect", action="append", default=[])
    parser.add_argument("-l", "--listen", action="append", default=[])
    parser.add_argument("--mode")
    parser.add_argument("--prefix", default="sas")
    parser.add_argument(
        "--window", type=int, help="ticks ahead of the robot (default: sas/info's best_ticks)"
    )
    parser.add_argument(
        "--wait", type=float, default=60.0, help="seconds to wait for the router (default 60)"
    )
    parser.add_argument(
        "--line",
        default="0.65,0.83,1.12,-0.2,0.83,1.12",
        help="start and end x,y,z [m], six numbers (default: the paper's test 1)",
    )
    parser.add_argument("--speed", type=float, default=0.4, help="cruise speed [m/s]")
    args = parser.parse_args()
    try:
        ends = [float(v) for v in args.line.split(",")]
    except ValueError:
        ends = []
    if len(ends) != 6 or not 0.0 < args.speed <= 2.0:
        parser.error("--line: six numbers x0,y0,z0,x1,y1,z1 [m]; --speed: in (0, 2] m/s")
    if args.window is not None and args.window < 1:
        parser.error(f"--window: must be >= 1 tick, got {args.window}")
    if not args.wait >= 0.0:
        parser.error(f"--wait: must be >= 0 s, got {args.wait}")

    rotation = rotation_rpy(math.pi / 2, 0.0, math.pi / 2)

    try:
        config = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
        if args.mode:
            config.insert_json5("mode", json.dumps(args.mode))
        config.insert_json5("scouting/multicast/enabled", "false")
        if args.connect:
            config.insert_json5("connect/endpoints", json.dumps(args.connect))
        if args.listen:
            config.insert_json5("listen/endpoints", json.dumps(args.listen))
    except (zenoh.ZError, ValueError) as exc:
        fail(f"-c {args.config}: {one_line(exc)}", code=2)
    session = open_session(config, args.wait)
    dt = robot_dt(session, args.prefix)
    window = args.window or sas_window(session, args.prefix)
    if window is None:
        print(f"no answer from {args.prefix}/sas/info: a window of {WINDOW} ticks")
        window = WINDOW
    samples = list(plan(ends[:3], ends[3:], speed=args.speed, accel=2.0, dt=dt))
    robot_tick = [0]
    next_tick = 0
    started = threading.Event()  # the robot ran this motion (seen RUNNING after a reference)
    done = []  # the robot's final status, once seen
    consumer = threading.Event()
    wake = threading.Event()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: (stop.set(), wake.set()))

    def on_state(sample):
        payload = sample.payload.to_bytes()
        robot_tick[0] = STATE_TICK.unpack_from(payload, 4)[0]
        status = STATE_STATUS.unpack_from(payload, HEADER.size)[0]
        if status == RUNNING and next_tick > 0:
            started.set()
        elif status in (FINISHED, STOPPED) and started.is_set() and not stop.is_set():
            done.append("FINISHED" if status == FINISHED else "STOPPED")
            stop.set()  # the robot is done with this motion: so is the planner
        wake.set()

    def on_alive(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            consumer.set()
            wake.set()

    pub = session.declare_publisher(
        f"{args.prefix}/planner/reference", congestion_control=zenoh.CongestionControl.BLOCK
    )
    subs = [
        session.declare_subscriber(f"{args.prefix}/robot/state", on_state),
        session.liveliness().declare_subscriber(
            f"{args.prefix}/alive/sas_service", on_alive, history=True
        ),
    ]
    token = session.liveliness().declare_token(f"{args.prefix}/alive/planner")
    while not stop.is_set():
        wake.wait(0.05)
        wake.clear()
        if not consumer.is_set():
            continue
        while next_tick < len(samples) and next_tick <= robot_tick[0] + window:
            p, v, a = samples[next_tick]
            last = next_tick == len(samples) - 1
            body = REFERENCE.pack(
                FLAG_LAST if last else 0, *p, *v, *a, *rotation, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            )
            pub.put(HEADER.pack(MAGIC, VERSION, TYPE_REFERENCE, next_tick, next_tick * dt) + body)
            next_tick += 1
    token.undeclare()
    for sub in subs:
        sub.undeclare()
    pub.undeclare()
    session.close()
    if done:
        print(f"the robot is {done[0]}: done ({next_tick} references sent)", flush=True)


if __name__ == "__main__":
    main()
