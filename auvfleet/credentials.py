"""The credentials of one fleet: a private CA and one certificate per process, or passwords.

``make_credentials(DIR, scheme=..., fleet=..., agent_ids=...)`` writes the layout that
:mod:`protocol.security` reads (its module docstring has the tree). The ``cryptography``
package makes the keys: EC P-256 (a key and its certificate in about 1 ms), certificates
valid for 30 days, each with both server and client use (the world of a local run is a
router and the others clients; a docker router is ``router``) and the subject
alternative names ``localhost``, ``127.0.0.1``, the identity itself (a compose service
name) and any ``hosts`` given (a router reached by another name or address). Private
keys, passwords and the password dictionary are 0600, their directories 0700;
certificates and the access-control list are public (0644).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from collections.abc import Sequence
from pathlib import Path

from auvfleet.protocol import keys
from auvfleet.protocol.security import (
    HUB, MANIFEST, OBSERVER, ROUTER, SCHEMES, WORLD, Scheme, SecurityError, access_control, agent_identity,
)

__all__ = ["CERT_DAYS", "give_to", "identities", "make_credentials"]

#: how long a run's certificates are valid
CERT_DAYS = 30


def identities(agent_ids: Sequence[int]) -> list[str]:
    """Every identity of a fleet: world, observer, router and one per agent."""
    return [WORLD, OBSERVER, ROUTER, *(agent_identity(i) for i in agent_ids)]


def _write(path: Path, data: bytes, *, secret: bool) -> None:
    """Write ``data`` to a new file created with its final mode (a secret is never readable by others)."""
    mode = 0o600 if secret else 0o644
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, mode)  # (whatever the umask)


def _own_dir(path: Path) -> Path:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(path, 0o700)
    return path


def _names(identity: str, hosts: Sequence[str]) -> list:
    from cryptography import x509

    names: list = []
    for host in ["localhost", "127.0.0.1", identity, *hosts]:
        try:
            entry = x509.IPAddress(ipaddress.ip_address(host.strip("[]")))
        except ValueError:
            entry = x509.DNSName(host)
        if entry not in names:
            names.append(entry)
    return names


def _tls(directory: Path, idents: list[str], hosts: Sequence[str]) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=CERT_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"auvfleet CA {secrets.token_hex(4)}")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    _write(directory / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), secret=False)
    # the CA's key is not kept: nothing more is ever signed for this run
    for identity in idents:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity)]))
                .issuer_name(ca.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.SubjectAlternativeName(_names(identity, hosts)), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .sign(ca_key, hashes.SHA256()))
        own = _own_dir(directory / identity)
        _write(own / "key.pem", key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                  serialization.NoEncryption()), secret=True)
        _write(own / "cert.pem", cert.public_bytes(serialization.Encoding.PEM), secret=False)


def _usrpwd(directory: Path, idents: list[str]) -> None:
    lines = []
    for identity in idents:
        if identity == ROUTER:
            continue  # a router logs in nowhere: it holds the dictionary (hub/passwords)
        password = secrets.token_urlsafe(24)  # (no ':' in it: the dictionary's separator)
        _write(_own_dir(directory / identity) / "password", password.encode() + b"\n", secret=True)
        lines.append(f"{identity}:{password}\n")
    _write(directory / HUB / "passwords", "".join(lines).encode(), secret=True)


def make_credentials(
    directory: Path | str, *, scheme: Scheme, fleet: str, agent_ids: Sequence[int], hosts: Sequence[str] = (),
) -> Path:
    """Write a fleet's credentials into ``directory`` (made 0700) and return it.

    Parameters
    ----------
    scheme : {"tls", "usrpwd"}
    fleet : str
        The fleet the access-control list is written for (its keys ``auv/<fleet>/...``).
    agent_ids : sequence of int
        One identity ``agent-N`` each.
    hosts : sequence of str
        More names or addresses the certificates are valid for (tls).

    Raises
    ------
    SecurityError
        On an unknown scheme or a directory that already holds credentials.
    """
    if scheme not in SCHEMES:
        raise SecurityError(f"scheme {scheme!r} is not one of {', '.join(SCHEMES)}")
    keys.validate_fleet(fleet)
    directory = Path(directory)
    if (directory / MANIFEST).exists():
        raise SecurityError(f"{directory} already holds credentials ({MANIFEST}); choose a new directory")
    _own_dir(directory)
    _own_dir(directory / HUB)
    ids = sorted(int(i) for i in agent_ids)
    idents = identities(ids)
    if scheme == "tls":
        _tls(directory, idents, hosts)
    else:
        _usrpwd(directory, idents)
    acl = access_control(scheme=scheme, fleet=fleet, agent_ids=ids)
    _write(directory / HUB / "acl.json", json.dumps(acl, indent=1).encode(), secret=False)
    _write(directory / MANIFEST, json.dumps({"scheme": scheme, "fleet": fleet, "agents": ids}).encode(), secret=False)
    return directory


def give_to(directory: Path | str, uid: int, gid: int | None = None) -> None:
    """Make ``directory`` and everything in it ``uid``'s (and ``gid``'s, default ``uid``): needs root.

    The modes stay (keys 0600, directories 0700): the containers' user reads them and
    no one else does (auvfleet compose --secure; the image runs as uid 1000).
    """
    gid = uid if gid is None else gid
    directory = Path(directory)
    os.chown(directory, uid, gid)
    for path in sorted(directory.rglob("*")):
        os.chown(path, uid, gid, follow_symlinks=False)
