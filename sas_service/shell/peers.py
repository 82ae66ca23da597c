"""The SAS service's peers: the planner's liveliness, the robot's timing and deadline policy.

Once the planner's token has gone (confirmed), a reference still missing will not come, and
the motion stops at once rather than after the reference timeout. The robot's timing (for
the window rule's due waits) is asked once, off the cycle's thread: a motion never waits for
it, and until it is known the robot counts as lockstep.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from sas_base import wire

log = logging.getLogger("sas_service")
PLANNER_CONFIRM = 0.5  # [s] to confirm that the planner's token has gone


class Peers:
    """What the SAS service knows of the planner and the robot.

    Args:
        session: The service's Zenoh session.
        keys: The run's keys.
        on_policy: Called with the robot's deadline policy (``robot/info``), once known.
        on_timing: Called with the robot's timing (``lockstep``, ``realtime``), once known.

    Attributes:
        planner_gone: The planner's liveliness token went away (confirmed).
        timing: The robot's timing (None: not known yet).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: wire.Keys,
        on_policy: Callable[[dict], None],
        on_timing: Callable[[str], None],
    ) -> None:
        self.session, self.keys = session, keys
        self._on_policy, self._on_timing = on_policy, on_timing
        self.planner_gone = False
        self.timing: str | None = None
        self.planner_sub = session.liveliness().declare_subscriber(
            keys.alive("planner"), self._on_planner, history=True
        )
        threading.Thread(target=self._learn_timing, name="robot-timing", daemon=True).start()

    def _learn_timing(self) -> None:
        """Ask for the robot's timing until it answers (at most 30 s)."""
        for _ in range(60):
            timing = self._robot_timing()
            if timing is not None:
                self.timing = timing
                self._on_timing(timing)
                log.info("the robot's timing: %s", timing)
                return
            time.sleep(0.5)

    def _robot_timing(self) -> str | None:
        """The robot's ``timing`` (lockstep or realtime), from its ``robot/info``; None: unknown."""
        try:
            for reply in self.session.get(self.keys.robot_info, timeout=1.0):
                if reply.ok is not None:
                    info = wire.decode_json(reply.ok.payload.to_bytes())
                    if not isinstance(info, wire.Rejection):
                        timing = info.get("timing")
                        policy = info.get("deadline_policy")
                        if isinstance(policy, dict):
                            self._on_policy(policy)
                        return timing if timing in ("lockstep", "realtime") else None
        except zenoh.ZError as exc:
            log.warning("could not ask %s for the robot's timing: %s", self.keys.robot_info, exc)
        return None

    def _on_planner(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.planner_gone = False
            return
        try:  # a DELETE of a token still alive has been seen under load: ask before believing
            replies = self.session.liveliness().get(
                self.keys.alive("planner"), timeout=PLANNER_CONFIRM
            )
            alive = any(reply.ok is not None for reply in replies)
        except zenoh.ZError:
            alive = False
        if not alive:
            self.planner_gone = True
            log.info("the planner's liveliness token went away")
