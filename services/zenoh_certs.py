"""Certificates for zenoh over TLS with mutual authentication: one private CA, the router's
certificate and one client certificate per role.

A client's role is its certificate's common name (``ft``, ``recorder``, ...): the router's
access-control list (``configs/zenoh/router.json5``) names its subjects by
``cert_common_names``, so a role is granted what its certificate says it is, and only a
certificate the CA signed gets a TLS link at all. Keys are ECDSA P-256 in PKCS#8 PEM files,
written owner-readable only (0600).

    python -m services.zenoh_certs --out configs/zenoh/certs --router-host 10.0.0.1 \\
        --router-host router.lab --role ft --role recorder

Needs the ``cryptography`` package.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from learning.errors import ParameterError

__all__ = ["CertFiles", "CertRequest", "ROLES", "make_certs"]

# The roles the example configs know: one per device process, the rig and the recorder.
ROLES = ("ft", "mocap", "tactile", "kinect", "rig", "recorder")
ROUTER_CN = "router"


@dataclass(frozen=True)
class CertRequest:
    """What to make. ``router_hosts``: the DNS names and IP addresses clients connect to the
    router by (checked against the router's certificate when ``verify_name_on_connect``)."""

    out: Path
    router_hosts: Sequence[str] = ("localhost", "127.0.0.1")
    roles: Sequence[str] = ROLES
    valid_days: float = 365.0
    ca_name: str = "pbdlab zenoh CA"


@dataclass(frozen=True)
class CertFiles:
    """The PEM files written: ``keys`` and ``certs`` by role, the router's as ``router``."""

    ca_certificate: Path
    ca_key: Path
    certs: dict[str, Path] = field(default_factory=dict)
    keys: dict[str, Path] = field(default_factory=dict)


def _check(req: CertRequest) -> None:
    if not req.router_hosts:
        raise ParameterError("router_hosts: empty; give the name or address clients connect to")
    if req.valid_days <= 0:
        raise ParameterError(f"valid_days {req.valid_days}: must be > 0")
    for role in req.roles:
        if not role or not all(c.isascii() and (c.isalnum() or c in "-_.") for c in role):
            raise ParameterError(f"role {role!r}: letters, digits, - _ . only")
        if role == ROUTER_CN:
            raise ParameterError(f"role {role!r}: the router's own name; pick another")


def _write(path: Path, data: bytes, *, secret: bool) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return path


def _san(hosts: Sequence[str]) -> Any:
    from cryptography import x509

    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def make_certs(req: CertRequest) -> CertFiles:
    """Write ``ca.pem``/``ca.key``, ``router.pem``/``router.key`` and ``<role>.pem``/
    ``<role>.key`` for every role into ``req.out``; returns their paths."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    _check(req)
    now = dt.datetime.now(dt.UTC)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=req.valid_days)

    def pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name(req.ca_name))
          .issuer_name(name(req.ca_name)).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start)
          .not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, key_cert_sign=True, crl_sign=True,
                                       encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))

    def leaf(cn: str, hosts: Sequence[str], usages: list[x509.ObjectIdentifier]
             ) -> tuple[bytes, bytes]:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(name(cn)).issuer_name(ca.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                             key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, key_cert_sign=False,
                                             crl_sign=False, encipher_only=False,
                                             decipher_only=False), critical=True)
                .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
                .add_extension(_san(hosts), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        return cert.public_bytes(serialization.Encoding.PEM), pem_key(key)

    out = req.out
    files = CertFiles(_write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM),
                             secret=False),
                      _write(out / "ca.key", pem_key(ca_key), secret=True))
    # The router also connects out (to other routers), so it may act as a TLS client too.
    wanted = {ROUTER_CN: (list(req.router_hosts), [ExtendedKeyUsageOID.SERVER_AUTH,
                                                   ExtendedKeyUsageOID.CLIENT_AUTH])}
    wanted.update({r: ([r], [ExtendedKeyUsageOID.CLIENT_AUTH]) for r in req.roles})
    for cn, (hosts, usages) in wanted.items():
        cert_pem, key_pem = leaf(cn, hosts, usages)
        files.certs[cn] = _write(out / f"{cn}.pem", cert_pem, secret=False)
        files.keys[cn] = _write(out / f"{cn}.key", key_pem, secret=True)
    return files


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.zenoh_certs",
                                description="Make a private CA, the zenoh router's "
                                            "certificate and one client certificate per "
                                            "role (its common name) for TLS with mutual "
                                            "authentication.")
    p.add_argument("--out", type=Path, default=Path("configs/zenoh/certs"),
                   help="folder to write into (default configs/zenoh/certs)")
    p.add_argument("--router-host", action="append", default=[], metavar="HOST",
                   help="a DNS name or IP address clients reach the router by (repeatable; "
                        "default localhost and 127.0.0.1)")
    p.add_argument("--role", action="append", default=[], metavar="ROLE",
                   help=f"a client role (repeatable; default {', '.join(ROLES)})")
    p.add_argument("--days", type=float, default=365.0, help="validity (default 365 days)")
    args = p.parse_args(argv)
    try:
        files = make_certs(CertRequest(args.out, tuple(args.router_host) or
                                       CertRequest.router_hosts, tuple(args.role) or ROLES,
                                       args.days))
    except ParameterError as exc:
        p.error(str(exc))
    print(f"CA {files.ca_certificate} (keep {files.ca_key} off the rig); "
          f"certificates for {', '.join(files.certs)} in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
