"""The robot's state link: one STATE a tick, its bundled copy, its record and its lateness.

Real time, a state never waits for a congested link (dropped instead); lockstep has no
deadline and runs as fast as it can: every state reaches every subscriber. The observers
(monitor, launcher) get the states bundled, at bulk priority.
"""

from __future__ import annotations

import time

import zenoh

from sas_base import node, wire

OVERRUN_FRACTION = 0.25  # a state published later than this fraction of dt is an overrun
MAX_LATENESS_KEPT = 10_000_000  # per-tick lateness samples kept for the report


class StateLink:
    """The state publishers of one robot node and what they sent this motion.

    Args:
        session: The node's Zenoh session.
        keys: The run's keys.
        timing: ``lockstep`` or ``realtime``.
        dt: The tick [s].

    Attributes:
        published: One STATE per tick of the motion, as published (the first of each tick).
        published_ns: When the latest one went out [ns] (``perf_counter_ns``).
        lateness_ns: Per running tick: published - its scheduled time [ns].
        overruns: Running ticks whose state went out late on the emulator's schedule.
    """

    def __init__(self, session: zenoh.Session, keys: wire.Keys, timing: str, dt: float) -> None:
        self.dt = dt
        congestion = (
            zenoh.CongestionControl.DROP if timing == "realtime" else zenoh.CongestionControl.BLOCK
        )
        control = dict(
            express=True, priority=zenoh.Priority.REAL_TIME, congestion_control=congestion
        )
        self.pub = session.declare_publisher(keys.state, **control)
        self.bundle = node.BundlePublisher(session, keys.state_bundle)
        self.published: list[bytes] = []
        self.published_ns = 0
        self.lateness_ns: list[int] = []
        self.overruns = 0

    def restart(self) -> None:
        """A new motion: nothing published yet."""
        self.published = []
        self.lateness_ns.clear()
        self.overruns = 0

    def put(self, payload: bytes) -> int:
        """Publish one STATE now and add it to the bundle; when it went out [ns]."""
        self.published_ns = time.perf_counter_ns()
        self.pub.put(payload)
        self.bundle.add(payload)
        return self.published_ns

    def keep(self, payload: bytes, tick: int) -> None:
        """Record ``payload`` as the state of ``tick`` if it is the first of that tick."""
        if len(self.published) <= tick:
            self.published.append(payload)  # the first state of each tick

    def measure(self, scheduled_ns: int, link_end_ns: int) -> None:
        """How late the latest state went out on the emulator's own schedule.

        From its schedule, or from the end of the last wait for a command if that ended later
        (the sync link waits up to a whole period for the reply, and the servo step follows
        it: that delay is the link's, not the emulator's).
        """
        late = self.published_ns - max(scheduled_ns, link_end_ns)
        if len(self.lateness_ns) < MAX_LATENESS_KEPT:
            self.lateness_ns.append(max(0, late))
        if late > OVERRUN_FRACTION * self.dt * 1e9:
            self.overruns += 1

    def declared(self) -> list:
        """What to undeclare at the end."""
        return [self.pub, self.bundle]
