"""The robot's command link: commands queued by tick as they arrive, taken at their tick.

Commands wait in a FIFO channel that the control loop drains: no Python runs in Zenoh's
thread, so a burst (the lead link sends up to ``lead`` at once) can never hold the GIL against
the loop (both run under the same SCHED_FIFO priority). Each is peeked at (tick, epoch) when
drained and decoded only at its tick.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import zenoh

from sas_base import wire

if TYPE_CHECKING:
    from robot_sim.shell.robot import RobotSimNode

COMMAND_CHANNEL = 1 << 14  # commands held before the loop drains them (a lead is <= 1000)
COMMANDS_PER_DRAIN = 32  # commands taken from the channel at a time while waiting
COMMAND_POLL_MIN = 20e-6  # [s] first pause while waiting for a command, doubled up to
COMMAND_POLL_MAX = 200e-6  # [s] (the sync link's latency grows by at most this)


class CommandLink:
    """The command subscriber and the queue by tick of one robot node.

    Args:
        robot: The node whose ticks the commands are for.
        session: Its Zenoh session.
        keys: The run's keys.

    Attributes:
        queued: tick → (latency [ns], payload, received [ns]) of the commands waiting.
        lock: Guards ``queued`` and the counters (the node's condition).
        received, stale, early, rejected: This motion's counts of commands.
    """

    def __init__(self, robot: RobotSimNode, session: zenoh.Session, keys: wire.Keys) -> None:
        self.robot = robot
        self.lock = threading.Condition()
        self.queued: dict[int, tuple[int, bytes, int]] = {}  # latency, payload, received
        self.received = 0
        self.stale = 0  # well-formed commands of another epoch: rejected, never executed
        self.early = 0  # commands for ticks beyond the queue: rejected
        self.rejected = 0
        self.sub = session.declare_subscriber(
            keys.command, zenoh.handlers.FifoChannel(COMMAND_CHANNEL)
        )

    def on_command(self, sample: zenoh.Sample) -> None:
        """Queue a command by tick: its header peeked at now, its values decoded at its tick.

        In the lead link commands arrive in bursts (25 at once at the default lead): decoding
        a whole burst inside one tick made the emulator's own loop late.
        """
        received_ns = time.perf_counter_ns()
        payload = sample.payload.to_bytes()
        head = wire.peek_command(payload)
        if isinstance(head, wire.Rejection):
            self.reject(head.reason)
            return
        tick, epoch = head
        with self.lock:
            early = False
            if epoch != self.robot.epoch or self.robot.epoch == 0:
                self.stale += 1
                stale = True
            elif tick > self.robot.tick + self.robot.queue:
                stale, early = False, True
                self.early += 1
            else:
                stale = False
                self.received += 1
                # latency: from the latest state published (the one that released this command)
                latency = received_ns - self.robot.states.published_ns
                # the latest one received for a tick replaces a queued one (a client's rejoin)
                self.queued[tick] = (latency, payload, received_ns)
                self.lock.notify_all()
        if early:
            self.robot.alarm(
                "early_command",
                f"command for tick {tick} while at tick {self.robot.tick}: beyond the queue of"
                f" {self.robot.queue} ticks, rejected",
            )
        if stale:
            self.robot.alarm(
                "stale_command",
                f"command for tick {tick} of epoch {epoch}, not of the current epoch"
                f" {self.robot.epoch}: rejected",
            )

    def reject(self, reason: str) -> None:
        """Count a malformed command and raise its alarm."""
        self.rejected += 1
        self.robot.alarm("rejected_payload", reason)

    def drain(self, limit: int | None = None) -> int:
        """Take the commands waiting in the channel, up to ``limit``; how many it took.

        Each is checked and queued by tick.
        """
        count = 0
        while (limit is None or count < limit) and (sample := self.sub.try_recv()) is not None:
            self.on_command(sample)
            count += 1
        return count

    def wait(self, deadline_ns: int | None) -> tuple[wire.CommandValues, int, bytes, int] | None:
        """The command of this tick, or None.

        Polled from the channel until ``deadline_ns`` (realtime), or until the lockstep
        timeout, a halt request or a signal (lockstep).
        """
        tick = self.robot.tick
        stop = self.robot._stop_flag
        until = time.monotonic() + self.robot.lockstep_timeout
        pause = COMMAND_POLL_MIN
        while True:
            # a few at a time: the lead link's first burst (the whole lead) is taken over the
            # next ticks once this tick's command is in, not all inside this tick
            drained = self.drain(COMMANDS_PER_DRAIN)
            with self.lock:
                entry = self.queued.get(tick)
            if entry is not None and (deadline_ns is not None or not self.robot.await_fresh(entry)):
                break
            if drained == COMMANDS_PER_DRAIN and (
                deadline_ns is None or time.perf_counter_ns() < deadline_ns
            ):
                continue  # more are waiting: this tick's may be among them
            if deadline_ns is None:  # lockstep: wait, but never past a halt request or a signal
                self.robot.states.bundle.poll()  # a robot kept waiting shows its tick within 50 ms
                halted = self.robot.halt_request is not None or (stop is not None and stop.is_set())
                if halted or time.monotonic() >= until:
                    break
                time.sleep(pause)
            else:
                remaining = (deadline_ns - time.perf_counter_ns()) / 1e9
                if remaining <= 0:
                    break
                time.sleep(min(pause, remaining))
            pause = min(2 * pause, COMMAND_POLL_MAX)
        with self.lock:
            queued = self.queued.pop(tick, None)
            if queued is None:  # a miss: a command of a tick already past may linger
                for old in [k for k in self.queued if k < tick]:
                    del self.queued[old]
        if queued is None:
            return None
        latency, payload, received_ns = queued
        decoded = wire.decode_command_values(payload)  # checked now that its tick came
        if isinstance(decoded, wire.Rejection):
            self.reject(decoded.reason)
            return None  # a miss, as a command that never came
        return decoded, latency, payload, received_ns
