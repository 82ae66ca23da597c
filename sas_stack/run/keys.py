"""``sas-stack keys``: a certificate authority kept apart and one key bundle per host, for mTLS.

The certificates are made with the ``cryptography`` library (ECDSA P-256, SHA-256). The layout
is the one a real PKI keeps:

- ``DIR/ca/``: the CA's certificate and **private key** (``ca.key``), and ``ids.json`` (the
  Zenoh ids the bundles bind, not secret). This folder stays with whoever issues
  certificates; it is never part of a host bundle.
- ``DIR/robot/``: the robot host's bundle: ``ca.pem`` and robot_sim's certificate, key and
  Zenoh config (``robot_sim.json5``). Copy only this folder to the robot's host.
- ``DIR/pc/``: the PC's bundle: ``ca.pem`` and the certificates, keys and Zenoh configs of the
  router (``launcher``), ``sas_service``, ``planner``, ``monitor`` and ``observer``.

Every certificate's common name is its identity and it is valid for ``localhost``,
127.0.0.1 and the hosts given. Zenoh's access control matches these common names and the
Zenoh ids of ``ids.json`` (:func:`sas_stack.run.access.router_acl`,
:func:`sas_stack.run.access.robot_acl`): robot_sim's listener grants the SAS's certificate the
command link and the router's the launcher's controls, and nothing to any other certificate,
even one the CA signed. Private keys are mode 0600, folders 0700.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sas_base.node import NodeError
from sas_stack.run.access import (
    LAUNCHER,
    ROLES,
    Access,
    extra_names,
    new_zid,
    role_zids,
    router_acl,
    write_node_configs,
    write_private,
)

IDENTITIES = (LAUNCHER, *ROLES)
BUNDLES: dict[str, tuple[str, ...]] = {  # per host bundle, the identities whose keys it holds
    "robot": ("robot_sim",),
    "pc": (LAUNCHER, "sas_service", "planner", "monitor", "observer"),
}
BUNDLE_OF = {identity: bundle for bundle, ids in BUNDLES.items() for identity in ids}
CA_DIR = "ca"
IDS_FILE = "ids.json"


class KeysError(NodeError):
    """A bad ``sas-stack keys`` or ``--keys`` argument, or a missing or existing file."""


def _name(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _alt_names(hosts: list[str]):
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for host in ["localhost", "127.0.0.1", *hosts]:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def _key_text(key) -> str:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    ).decode()


def _write_public(path: Path, text: str) -> None:
    write_private(path, text)  # certificates too: the folder is the owner's alone anyway
    path.chmod(0o644)


def make_ca(directory: Path, days: int, common_name: str = "sas-stack CA") -> list[Path]:
    """Write a self-signed CA (``ca.pem``, ``ca.key`` mode 0600) into ``directory`` (0700)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    directory.chmod(0o700)
    now = datetime.datetime.now(datetime.UTC)
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name(common_name)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(False, False, False, False, False, True, True, False, False),
            critical=True,
        )
        .sign(key, hashes.SHA256())
    )
    _write_public(directory / "ca.pem", cert.public_bytes(serialization.Encoding.PEM).decode())
    write_private(directory / "ca.key", _key_text(key))
    return [directory / "ca.pem", directory / "ca.key"]


def issue_certificate(
    ca_dir: Path, identity: str, hosts: list[str], days: int, out_dir: Path
) -> list[Path]:
    """Sign a certificate for ``identity`` with the CA of ``ca_dir``; write it and its key.

    Returns ``out_dir/<identity>.pem`` and ``out_dir/<identity>.key`` (mode 0600).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ca = x509.load_pem_x509_certificate((ca_dir / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((ca_dir / "ca.key").read_bytes(), None)
    now = datetime.datetime.now(datetime.UTC)
    end = min(now + datetime.timedelta(days=days), ca.not_valid_after_utc)
    key = ec.generate_private_key(ec.SECP256R1())
    usage = x509.ExtendedKeyUsage(
        [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(identity))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(end)
        .add_extension(_alt_names(hosts), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(usage, critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    out_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    pem, key_path = out_dir / f"{identity}.pem", out_dir / f"{identity}.key"
    _write_public(pem, cert.public_bytes(serialization.Encoding.PEM).decode())
    write_private(key_path, _key_text(key))
    return [pem, key_path]


def _ids(ca_dir: Path) -> dict[str, str]:
    """The Zenoh ids every bundle binds (router and nodes), made once with the CA."""
    path = ca_dir / IDS_FILE
    if path.is_file():
        ids = json.loads(path.read_text())
        if isinstance(ids, dict) and all(isinstance(ids.get(i), str) for i in IDENTITIES):
            return ids
        raise KeysError(f"keys: {path} is not the ids file sas-stack keys wrote")
    ids = {identity: new_zid() for identity in IDENTITIES}
    _write_public(path, json.dumps(ids, indent=2) + "\n")
    return ids


def generate_keys(
    directory: Path,
    hosts: list[str],
    days: int,
    router_endpoints: list[str],
    robot_endpoint: str | None,
    prefix: str = "sas",
    bundles: Sequence[str] = ("robot", "pc"),
) -> list[Path]:
    """Write the CA (once, in ``DIR/ca/``) and the host bundles asked for.

    Args:
        directory: Created if needed (mode 0700).
        hosts: Host names or IP addresses the listeners (router, robot_sim) are reached at.
        days: Validity of every certificate [days].
        router_endpoints: Where nodes reach the router, e.g. ``tls/192.0.2.2:7447``.
        robot_endpoint: robot_sim's private TLS listener, dialled by the SAS service (or None).
        prefix: The key prefix of the access control in the node configs.
        bundles: Which host bundles to write (``robot``, ``pc``); an existing CA signs them.

    Returns:
        The files written.

    Raises:
        KeysError: A bad argument or an existing bundle (keys are never overwritten).
    """
    if not 1 <= days <= 3650:
        raise KeysError(f"--days: must be in [1, 3650], got {days}")
    for endpoint in [*router_endpoints, *([robot_endpoint] if robot_endpoint else [])]:
        if not endpoint.startswith("tls/"):
            raise KeysError(f"keys: endpoints must be tls/HOST:PORT, got {endpoint!r}")
    for bundle in bundles:
        if bundle not in BUNDLES:
            raise KeysError(f"--bundle: {bundle!r} is not one of {', '.join(BUNDLES)}")
        if (directory / bundle).exists() and any((directory / bundle).glob("*.key")):
            raise KeysError(f"keys: {directory / bundle} already holds keys; not overwriting them")
    if any(directory.glob("*.key")):
        raise KeysError(f"keys: {directory} already holds keys; not overwriting them")
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    ca_dir = directory / CA_DIR
    written: list[Path] = []
    if not (ca_dir / "ca.key").is_file():
        if (ca_dir / "ca.pem").exists():
            raise KeysError(f"keys: {ca_dir} has ca.pem but no ca.key: cannot sign")
        written += make_ca(ca_dir, days)
    ids = _ids(ca_dir)
    written.append(ca_dir / IDS_FILE)
    bundle_dir = {identity: directory / BUNDLE_OF[identity] for identity in IDENTITIES}
    for bundle in dict.fromkeys(bundles):
        out = directory / bundle
        out.mkdir(mode=0o700, parents=True, exist_ok=True)
        _write_public(out / "ca.pem", (ca_dir / "ca.pem").read_text())
        _write_public(out / IDS_FILE, json.dumps(ids, indent=2) + "\n")
        written += [out / "ca.pem", out / IDS_FILE]
        for identity in BUNDLES[bundle]:
            written += issue_certificate(ca_dir, identity, hosts, days, out)
    roles = [role for role in ROLES if BUNDLE_OF[role] in bundles]
    auth_of = {role: tls_settings(bundle_dir[role], role) for role in roles}
    paths, _ = write_node_configs(
        directory,
        prefix,
        router_endpoints,
        robot_endpoint,
        auth_of,
        tls=True,
        zids=ids,
        where={role: bundle_dir[role] for role in roles},
    )
    return [*written, *paths.values()]


def tls_settings(bundle_dir: Path, identity: str) -> dict[str, Any]:
    """The ``transport`` section of a Zenoh config: mutual TLS with ``identity``'s certificate."""
    bundle_dir = bundle_dir.resolve()
    cert, key = str(bundle_dir / f"{identity}.pem"), str(bundle_dir / f"{identity}.key")
    return {
        "link": {
            "tls": {
                "root_ca_certificate": str(bundle_dir / "ca.pem"),
                "listen_certificate": cert,
                "listen_private_key": key,
                "connect_certificate": cert,
                "connect_private_key": key,
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }
        }
    }


def find_bundles(keys_dir: Path, need_robot: bool) -> dict[str, Path]:
    """Per identity, the bundle folder holding its certificate, for ``--keys DIR``.

    ``DIR`` is the folder ``sas-stack keys`` wrote (with ``pc/`` and maybe ``robot/``) or a
    PC bundle itself. robot_sim's bundle is needed only when the launcher starts robot_sim.

    Raises:
        KeysError: A missing bundle, certificate or key, or a CA key inside a bundle.
    """
    pc = keys_dir / "pc" if (keys_dir / "pc").is_dir() else keys_dir
    robot = keys_dir / "robot" if (keys_dir / "robot").is_dir() else keys_dir
    where = {identity: pc for identity in BUNDLES["pc"]}
    if need_robot:
        where["robot_sim"] = robot
    for identity, folder in where.items():
        for name in ("ca.pem", IDS_FILE, f"{identity}.pem", f"{identity}.key"):
            if not (folder / name).is_file():
                raise KeysError(
                    f"--keys {keys_dir}: no {name} in {folder} (make the bundles: sas-stack keys"
                    f"{'' if identity != 'robot_sim' else '; or run with --no-sim'})"
                )
    for folder in set(where.values()):
        if (folder / "ca.key").exists():
            raise KeysError(
                f"--keys {keys_dir}: {folder / 'ca.key'} is the CA's private key: a host bundle "
                "must not hold it (sas-stack keys keeps it in DIR/ca/)"
            )
    return where


def keyed_access(
    keys_dir: Path,
    directory: Path,
    prefix: str,
    router_endpoints: list[str],
    robot_endpoint: str | None,
    extra_zids: Mapping[str, Sequence[str]] | None = None,
    need_robot: bool = True,
) -> Access:
    """A run's Zenoh settings with the certificates of ``keys_dir`` (mutual TLS everywhere).

    The router and every node keep the Zenoh ids of the bundles' ``ids.json``, so a robot_sim
    started by hand with its bundle's config admits exactly this router and this SAS.
    ``extra_zids``: as for :func:`sas_stack.run.access.local_access`.

    Raises:
        KeysError: A missing certificate or key, or an endpoint that is not ``tls/``.
    """
    where = find_bundles(keys_dir, need_robot)
    for endpoint in [*router_endpoints, *([robot_endpoint] if robot_endpoint else [])]:
        if not endpoint.startswith("tls/"):
            raise KeysError(f"--keys: every endpoint must be tls/HOST:PORT, got {endpoint!r}")
    ids_path = where[LAUNCHER] / IDS_FILE
    try:
        ids = json.loads(ids_path.read_text())
        if not all(isinstance(ids.get(i), str) for i in IDENTITIES):
            raise ValueError
    except (OSError, ValueError, AttributeError):
        raise KeysError(f"--keys: {ids_path} is not the ids file sas-stack keys wrote") from None
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    roles = [role for role in ROLES if role in where]
    auth_of = {role: tls_settings(where[role], role) for role in roles}
    paths, zids = write_node_configs(
        directory, prefix, router_endpoints, robot_endpoint, auth_of, tls=True, zids=ids
    )
    for role in ROLES:  # a node started by hand from its bundle's config keeps its id
        zids.setdefault(role, ids[role])
    zids |= extra_names(extra_zids or {})
    router = {
        "id": ids[LAUNCHER],
        "transport/link/tls": tls_settings(where[LAUNCHER], LAUNCHER)["link"]["tls"],
        "access_control": router_acl(prefix, True, role_zids(zids, {})),
    }
    return Access(directory, router, paths, zids, robot_endpoint, tls=True)
