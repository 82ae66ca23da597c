"""Commands planned before the robot left the plan: told apart, and waited for in lockstep.

After a missed deadline the robot runs an extrapolation, not the client's command: the next
STATE shows what it executed (docs/wire.md, "Queued commands after a miss"). A command
queued before the client could know that was planned without it: the controller runs it only
if it passes the checks against what was executed. :class:`Departures` remembers the last
departure and tells such commands by the tick of the newest STATE their client knew (COMMAND
flag ``seen``), else by when they were received.
"""

from __future__ import annotations

import time

from sas_base import wire

FRESH_WAIT = 0.5  # [s] lockstep: how long a replacement of a stale queued command may take


def seen_before(seen: int, tick: int) -> bool:
    """Whether a COMMAND's ``seen`` (a STATE tick modulo 2^16) is older than ``tick``."""
    behind = (tick - seen) & 0xFFFF
    return 0 < behind < 0x8000


class Departures:
    """The robot's last departure from the plan, and the commands planned before it."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """A new motion: no departure yet."""
        # off the plan: this tick ran an extrapolation; the next STATE shows it, and commands
        # planned before that STATE are made without knowing it (checked before they run)
        self.deviated = False
        self.reveal_ns = 0  # [ns] when that STATE went out (perf_counter_ns)
        self.reveal_tick = -1  # ... and its tick (-1: none yet)
        self.ran_stale = -1  # the tick that ran a command planned before a departure, if last
        self._fresh_wait_tick, self._fresh_wait_until = -1, 0.0  # lockstep: see await_fresh

    def revealed(self, published_ns: int, tick: int) -> None:
        """The STATE of ``tick``, published at ``published_ns``, shows the departure."""
        self.reveal_ns, self.reveal_tick = published_ns, tick

    def planned_before(self, command: wire.CommandValues, received_ns: int, tick: int) -> bool:
        """Whether ``command`` (for ``tick``) was planned before the last departure.

        A departure: an extrapolated tick (shown by the next STATE); and, for the command
        right after a tick that ran such a stale command, that tick. Told by the tick of the
        newest STATE its client knew (COMMAND flag ``seen``), else by when it was received.
        """
        if self.reveal_tick < 0:
            return False
        seen = command.seen
        if seen is None:
            return received_ns < self.reveal_ns
        ran_stale = self.ran_stale == tick - 1
        return seen_before(seen, self.reveal_tick) or (ran_stale and seen_before(seen, tick - 1))

    def await_fresh(self, payload: bytes, received_ns: int, tick: int) -> bool:
        """Lockstep: whether to wait on for a replacement of this tick's queued command.

        After a departure from the plan, a command planned before it is replaced by a
        client that rejoins (docs/wire.md): with no deadline, the robot gives it up to
        :data:`FRESH_WAIT` to come, from the first time it looks, then runs the queued one
        under the rule for such commands. Only while the robot runs (the caller's test).
        """
        if self.reveal_tick < 0:
            return False
        decoded = wire.decode_command_values(payload)
        if isinstance(decoded, wire.Rejection) or not self.planned_before(
            decoded, received_ns, tick
        ):
            return False
        now = time.monotonic()
        if self._fresh_wait_tick != tick:
            self._fresh_wait_tick, self._fresh_wait_until = tick, now + FRESH_WAIT
        return now < self._fresh_wait_until
