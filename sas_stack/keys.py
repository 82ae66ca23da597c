"""``sas-stack keys``: a certificate authority and one certificate per node, for mutual TLS.

The certificates are made with the ``cryptography`` library (ECDSA P-256, SHA-256): the CA
(``ca.pem``, ``ca.key``) signs one certificate per identity, whose common name is the identity
(``launcher`` for the router, then ``robot_sim``, ``sas_service``, ``planner``, ``monitor``),
valid for ``localhost``, 127.0.0.1 and the hosts given. Zenoh's access control matches these
common names (:func:`sas_stack.access.router_acl`). Private keys are written with mode 0600.

Each node also gets a ready Zenoh config, ``<role>.json5``, for starting it by hand on another
host (``sas-robot-sim -c keys/robot_sim.json5 --supervised``).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sas_base.node import NodeError
from sas_stack.access import (
    LAUNCHER,
    ROLES,
    Access,
    extra_names,
    role_zids,
    router_acl,
    write_node_configs,
    write_private,
)

IDENTITIES = (LAUNCHER, *ROLES)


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


def generate_keys(
    directory: Path,
    hosts: list[str],
    days: int,
    router_endpoints: list[str],
    robot_endpoint: str | None,
    prefix: str = "sas",
) -> list[Path]:
    """Write the CA, a certificate and key per identity, and a Zenoh config per node.

    Args:
        directory: Created if needed; existing files are refused (keys are never overwritten).
        hosts: Host names or IP addresses the listeners (router, robot_sim) are reached at.
        days: Validity of every certificate [days].
        router_endpoints: Where nodes reach the router, e.g. ``tls/192.0.2.2:7447``.
        robot_endpoint: robot_sim's private TLS listener, dialled by the SAS service (or None).
        prefix: The key prefix of the access control in the node configs.

    Returns:
        The files written.

    Raises:
        NodeError: A bad argument or an existing key file (one-line message, exit code 2).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if not 1 <= days <= 3650:
        raise NodeError(f"--days: must be in [1, 3650], got {days}")
    for endpoint in [*router_endpoints, *([robot_endpoint] if robot_endpoint else [])]:
        if not endpoint.startswith("tls/"):
            raise NodeError(f"keys: endpoints must be tls/HOST:PORT, got {endpoint!r}")
    if directory.exists() and any(directory.glob("*.key")):
        raise NodeError(f"keys: {directory} already holds keys; not overwriting them")
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    valid = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days))
    pem = serialization.Encoding.PEM
    private = serialization.PrivateFormat.PKCS8

    def key_bytes(key: ec.EllipticCurvePrivateKey) -> str:
        return key.private_bytes(pem, private, serialization.NoEncryption()).decode()

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("sas-stack CA")
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(valid[0])
        .not_valid_after(valid[1])
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(False, False, False, False, False, True, True, False, False),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    written = [directory / "ca.pem", directory / "ca.key"]
    written[0].write_text(ca.public_bytes(pem).decode())
    write_private(written[1], key_bytes(ca_key))
    usage = x509.ExtendedKeyUsage(
        [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
    )
    for identity in IDENTITIES:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(identity))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(valid[0])
            .not_valid_after(valid[1])
            .add_extension(_alt_names(hosts), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(usage, critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        (directory / f"{identity}.pem").write_text(cert.public_bytes(pem).decode())
        write_private(directory / f"{identity}.key", key_bytes(key))
        written += [directory / f"{identity}.pem", directory / f"{identity}.key"]
    auth_of = {role: tls_settings(directory, role) for role in ROLES}
    paths, _ = write_node_configs(
        directory, prefix, router_endpoints, robot_endpoint, auth_of, tls=True
    )
    return [*written, *paths.values()]


def tls_settings(keys_dir: Path, identity: str) -> dict[str, Any]:
    """The ``transport`` section of a Zenoh config: mutual TLS with ``identity``'s certificate."""
    keys_dir = keys_dir.resolve()
    cert, key = str(keys_dir / f"{identity}.pem"), str(keys_dir / f"{identity}.key")
    return {
        "link": {
            "tls": {
                "root_ca_certificate": str(keys_dir / "ca.pem"),
                "listen_certificate": cert,
                "listen_private_key": key,
                "connect_certificate": cert,
                "connect_private_key": key,
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }
        }
    }


def keyed_access(
    keys_dir: Path,
    directory: Path,
    prefix: str,
    router_endpoints: list[str],
    robot_endpoint: str | None,
    extra_zids: Mapping[str, Sequence[str]] | None = None,
) -> Access:
    """A run's Zenoh settings with the certificates of ``keys_dir`` (mutual TLS everywhere).

    ``extra_zids``: as for :func:`sas_stack.access.local_access`.

    Raises:
        NodeError: A missing certificate or key, or an endpoint that is not ``tls/``.
    """
    for identity in ("ca", *IDENTITIES):
        for suffix in (".pem",) if identity == "ca" else (".pem", ".key"):
            path = keys_dir / f"{identity}{suffix}"
            if not path.is_file():
                raise NodeError(f"--keys {keys_dir}: no {path.name} (make them: sas-stack keys)")
    for endpoint in [*router_endpoints, *([robot_endpoint] if robot_endpoint else [])]:
        if not endpoint.startswith("tls/"):
            raise NodeError(f"--keys: every endpoint must be tls/HOST:PORT, got {endpoint!r}")
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    auth_of = {role: tls_settings(keys_dir, role) for role in ROLES}
    paths, zids = write_node_configs(
        directory, prefix, router_endpoints, robot_endpoint, auth_of, tls=True
    )
    zids |= _fixed_zids(keys_dir)  # nodes started by hand on other hosts use those configs
    zids |= extra_names(extra_zids or {})
    router = {
        "transport/link/tls": tls_settings(keys_dir, LAUNCHER)["link"]["tls"],
        "access_control": router_acl(prefix, True, role_zids(zids, {})),
    }
    return Access(directory, router, paths, zids, robot_endpoint, tls=True)


def _fixed_zids(keys_dir: Path) -> dict[str, str]:
    """The Zenoh ids in the node configs ``sas-stack keys`` wrote (``<role>@keys``)."""
    out = {}
    for role in ROLES:
        path = keys_dir / f"{role}.json5"
        try:
            zid = json.loads(path.read_text()).get("id")
        except (OSError, ValueError):
            continue
        if isinstance(zid, str):
            out[f"{role}@keys"] = zid
    return out
