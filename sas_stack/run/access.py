"""Who may do what on the bus: credentials, Zenoh access control and each node's Zenoh config.

Everything here is Zenoh's own mechanism (``transport/auth/usrpwd``, mutual TLS,
``access_control``); nothing is home-made. The topology a run uses:

- The launcher's router is the only public listener. Every node authenticates to it (user and
  password by default, a per-node certificate with ``sas-stack keys``), and its access control
  lets each identity publish only the keys it owns (:func:`owned_keys`): only ``sas_service``
  puts ``sas/command``, only ``robot_sim`` puts ``robot/state``, planners put references only,
  and nobody but the launcher itself (the router's own session) queries ``robot/control`` or
  ``sas/enabled``.
- The control loop has one private link: ``sas_service`` connects straight to robot_sim's own
  listener (loopback by default), which only ``sas_service`` can authenticate to, and whose
  access control refuses that identity everything but what the SAS owns.
- No other node listens; gossip and multicast scouting are off, so no peer mesh can bypass the
  router's access control (zenoh issue 2137). planner and monitor are clients of the router.

Per run, :func:`local_access` draws fresh passwords into ``<run>/zenoh/`` (mode 0600);
:func:`keyed_access` uses the certificates of ``sas-stack keys`` instead
(:mod:`sas_stack.run.keys`).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sas_base.node import SHARED_MEMORY

ROLES = ("robot_sim", "sas_service", "planner", "monitor", "observer")
ZID_BOUND_ROLES = ("robot_sim", "sas_service", "planner", "monitor")  # one session each per run
# observer: an operator's or a tool's read-only identity (dashboards, alarm consumers, tests)
SWITCH_KEY = "launcher/sas"  # the launcher's queryable: "on", "off" or nothing (read)
LAUNCHER = "launcher"  # the router's own identity (its certificate's common name with TLS)
SUBSCRIBE = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


def owned_keys(prefix: str) -> dict[str, dict[str, list[str]]]:
    """Per role, the keys it may publish (``put``), declare a token on, or serve and answer."""
    p = prefix
    return {
        "robot_sim": {
            "put": [f"{p}/robot/state", f"{p}/robot/state_bundle", f"{p}/alarm/robot_sim"],
            "liveliness_token": [f"{p}/alive/robot_sim"],
            "serve": [f"{p}/robot/control", f"{p}/robot/info"],
        },
        "sas_service": {
            "put": [
                f"{p}/sas/command",
                f"{p}/sas/telemetry",
                f"{p}/sas/bundle",
                f"{p}/alarm/sas_service",
            ],
            "liveliness_token": [f"{p}/alive/sas_service"],
            "serve": [f"{p}/sas/enabled", f"{p}/sas/report", f"{p}/sas/info", f"{p}/sas/record"],
        },
        "planner": {
            "put": [f"{p}/planner/reference", f"{p}/alarm/planner"],
            "liveliness_token": [f"{p}/alive/planner"],
            "serve": [],
        },
        "monitor": {
            "put": [f"{p}/monitor/alarm", f"{p}/alarm/monitor"],
            "liveliness_token": [f"{p}/alive/monitor"],
            "serve": [],
        },
        "observer": {"put": [], "liveliness_token": [], "serve": []},
    }


def info_keys(prefix: str) -> list[str]:
    """The read-only queries every identity may ask: dt, bounds, the link's and window's rules."""
    return [f"{prefix}/robot/info", f"{prefix}/sas/info"]


def _rule(rule_id: str, messages: list[str], keys: list[str], flow: str, allow: bool) -> dict:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow" if allow else "deny",
        "key_exprs": keys,
    }


def _subject(role: str, tls: bool, zids: list[str] | None = None) -> dict[str, Any]:
    subject: dict[str, Any] = {"id": role, ("cert_common_names" if tls else "usernames"): [role]}
    if zids is not None:
        subject["zids"] = zids  # and only these sessions of it (Zenoh matches both)
    return subject


def role_zids(zids: Mapping[str, str], extra: Mapping[str, Sequence[str]]) -> dict[str, list[str]]:
    """Per role, its Zenoh ids: its config's (``role`` and ``role@keys``) and ``extra``'s."""
    out: dict[str, list[str]] = {role: list(extra.get(role, ())) for role in ROLES}
    for name, zid in zids.items():
        out[name.split("@")[0].split("+")[0]].append(zid)
    return out


def _grants(owned: dict[str, list[str]]) -> list[tuple[str, list[str]]]:
    grants = [("put", owned["put"]), ("liveliness_token", owned["liveliness_token"])]
    grants += [("declare_queryable", owned["serve"]), ("reply", owned["serve"])]
    return [(message, keys) for message, keys in grants if keys]


def router_acl(
    prefix: str, tls: bool, zids: Mapping[str, Sequence[str]] | None = None
) -> dict[str, Any]:
    """The router's access control: default deny; each role allowed only what it owns.

    Every role may subscribe to anything under the prefix and ask the read-only info queries
    (``robot/info``, ``sas/info``); only the router's own session (the launcher) sends the
    control queries, so no identity is allowed any other ``query``.

    ``zids`` binds each role but the observer to the Zenoh ids its configs give it: a second
    session with the role's credentials (a copy of the config without its ``id``, or with
    another one) matches no subject and gets nothing at all, so one run has one planner, one
    SAS, one robot and one monitor. The observer is read-only: any number of its sessions may
    watch.
    """
    rules = [_rule("subscribe", SUBSCRIBE, [f"{prefix}/**"], "ingress", True)]
    rules.append(_rule("egress", ALL_MESSAGES, ["**"], "egress", True))
    rules.append(_rule("info", ["query"], info_keys(prefix), "ingress", True))
    # the operator's run-time SAS switch: asked of the launcher, which alone queries sas/enabled
    rules.append(_rule("switch", ["query"], [f"{prefix}/launcher/sas"], "ingress", True))
    policies = [
        {"rules": ["subscribe"], "subjects": list(ROLES)},
        {"rules": ["egress"], "subjects": list(ROLES)},
        {"rules": ["info"], "subjects": list(ROLES)},
        {"rules": ["switch"], "subjects": ["observer"]},
    ]
    for role, owned in owned_keys(prefix).items():
        ids = []
        for message, keys in _grants(owned):
            ids.append(f"{role}_{message}")
            rules.append(_rule(ids[-1], [message], keys, "ingress", True))
        if ids:
            policies.append({"rules": ids, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [_subject(role, tls, _bound(role, zids)) for role in ROLES],
        "policies": policies,
    }


def _bound(role: str, zids: Mapping[str, Sequence[str]] | None) -> list[str] | None:
    """The Zenoh ids ``role`` is bound to (None: any; the observer always)."""
    if zids is None or role not in ZID_BOUND_ROLES:
        return None
    return list(zids.get(role, ()))


def robot_acl(
    prefix: str, tls: bool, router_zid: str, sas_zid: str | None = None
) -> dict[str, Any]:
    """robot_sim's own access control: **default deny**, two subjects granted.

    - The SAS service's identity (its certificate's common name, or its user, and its Zenoh
      id): its own traffic (``sas/command`` and the rest it owns), never robot_sim's keys,
      tokens or the launcher's controls. (A narrower set, the command and the state
      subscriptions alone, cost the SAS what it needed to see the robot run out of commands:
      a realtime planner-silence run lost its window verdict in 2 of 3 runs.)
    - The router (the launcher's session, by its Zenoh id, and with TLS its certificate's
      common name ``launcher``): everything, since the router already enforced
      :func:`router_acl` on whatever it forwards. The launcher's controls come this way.

    Any other session that reaches the listener, even with a certificate the CA signed
    (robot_sim's own, the launcher's with another Zenoh id, a newly issued one), matches no
    subject and gets nothing.
    """
    command = [f"{prefix}/sas/command"]
    robot = owned_keys(prefix)["robot_sim"]
    own = [*robot["put"], *robot["liveliness_token"], *robot["serve"]]
    rules = [
        _rule("sas_commands", ["put"], command, "ingress", True),
        # the SAS's own traffic, but never robot_sim's keys nor the launcher's controls
        _rule("sas_not_robot", ["put", "liveliness_token"], own, "ingress", False),
        _rule("sas_no_control", ["query"], [f"{prefix}/robot/control"], "ingress", False),
        _rule("sas_in", ALL_MESSAGES, ["**"], "ingress", True),
        _rule("to_sas", ALL_MESSAGES, ["**"], "egress", True),
        _rule("router_in", ALL_MESSAGES, ["**"], "ingress", True),
        _rule("router_out", ALL_MESSAGES, ["**"], "egress", True),
    ]
    router: dict[str, Any] = {"id": "router", "zids": [router_zid]}
    if tls:
        router["cert_common_names"] = [LAUNCHER]
    sas = _subject("sas_service", tls, [sas_zid] if sas_zid else None)
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [sas, router],
        "policies": [
            {
                "rules": ["sas_commands", "sas_not_robot", "sas_no_control", "sas_in", "to_sas"],
                "subjects": ["sas_service"],
            },
            {"rules": ["router_in", "router_out"], "subjects": ["router"]},
        ],
    }


@dataclass(frozen=True)
class Access:
    """The Zenoh settings of one run: the router's and one config file per node.

    Attributes:
        directory: Where the files are (mode 0700).
        router: Settings for the router, as ``key path → JSON value`` for ``insert_json5``.
        node_configs: Per role, the path of its Zenoh JSON5 config (pass it with ``-c``).
        zids: Per role, the Zenoh id its config gives it (any other session is foreign).
        robot_endpoint: robot_sim's private listener, dialled by the SAS service.
        tls: Certificates (``sas-stack keys``) rather than user and password.
    """

    directory: Path
    router: dict[str, Any]
    node_configs: dict[str, Path] = field(default_factory=dict)
    zids: dict[str, str] = field(default_factory=dict)
    robot_endpoint: str | None = None
    tls: bool = False


def router_config(access: Access, listen: list[str], base: Path | None = None):
    """The router's Zenoh config: ``base`` (or ``listen``), no scouting, ``access`` applied.

    Raises:
        ValueError: Zenoh refused ``base`` or a setting (the message names it).
    """
    import zenoh

    if base is not None:
        try:
            config = zenoh.Config.from_file(str(base))
        except (zenoh.ZError, ValueError) as exc:
            raise ValueError(f"--config {base}: {str(exc).splitlines()[0]}") from None
    else:
        config = zenoh.Config()
        config.insert_json5("listen/endpoints", json.dumps(listen))
    settings = {
        "mode": "router",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        # the router is not on the control path (state and command have their own link) but
        # it fans them out to the monitor and the launcher: deep queues, so a moment of a slow
        # reader does not drop its express samples (Zenoh's default: 2 batches per priority)
        "transport/link/tx/queue/size": ROUTER_QUEUES,
        "transport/link/tx/lease": LEASE_MS,
        "transport/link/rx/max_message_size": MAX_MESSAGE_BYTES,
        "transport/shared_memory/enabled": SHARED_MEMORY,
        **access.router,
    }
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh router config {key}: {str(exc).splitlines()[0]}") from None
    return config


ROUTER_QUEUES = {  # batches per priority queue of the router's links (Zenoh allows 1-16)
    "control": 2,
    "real_time": 16,
    "interactive_high": 2,
    "interactive_low": 2,
    "data_high": 16,
    "data": 16,
    "data_low": 2,
    "background": 2,
}


def write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path``, readable by this user only (mode 0600)."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(text)
    except OSError as exc:  # a full disk fails at the write or close: name the file
        raise OSError(exc.errno, exc.strerror, str(path)) from None


LEASE_MS = 2000  # a frozen peer's links (and liveliness tokens) expire after this [ms]
# [bytes] the largest message any link of a run reassembles (Zenoh's default: 1 GiB); the
# largest the stack sends is a bundle (at most 1 MiB, wire.BUNDLE_MAX_SIZE) or a record chunk
MAX_MESSAGE_BYTES = 4 * 2**20


def _merged(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for key, value in b.items():
        out[key] = _merged(out[key], value) if isinstance(out.get(key), dict) else value
    return out


def new_zid() -> str:
    """A random Zenoh id: 32 hex digits, the first non-zero (Zenoh refuses leading zeros)."""
    return f"{secrets.randbelow(15) + 1:x}{secrets.token_hex(16)[1:]}"


WATCHER_STEM = 12  # hex digits of the observer's Zenoh id that a watcher's id starts with


def watcher_zid(observer_zid: str) -> str:
    """A fresh Zenoh id for one more read-only watcher with the observer's config.

    The observer's id is the run's (one session at a time may use it as is); a watcher's id
    begins with its first :data:`WATCHER_STEM` hex digits, so the launcher counts the session
    as a watcher, not as a ``foreign_session`` (``sas-stack echo``, ``topics``, ``sas``).
    """
    tail = secrets.token_hex(16)[: 32 - WATCHER_STEM - 1]
    return f"{observer_zid[:WATCHER_STEM]}{tail}{secrets.randbelow(15) + 1:x}"


def is_watcher(zid: str, observer_zid: str | None) -> bool:
    """Whether ``zid`` is a watcher's id (:func:`watcher_zid`) of this observer id."""
    if not observer_zid or len(observer_zid) < WATCHER_STEM or zid == observer_zid:
        return False
    return zid.startswith(observer_zid[:WATCHER_STEM])


def _node_config(
    role: str,
    connect: list[str],
    listen: list[str],
    auth: dict[str, Any],
    acl: dict | None,
    zid: str,
) -> dict[str, Any]:
    config: dict[str, Any] = {
        "id": zid,
        "mode": "peer" if role in ("robot_sim", "sas_service") else "client",
        "connect": {"endpoints": connect},
        "listen": {"endpoints": listen},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": _merged(
            auth,
            {
                "link": {"tx": {"lease": LEASE_MS}, "rx": {"max_message_size": MAX_MESSAGE_BYTES}},
                "shared_memory": {"enabled": SHARED_MEMORY},
            },
        ),
    }
    if acl is not None:
        config["access_control"] = acl
    return config


def write_node_configs(
    directory: Path,
    prefix: str,
    router_endpoints: list[str],
    robot_endpoint: str | None,
    auth_of: dict[str, dict[str, Any]],
    tls: bool,
    zids: Mapping[str, str],
    where: Mapping[str, Path] | None = None,
) -> tuple[dict[str, Path], dict[str, str]]:
    """One Zenoh config file per role of ``auth_of``; returns their paths and Zenoh ids.

    Args:
        directory: Where the files go.
        prefix: The run's key prefix (for robot_sim's access control).
        router_endpoints: Where the nodes reach the router.
        robot_endpoint: robot_sim's private listener (None: none).
        auth_of: Per role, its ``transport`` section (credentials or certificates).
        tls: Certificates (common names) rather than users identify the subjects.
        zids: Per identity (the roles and ``launcher``, the router), its Zenoh id.
        where: Per role, another folder than ``directory`` for its file (host bundles).
    """
    paths, out_zids = {}, {}
    for role in [r for r in ROLES if r in auth_of]:
        connect = list(router_endpoints)
        listen: list[str] = []
        acl = None
        if role == "robot_sim" and robot_endpoint is not None:
            listen = [robot_endpoint]
            acl = robot_acl(prefix, tls, zids[LAUNCHER], zids["sas_service"])
        if role == "sas_service" and robot_endpoint is not None:
            connect.append(robot_endpoint)
        paths[role] = (where or {}).get(role, directory) / f"{role}.json5"
        config = _node_config(role, connect, listen, auth_of[role], acl, zids[role])
        if role == "sas_service" and robot_endpoint is None:
            config["mode"] = "client"  # no private link: the router must route the control loop
        out_zids[role] = config["id"]
        write_private(paths[role], json.dumps(config, indent=2) + "\n")
    return paths, out_zids


def local_access(
    directory: Path,
    prefix: str,
    router_endpoints: list[str],
    robot_endpoint: str | None,
    extra_zids: Mapping[str, Sequence[str]] | None = None,
) -> Access:
    """Fresh user/password credentials for one run, in ``directory`` (created, mode 0700).

    Args:
        directory: Where to write the dictionaries and the node configs.
        prefix: The run's key prefix.
        router_endpoints: Where the nodes reach the router.
        robot_endpoint: robot_sim's private listener (None: the SAS reaches it via the router).
        extra_zids: Per role, more Zenoh ids admitted as that role (sessions started on
            purpose with a copy of its config and one of these ids, e.g. a fault injector).
    """
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    passwords = {role: secrets.token_urlsafe(24) for role in ROLES}
    router_dict = directory / "router.dictionary"
    write_private(router_dict, "".join(f"{r}:{pw}\n" for r, pw in passwords.items()))
    robot_dict = directory / "robot_sim.dictionary"
    write_private(robot_dict, f"sas_service:{passwords['sas_service']}\n")
    auth_of = {}
    for role in ROLES:
        usrpwd: dict[str, Any] = {"user": role, "password": passwords[role]}
        if role == "robot_sim":
            usrpwd["dictionary_file"] = str(robot_dict)
        auth_of[role] = {"auth": {"usrpwd": usrpwd}}
    ids = {identity: new_zid() for identity in (LAUNCHER, *ROLES)}
    paths, zids = write_node_configs(
        directory, prefix, router_endpoints, robot_endpoint, auth_of, tls=False, zids=ids
    )
    zids |= extra_names(extra_zids or {})
    router = {
        "id": ids[LAUNCHER],
        "transport/auth/usrpwd": {"dictionary_file": str(router_dict)},
        "access_control": router_acl(prefix, False, role_zids(zids, {})),
    }
    return Access(directory, router, paths, zids, robot_endpoint, tls=False)


def extra_names(extra: Mapping[str, Sequence[str]]) -> dict[str, str]:
    """``extra_zids`` as :attr:`Access.zids` names them: ``role+1``, ``role+2``, ..."""
    for role in extra:
        if role not in ROLES:
            raise ValueError(f"extra_zids: unknown role {role!r} (one of {', '.join(ROLES)})")
    return {f"{role}+{i}": zid for role, ids in extra.items() for i, zid in enumerate(ids, 1)}
