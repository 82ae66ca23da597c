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


def arguments():
    """The command line, checked (argparse's one line and exit 2 if bad)."""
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
        args.ends = [float(v) for v in args.line.split(",")]
    except ValueError:
        args.ends = []
    if len(args.ends) != 6 or not 0.0 < args.speed <= 2.0:
        parser.error("--line: six numbers x0,y0,z0,x1,y1,z1 [m]; --speed: in (0, 2] m/s")
    if args.window is not None and args.window < 1:
        parser.error(f"--window: must be >= 1 tick, got {args.window}")
    if not args.wait >= 0.0:
        parser.error(f"--wait: must be >= 0 s, got {args.wait}")
    return args


def zenoh_config(args):
    """The session's config: the file given, then the endpoints and mode of the command line."""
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
    return config


class Stream:
    """The references of one motion, sent ``window`` ticks ahead of the robot's latest state."""

    def __init__(self, samples, rotation, dt, window):
        self.samples, self.rotation, self.dt, self.window = samples, rotation, dt, window
        self.robot_tick = 0
        self.next_tick = 0
        self.started = threading.Event()  # the robot ran this motion (RUNNING after a reference)
        self.done = []  # the robot's final status, once seen
        self.consumer = threading.Event()  # the SAS service is alive
        self.wake = threading.Event()
        self.stop = threading.Event()

    def on_state(self, sample):
        """A robot state: its tick; the end of the motion."""
        payload = sample.payload.to_bytes()
        self.robot_tick = STATE_TICK.unpack_from(payload, 4)[0]
        status = STATE_STATUS.unpack_from(payload, HEADER.size)[0]
        if status == RUNNING and self.next_tick > 0:
            self.started.set()
        elif status in (FINISHED, STOPPED) and self.started.is_set() and not self.stop.is_set():
            self.done.append("FINISHED" if status == FINISHED else "STOPPED")
            self.stop.set()  # the robot is done with this motion: so is the planner
        self.wake.set()

    def on_alive(self, sample):
        """The SAS service's liveliness token: references may go."""
        if sample.kind == zenoh.SampleKind.PUT:
            self.consumer.set()
            self.wake.set()

    def send_due(self, pub):
        """Send every reference up to ``window`` ticks past the robot's latest tick."""
        samples = self.samples
        while self.next_tick < len(samples) and self.next_tick <= self.robot_tick + self.window:
            tick = self.next_tick
            p, v, a = samples[tick]
            last = tick == len(samples) - 1
            body = REFERENCE.pack(
                FLAG_LAST if last else 0, *p, *v, *a, *self.rotation, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            )
            pub.put(HEADER.pack(MAGIC, VERSION, TYPE_REFERENCE, tick, tick * self.dt) + body)
            self.next_tick += 1


def main():
    """Plan, then stream the references until the robot is done or SIGINT/SIGTERM."""
    args = arguments()
    rotation = rotation_rpy(math.pi / 2, 0.0, math.pi / 2)
    session = open_session(zenoh_config(args), args.wait)
    dt = robot_dt(session, args.prefix)
    window = args.window or sas_window(session, args.prefix)
    if window is None:
        print(f"no answer from {args.prefix}/sas/info: a window of {WINDOW} ticks")
        window = WINDOW
    samples = list(plan(args.ends[:3], args.ends[3:], speed=args.speed, accel=2.0, dt=dt))
    stream = Stream(samples, rotation, dt, window)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: (stream.stop.set(), stream.wake.set()))
    pub = session.declare_publisher(
        f"{args.prefix}/planner/reference", congestion_control=zenoh.CongestionControl.BLOCK
    )
    subs = [
        session.declare_subscriber(f"{args.prefix}/robot/state", stream.on_state),
        session.liveliness().declare_subscriber(
            f"{args.prefix}/alive/sas_service", stream.on_alive, history=True
        ),
    ]
    token = session.liveliness().declare_token(f"{args.prefix}/alive/planner")
    while not stream.stop.is_set():
        stream.wake.wait(0.05)
        stream.wake.clear()
        if stream.consumer.is_set():
            stream.send_due(pub)
    token.undeclare()
    for sub in subs:
        sub.undeclare()
    pub.undeclare()
    session.close()
    if stream.done:
        sent = stream.next_tick
        print(f"the robot is {stream.done[0]}: done ({sent} references sent)", flush=True)


if __name__ == "__main__":
    main()
