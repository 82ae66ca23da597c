"""Whose session is it: the process behind a link to the router, for stolen-config detection.

Zenoh's access control binds each writing identity to the Zenoh id its config gives it
(:func:`sas_stack.run.access.router_acl`), and Zenoh refuses a second session with an id that is
already connected. So a verbatim copy of a node's config only gets in when the node is not
connected: before it starts, after it died, or for a node this run does not start. The
launcher knows each node's process; a link of a node's id whose peer socket is owned by
another process on this host is an impostor (:func:`judge_link`).

Everything here is pure but :func:`socket_owner` and :func:`local_addresses` (psutil).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from enum import Enum

import psutil


def parse_locator(locator: str) -> tuple[str, int] | None:
    """``tcp/127.0.0.1:7447`` → ``("127.0.0.1", 7447)``; None for a locator without a port."""
    _, _, address = locator.partition("/")
    address = address.split("#", 1)[0].split("?", 1)[0]
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def local_addresses() -> set[str]:
    """The IP addresses of this host's interfaces (loopback included)."""
    out = {"127.0.0.1", "::1", "localhost"}
    for addresses in psutil.net_if_addrs().values():
        for address in addresses:
            out.add(address.address.split("%", 1)[0])
    return out


def socket_owner(host: str, port: int) -> int | None:
    """The pid of this host's process whose TCP socket is bound to ``host:port``, or None."""
    try:
        connections = psutil.net_connections(kind="tcp")
    except (psutil.AccessDenied, OSError):
        return None
    for connection in connections:
        local = connection.laddr
        if local and local.port == port and _same_host(local.ip, host) and connection.pid:
            return connection.pid
    return None


def owns_socket(pid: int, host: str, port: int) -> bool:
    """Whether process ``pid`` (or a child of it) has a TCP socket bound to ``host:port``.

    Looks at that process tree only: cheap, unlike :func:`socket_owner`, which scans every
    process of the host (tens of milliseconds) and is asked only when this says no.
    """
    try:
        root = psutil.Process(pid)
        tree = [root, *root.children(recursive=True)]
    except psutil.Error:
        return False
    for process in tree:
        try:
            connections = process.net_connections(kind="tcp")
        except psutil.Error:
            continue
        for connection in connections:
            local = connection.laddr
            if local and local.port == port and _same_host(local.ip, host):
                return True
    return False


def _same_host(a: str, b: str) -> bool:
    try:
        return ipaddress.ip_address(a) == ipaddress.ip_address(b)
    except ValueError:
        return a == b


def in_tree(pid: int, root: int) -> bool:
    """Whether ``pid`` is ``root`` or one of its descendants."""
    if pid == root:
        return True
    try:
        return any(parent.pid == root for parent in psutil.Process(pid).parents())
    except psutil.Error:
        return False


class Verdict(Enum):
    """What a link of one of the run's node ids is."""

    OWN = "own"  # the node's own process
    UNCHECKED = "unchecked"  # started elsewhere (another host, --planner none): not checkable
    IMPOSTOR = "impostor"  # another process of this host, or a node this run does not start


@dataclass(frozen=True)
class LinkJudgement:
    """:func:`judge_link`'s result.

    Attributes:
        verdict: Whose session it is.
        owner: The pid behind the link's socket (None: not found or not on this host).
        message: One line for the alarm or the log.
    """

    verdict: Verdict
    owner: int | None
    message: str


def judge_link(
    role: str,
    peer: str,
    started: dict[str, int],
    expected: set[str],
    local: set[str],
    owner_of=socket_owner,
    owned_by=owns_socket,
    to_start: set[str] = frozenset(),
) -> LinkJudgement:
    """Whose is a link of ``role``'s own Zenoh id whose remote end is ``peer``.

    Args:
        role: The identity whose config's id the session uses.
        peer: The link's remote locator as the router sees it (``tcp/127.0.0.1:52118``).
        started: Per role, the pid of the node process the launcher started.
        expected: The roles this run has a node for, started here or elsewhere.
        local: This host's addresses (:func:`local_addresses`).
        owner_of: ``(host, port) -> pid | None``, the host-wide lookup.
        owned_by: ``(pid, host, port) -> bool``, the node's own process tree first.
        to_start: The roles the launcher starts itself: a link of one not started yet is
            another process's.
    """
    if role not in expected:
        return LinkJudgement(
            Verdict.IMPOSTOR,
            None,
            f"a session with {role}'s config joined, and this run has no {role}",
        )
    if role not in started:
        if role in to_start:
            return LinkJudgement(
                Verdict.IMPOSTOR,
                None,
                f"a session with {role}'s config joined before the launcher started {role}",
            )
        return LinkJudgement(Verdict.UNCHECKED, None, f"{role} is started outside the launcher")
    address = parse_locator(peer)
    if address is None or address[0] not in local:
        return LinkJudgement(Verdict.UNCHECKED, None, f"{role}'s link comes from {peer}")
    if owned_by(started[role], *address):
        return LinkJudgement(Verdict.OWN, started[role], f"{role}'s own process")
    owner = owner_of(*address)
    if owner is None:
        return LinkJudgement(Verdict.UNCHECKED, None, f"no local socket owns {peer}")
    if in_tree(owner, started[role]):
        return LinkJudgement(Verdict.OWN, owner, f"{role}'s own process {owner}")
    return LinkJudgement(
        Verdict.IMPOSTOR,
        owner,
        f"a session with {role}'s config from process {owner}, not the {role} this launcher"
        f" started (pid {started[role]}): a stolen config",
    )
