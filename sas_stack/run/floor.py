"""The host's own floor under the sync link: a bare Zenoh state → reply ping-pong.

``sas-stack bench --stack --link sync`` runs this back to back with the stack, on the same
machine, at the same rate and deadline, with the same CPUs and priorities: a ``robot`` process
(robot_sim's CPUs and SCHED_FIFO priority) publishes a 176-byte payload per tick, as robot_sim
publishes a STATE, and a ``reply`` process (the SAS service's CPU) answers each at once with a
176-byte payload, as the SAS answers with a COMMAND, over a direct loopback link with the
control loop's QoS (express, REAL_TIME priority, DROP). A reply not there by the end of its
tick is a miss, the emulator's rule. What the stack misses beyond this floor is the stack's
own doing; what the floor misses is the host's (scheduler, hypervisor, Zenoh).

Run as ``python -m sas_stack.run.floor robot|reply ...`` (:func:`main`); :func:`measure_floor`
starts both and returns their figures.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PAYLOAD = 176  # [bytes] a STATE and a COMMAND on the wire (docs/wire.md)
_TICK = struct.Struct("<Q")
KEY_STATE, KEY_REPLY = "floor/state", "floor/reply"


@dataclass(frozen=True)
class FloorResult:
    """What the bare ping-pong measured.

    Attributes:
        ticks: Ticks run.
        misses: Replies not there by the end of their tick.
        latency_us: Reply latency percentiles (``sas_base.stats.percentiles_us``) [µs].
    """

    ticks: int
    misses: int
    latency_us: dict[str, float]

    @property
    def miss_percent(self) -> float:
        """Misses as a percentage of the ticks."""
        return 100.0 * self.misses / max(1, self.ticks)


def _config(listen: str | None, connect: str | None):
    import zenoh

    from sas_base import node

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(node.SHARED_MEMORY))
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return conf


def _setup(cpus: str | None, priority: int) -> None:
    from sas_base import node

    chosen = node.parse_cpus(cpus)
    if chosen:
        os.sched_setaffinity(0, chosen)
    node.realtime_priority(priority)  # before the session: Zenoh's threads inherit it


def _robot(args: argparse.Namespace) -> int:
    """The clock master: a payload per tick, a miss when its reply is late; prints JSON."""
    import zenoh

    from sas_base.stats import percentiles_us

    _setup(args.cpus, args.rt_priority)
    session = zenoh.open(_config(args.endpoint, None))
    qos = dict(
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.DROP,
    )
    pub = session.declare_publisher(KEY_STATE, **qos)
    arrived = threading.Event()
    answered = [-1]
    received_ns = [0]

    def on_reply(sample: zenoh.Sample) -> None:
        (tick,) = _TICK.unpack_from(sample.payload.to_bytes())
        answered[0] = tick
        received_ns[0] = time.perf_counter_ns()
        arrived.set()

    sub = session.declare_subscriber(KEY_REPLY, on_reply)
    # under SCHED_FIFO this thread must block, never poll: Zenoh's own threads share its CPU
    joined = threading.Event()
    watch = session.liveliness().declare_subscriber(
        "floor/alive/reply", lambda sample: joined.set(), history=True
    )
    print("listening", flush=True)  # the parent starts the reply side now
    if not joined.wait(30.0):
        print(json.dumps({"error": "no reply process within 30 s"}), flush=True)
        return 4
    watch.undeclare()
    dt_ns = int(round(1e9 / args.rate))
    ticks = int(round(args.seconds * args.rate))
    body = bytearray(PAYLOAD)
    latencies: list[int] = []
    misses = 0
    for _ in range(50):  # warm the link up: not counted
        arrived.clear()
        pub.put(bytes(body))
        arrived.wait(0.01)
    start = time.perf_counter_ns()
    for tick in range(ticks):
        end = start + (tick + 1) * dt_ns
        _TICK.pack_into(body, 0, tick)
        arrived.clear()
        sent = time.perf_counter_ns()
        pub.put(bytes(body))
        while True:
            left = (end - time.perf_counter_ns()) / 1e9
            if left <= 0 or not arrived.wait(left):
                misses += 1
                break
            if answered[0] == tick:
                if received_ns[0] > end:  # woken after its tick (the wait's own slack): late
                    misses += 1
                else:
                    latencies.append(received_ns[0] - sent)
                break
            arrived.clear()  # a late reply of an earlier tick
        delay = (end - time.perf_counter_ns()) / 1e9
        if delay > 0:
            time.sleep(delay)
    sub.undeclare()
    session.close()
    out = {"ticks": ticks, "misses": misses, "latency_us": percentiles_us(latencies)}
    print(json.dumps(out), flush=True)
    return 0


def _reply(args: argparse.Namespace) -> int:
    """Answers every payload at once with one of the same size, until stdin closes."""
    import zenoh

    _setup(args.cpus, args.rt_priority)
    session = zenoh.open(_config(None, args.endpoint))
    pub = session.declare_publisher(
        KEY_REPLY,
        express=True,
        priority=zenoh.Priority.REAL_TIME,
        congestion_control=zenoh.CongestionControl.DROP,
    )
    body = bytearray(PAYLOAD)

    def on_state(sample: zenoh.Sample) -> None:
        body[0:8] = sample.payload.to_bytes()[0:8]
        pub.put(bytes(body))

    sub = session.declare_subscriber(KEY_STATE, on_state)
    token = session.liveliness().declare_token("floor/alive/reply")
    sys.stdin.read()  # the parent closes it when the robot side is done
    token.undeclare()
    sub.undeclare()
    session.close()
    return 0


def measure_floor(
    seconds: float,
    rate: float,
    robot_cpus: set[int] | None,
    reply_cpus: set[int] | None,
    robot_priority: int,
    reply_priority: int,
    port: int,
) -> FloorResult:
    """Run the two processes (loopback ``port``) and return what the robot side measured.

    Raises:
        RuntimeError: A side failed (its last output line says why).
    """
    endpoint = f"tcp/127.0.0.1:{port}"

    def cpus(chosen: set[int] | None) -> list[str]:
        return ["--cpus", ",".join(str(c) for c in sorted(chosen))] if chosen else []

    common = ["--endpoint", endpoint, "--rate", repr(rate)]
    here = [sys.executable, "-m", "sas_stack.run.floor"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    robot = subprocess.Popen(
        [*here, "robot", *common, "--seconds", repr(seconds), *cpus(robot_cpus)]
        + ["--rt-priority", str(robot_priority)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    first = robot.stdout.readline()  # "listening": its listener is up
    if first.strip() != "listening":
        robot.kill()
        _, err = robot.communicate()
        why = (err.strip().splitlines() or [first.strip() or "no output"])[-1]
        raise RuntimeError(f"floor: the robot side did not start: {why}")
    reply = subprocess.Popen(
        [*here, "reply", *common, *cpus(reply_cpus), "--rt-priority", str(reply_priority)],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        out, err = robot.communicate(timeout=seconds + 120)
    finally:
        reply.stdin.close()
        try:
            reply.wait(timeout=10)
        except subprocess.TimeoutExpired:
            reply.kill()
    lines = [line for line in out.splitlines() if line.startswith("{")]
    answer: dict[str, Any] = json.loads(lines[-1]) if lines else {}
    if robot.returncode != 0 or "error" in answer or not answer:
        why = answer.get("error") or (err.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"floor: the robot side failed: {why}")
    return FloorResult(answer["ticks"], answer["misses"], answer["latency_us"])


def main(argv: list[str] | None = None) -> int:
    """``python -m sas_stack.run.floor robot|reply``: one side of the ping-pong."""
    p = argparse.ArgumentParser(prog="sas_stack.run.floor", description=__doc__.splitlines()[0])
    p.add_argument("role", choices=["robot", "reply"])
    p.add_argument("--endpoint", required=True, help="the robot side listens, the reply dials")
    p.add_argument("--rate", type=float, default=500.0, help="[Hz]")
    p.add_argument("--seconds", type=float, default=10.0, help="robot: how long [s]")
    p.add_argument("--cpus", default=None, help="CPUs to run on (e.g. 1 or 0,1)")
    p.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority (0: none)")
    args = p.parse_args(argv)
    return _robot(args) if args.role == "robot" else _reply(args)


if __name__ == "__main__":
    sys.exit(main())
