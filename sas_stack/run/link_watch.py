"""The router's watch on every link: the run's nodes, watchers, and sessions that are not.

Zenoh itself refuses a session without valid credentials, and its access control binds each
writing identity to the run's Zenoh ids (:func:`sas_stack.run.access.router_acl`). This watch
names what got through anyway: a session with an id none of the run's configs gives (an
alarm), the observer's watchers (counted), and a node's own id from another process than the
one the launcher started (an impostor: the run stops).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import zenoh

from sas_base import node, wire
from sas_stack.run import sessions
from sas_stack.run.access import ZID_BOUND_ROLES as ZID_BOUND
from sas_stack.run.access import Access, is_watcher
from sas_stack.run.options import StackOptions
from sas_stack.run.scheduling import child_scheduling

log = logging.getLogger("sas_stack.run.launcher")


class LinkWatch:
    """The router's transport and link listeners, and what they saw.

    Args:
        session: The router's session.
        opts: The run's options.
        access: The run's identities.
        keys: The run's keys.
        alarm: The launcher's alarm publisher.
        processes: The processes the launcher started, by node name (called when needed).

    Attributes:
        foreign: Zenoh id → how often a session that is none of the run's joined.
        watchers: Ids of read-only watchers (``access.watcher_zid``).
        links_opened: Per node, its links to the router so far.
        impostor: A control-path identity seen in another process (None: none).
        stopping: The nodes are being stopped: their links close as they exit.
    """

    def __init__(
        self,
        session: zenoh.Session,
        opts: StackOptions,
        access: Access,
        keys: wire.Keys,
        alarm: node.AlarmPublisher,
        processes: Callable[[], dict],
    ) -> None:
        self.opts, self.access, self.keys, self.alarm = opts, access, keys, alarm
        self.processes = processes
        self.foreign: dict[str, int] = {}
        self.watchers: set[str] = set()
        self.links_opened: dict[str, int] = {}
        self.stopping = False
        self.impostor: str | None = None
        # whose process is behind each link of a node's own id (a verbatim stolen config)
        self._local = sessions.local_addresses()
        self._transports = session.info.declare_transport_events_listener(
            self._on_transport, history=True
        )
        self._links = session.info.declare_link_events_listener(self._on_link, history=True)

    def planner_diagnosis(self) -> str:
        """What the router saw of the planner's identity: for a planner that never came alive.

        Zenoh refuses a bad handshake before any session exists, so a refusal shows here as
        no session at all; the planner's own error says "Unable to connect".
        """
        if self.links_opened.get("planner"):
            return (
                f"a session with the planner's config (zid {self.access.zids['planner']})"
                f" connected but declared no {self.keys.alive('planner')} token: another"
                " --prefix, or its token was dropped by the access control"
            )
        if self.links_opened.get("observer"):
            return (
                "a session with the observer's config connected: it may only watch (its"
                " token and references are dropped); a planner needs planner.json5"
            )
        if self.foreign:
            return (
                f"{len(self.foreign)} session(s) with an id none of this run's configs gives"
                " connected (a copy of planner.json5 without its id?): the access control"
                " gives them nothing"
            )
        return (
            "no session with the planner's config reached the router: none was started, or"
            " Zenoh refused its handshake (stale or wrong credentials, no -c, another CA, its"
            ' id already connected), which the planner sees as "Unable to connect"'
        )

    def _on_transport(self, event: zenoh.TransportEvent) -> None:
        """A session that authenticated to the router but is none of the run's: an alarm.

        A node's own link closing before the launcher stops the nodes, or opening a second
        time, is logged: what was in flight on it is lost. Zenoh itself refuses a session
        without valid credentials (never seen here) and its access control binds each writing
        identity to the run's Zenoh ids (:func:`sas_stack.run.access.router_acl`): a second session
        with a node's credentials gets nothing, not even a subscription.
        """
        zid = str(event.transport.zid)
        names = [name for name, known in self.access.zids.items() if known == zid]
        if event.kind != zenoh.SampleKind.PUT:
            if names and not self.stopping:  # what was in flight on the link is lost
                log.warning("router: the link of %s closed (zid %s)", names[0], zid)
            return
        if names:
            self.links_opened[names[0]] = self.links_opened.get(names[0], 0) + 1
            if self.links_opened[names[0]] > 1:
                log.warning("router: the link of %s opened again (zid %s)", names[0], zid)
            return
        if is_watcher(zid, self.access.zids.get("observer")):
            self.watchers.add(zid)  # sas-stack echo, topics, sas: the observer's, read-only
            log.info("router: a watcher joined (zid %s)", zid)
            return
        self.foreign[zid] = self.foreign.get(zid, 0) + 1
        self.alarm(
            "foreign_session",
            f"a session that is not one of this run's nodes joined the router (zid {zid}):"
            " the access control lets it do nothing but, with the observer's credentials, watch",
            zid=zid,
        )

    def _local_roles(self) -> set[str]:
        """The roles whose node this launcher starts."""
        opts = self.opts
        roles = {"sas_service"} | ({"robot_sim"} if opts.start_sim else set())
        roles |= {"planner"} if opts.planner != "none" else set()
        return roles | ({"monitor"} if opts.monitor else set())

    def _on_link(self, event: zenoh.LinkEvent) -> None:
        """A link of one of the run's node ids: checked (off Zenoh's thread) for its process."""
        if event.kind != zenoh.SampleKind.PUT or self.stopping:
            return
        zid = str(event.link.zid)
        roles = [n for n, known in self.access.zids.items() if known == zid and n in ZID_BOUND]
        if roles:
            peer = str(event.link.dst)
            threading.Thread(
                target=self._judge_link, args=(roles[0], zid, peer), daemon=True
            ).start()

    def _judge_link(self, role: str, zid: str, peer: str) -> None:
        # off the control path: this thread must not inherit the router's real-time class
        # (a scan of the host's sockets takes tens of milliseconds)
        child_scheduling(0)  # the normal class, as a node gets
        local = self._local_roles()
        expected = local | {"robot_sim", "planner"}  # started here or by you, elsewhere
        started = {name: p.pid for name, p in self.processes().items() if name in local}
        judged = sessions.judge_link(role, peer, started, expected, self._local, to_start=local)
        if judged.verdict is not sessions.Verdict.IMPOSTOR:
            log.debug("router: link of %s from %s: %s", role, peer, judged.message)
            return
        self.foreign[zid] = self.foreign.get(zid, 0) + 1
        self.alarm("foreign_session", f"{judged.message} (zid {zid})", zid=zid, role=role)
        if role in ("robot_sim", "sas_service", "planner"):  # it has that identity's rights
            self.impostor = judged.message

    def declared(self) -> list:
        """What to undeclare at the end."""
        return [self._transports, self._links]
