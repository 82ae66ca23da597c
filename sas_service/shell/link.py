"""What a link mode is to the SAS service: the interface its compute loop calls.

:class:`~sas_service.shell.lead_link.LeadLink` and
:class:`~sas_service.shell.sync_link.SyncLink` implement it; a new link mode is one more class
with these methods, chosen in :class:`~sas_service.shell.service.SasServiceNode` (and its
contract in docs/wire.md, "Link modes"). All are called from the compute thread, except
:meth:`Link.on_state`, called under the service's lock.
"""

from __future__ import annotations

from typing import Protocol

from sas_base import wire
from sas_service.core.hybrid import HybridRunner, Planned


class Link(Protocol):
    """A link mode: when the commands go out, and how the robot's states pace the loop."""

    name: str  # "lead" or "sync": sas/info's and sas/report's "link"
    COMMAND_OPTIONS: dict  # the command publisher's express, priority, congestion control

    def ahead(self) -> int:
        """How many ticks before the robot asks a command may be computed."""

    def reset(self) -> None:
        """A new motion (under the service's lock): nothing of the last one is this one's."""

    def robot_policy(self, policy: dict) -> None:
        """The robot's deadline policy (``robot/info``), once known."""

    def poll(self, next_tick: int | None) -> None:
        """At the top of the compute loop: take the robot's states."""

    def wait_for_room(self, next_tick: int) -> bool:
        """Whether the next command may not be computed yet (the loop goes round again)."""

    def idle(self) -> None:
        """Nothing to compute: wait a little, following the robot."""

    def window_ends(self) -> None:
        """The planner's window ends here (the next reference is not there yet)."""

    def released(self) -> None:
        """A command held in the hybrid's plan was released."""

    def await_reference(self, runner: HybridRunner) -> None:
        """Waiting for a reference: follow the robot meanwhile, then return to look again."""

    def after_cycle(self) -> None:
        """After each cycle of the plan."""

    def on_state(self, state: wire.RobotState) -> bytes | None:
        """A robot state of this motion (under the lock): the payload to answer it with."""

    def answer(self, tick: int, payload: bytes) -> None:
        """Send ``payload`` (from :meth:`on_state`) as the answer to the state of ``tick``."""

    def last_answered(self) -> bool:
        """Whether the motion's commands are all out (a collection may hold the GIL now)."""

    def rejoin_report(self) -> dict:
        """The rejoin's part of ``sas/report``."""

    def send(self, planned: Planned, telemetry: bytes) -> None:
        """One released command of the plan and its telemetry: send, queue or keep it."""

    def declared(self) -> list:
        """What to undeclare at the end."""

    def stop(self) -> None:
        """Before the end: stop this link's threads, if any."""
