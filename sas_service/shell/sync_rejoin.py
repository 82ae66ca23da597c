"""The sync link's rejoin after a missed deadline: commands re-based on what the robot executed.

Each STATE's q_command is what the robot executed at the tick before. One that is not what
the link sent for that tick is the controller's extrapolation of a missed deadline: the
commands from then on are re-based on the executed positions
(:func:`sas_base.rejoin.rejoin_step`, backward differences inside the bounds) until they
rejoin the SAS's own trajectory.
"""

from __future__ import annotations

import logging
import struct
import threading
from collections.abc import Callable

from sas_base import wire
from sas_base.rejoin import rejoin_step

log = logging.getLogger("sas_service")
SYNC_AHEAD = 25  # ticks computed ahead of the robot's states (the sync link's pipeline)
REBASED_REPORTED = 100_000  # re-based ticks listed in the report (the count is exact)
COMMAND_Q_OFFSET = wire.HEADER.size + 12  # [bytes] q of a COMMAND: after flags and epoch
COMMAND_Q = struct.Struct("<6d")
REJOIN_TOLERANCE = 1e-9  # [rad] a q_command farther than this from the one sent: extrapolated


class SyncRejoin:
    """What the robot executed and what was sent, per tick, for one motion; the re-basing.

    Args:
        lock: The service's lock (the reply path and the compute thread share this).
        alarm: ``alarm(kind, message, tick)`` of the service.
        epoch: The motion's run epoch (called when a command is encoded).
        bounds: ((q̇⁻, q̇⁺), (q̈⁻, q̈⁺)) as lists of floats.
        dt: The tick [s].

    Attributes:
        own_q: tick → q as computed (before any re-basing), from the oldest the rejoin may
            need on.
        rejoins, rejoin_ticks, rejoin_infeasible, rebased_ticks: The report's counts.
    """

    def __init__(
        self,
        lock: threading.Condition,
        alarm: Callable[[str, str, int], None],
        epoch: Callable[[], int],
        bounds: tuple,
        dt: float,
    ) -> None:
        self._lock, self._alarm, self._epoch, self._dt = lock, alarm, epoch, dt
        self._rate_bounds, self._acceleration_bounds = bounds
        self._executed: list[tuple[int, list[float]]] = []  # (tick, q) executed, last two
        self._sent_q: dict[int, tuple[float, ...]] = {}  # tick → q sent (the last few)
        self.own_q: dict[int, tuple[float, ...]] = {}
        self._rejoining = False
        self.rejoins = 0  # episodes: the robot executed an extrapolation, the SAS rejoined
        self.rejoin_ticks = 0  # commands re-based on the executed positions
        self.rejoin_infeasible = 0  # re-based commands that could not keep a rate bound
        self.rebased_ticks: list[int] = []  # the ticks of those commands (for the launcher)

    def note_executed(self, tick: int, q_command) -> None:
        """Under the lock: the STATE of ``tick`` says what ran at ``tick`` - 1.

        A q_command that is not what this node sent for that tick (or nothing was sent in
        time) is the controller's extrapolation of a missed deadline: the commands from now
        on are re-based on the executed positions until they rejoin the SAS's own
        (:meth:`rebased`).
        """
        if self._executed and self._executed[-1][0] == tick - 1:
            return  # the same state again
        executed = q_command.tolist()  # floats: the reply path has no time for small arrays
        self._executed = [*self._executed[-1:], (tick - 1, executed)]  # replaced, not mutated
        sent = self._sent_q.get(tick - 1)
        if sent is None or any(
            abs(a - b) > REJOIN_TOLERANCE for a, b in zip(sent, executed, strict=True)
        ):
            if not self._rejoining and tick > 1:
                self.rejoins += 1
                log.info("tick %d: the robot executed an extrapolation: rejoining", tick - 1)
            self._rejoining = tick > 1

    def rebased(self, tick: int, payload: bytes) -> bytes:
        """The command of ``tick``, re-based on what the robot executed if needed.

        After a missed deadline the robot executed its extrapolation, not the SAS's command:
        :func:`sas_base.rejoin.rejoin_step` brings the commands back onto the SAS's trajectory
        with backward differences inside the bounds, against the executed positions.
        """
        lock = self._lock
        with lock:
            history = self._executed if self._rejoining else None
            if history is None:  # the usual reply: sent as computed
                self._remember_sent(tick, payload)
                return payload
        if len(history) == 2 and [t for t, _ in history] == [tick - 2, tick - 1]:
            decoded = wire.decode_command_values(payload)
            if not isinstance(decoded, wire.Rejection):
                payload = self._rejoin(tick, decoded, history[-1][1], history[-2][1])
        with lock:
            self._remember_sent(tick, payload)
        return payload

    def _remember_sent(self, tick: int, payload: bytes) -> None:
        """Under the lock: the q of the command sent for ``tick``, read off its bytes."""
        self._sent_q[tick] = COMMAND_Q.unpack_from(payload, COMMAND_Q_OFFSET)
        if len(self._sent_q) > 8:  # the last few are enough (ticks may be skipped)
            for old in sorted(self._sent_q)[:-4]:
                del self._sent_q[old]
        if len(self.own_q) > 2 * SYNC_AHEAD + 8:  # computed ahead: keep the last two sent on
            self.own_q = {t: q for t, q in self.own_q.items() if t >= tick - 2}

    def _own(self, tick: int, decoded: wire.CommandValues, back: int) -> tuple[float, ...]:
        """The SAS's own q [rad] of ``tick`` - ``back``, as computed (before any re-basing).

        From the backward differences of ``decoded`` (the command of ``tick``) if not kept.
        """
        own = self.own_q.get(tick - back)
        if own is not None:
            return own
        dt = self._dt
        q1 = [q - v * dt for q, v in zip(decoded.q, decoded.qd, strict=True)]
        if back == 1:
            return tuple(q1)
        return tuple(
            q - (v - a * dt) * dt for q, v, a in zip(q1, decoded.qd, decoded.qdd, strict=True)
        )

    def _rejoin(
        self, tick: int, decoded: wire.CommandValues, q_prev: list[float], q_prev2: list[float]
    ) -> bytes:
        """One re-based command (see :meth:`rebased`)."""
        out = rejoin_step(
            q_prev,
            q_prev2,
            decoded.q,
            self._own(tick, decoded, 1),
            self._own(tick, decoded, 2),
            self._rate_bounds,
            self._acceleration_bounds,
            self._dt,
        )
        self.rejoin_ticks += 1
        if len(self.rebased_ticks) < REBASED_REPORTED:
            self.rebased_ticks.append(tick)
        if not out.feasible:
            self.rejoin_infeasible += 1
            self._alarm(
                "rejoin_infeasible",
                f"tick {tick}: after a missed deadline no command keeps the velocity bounds",
                tick,
            )
        if out.joined:
            with self._lock:
                self._rejoining = False
            log.info("tick %d: rejoined the SAS's trajectory", tick)
        return wire.encode_command_values(
            tick, decoded.t, self._epoch(), out.q, out.qd, out.qdd, decoded.last, decoded.alarm
        )

    def report(self) -> dict:
        """The rejoin's part of ``sas/report``."""
        return {
            "episodes": self.rejoins,
            "ticks": self.rejoin_ticks,
            "infeasible": self.rejoin_infeasible,
            "rebased_ticks": list(self.rebased_ticks),  # capped where it grows
            "rounds": 0,  # the lead link's replacement plans: none here
        }
