"""Test certificates for trying the secured Zenoh deployment: a CA and leaf certificates.

:func:`make_test_certs` writes an EC P-256 test CA and one key pair per identity, signed
by that CA, each usable for both TLS server and client authentication (routers listen and
connect; services and engineers connect with mutual TLS). The common name of each
certificate is the identity the routers' access control matches (``cert_common_names``).

These certificates are for tests and trials only: the CA key sits next to them, they
expire after ``days`` days, and nothing in the project uses them unless told to. A site
uses certificates from its own PKI.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from collections.abc import Sequence
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["DEFAULT_HOSTS", "DEFAULT_NAMES", "make_test_certs"]

#: Identities of the shipped router configurations (plant ``mill``, one site ``site-a``).
DEFAULT_NAMES: tuple[str, ...] = (
    "router.site-a",
    "router.central",
    "controller.mill",
    "monitor-1",
    "monitor-2",
    "approver",
    "viewer",
)
#: Subject alternative names of every certificate (the name a client dials must be here).
DEFAULT_HOSTS: tuple[str, ...] = ("localhost", "127.0.0.1")


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mpm-monitor TEST ONLY"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _write_key(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _san(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    entries: list[x509.GeneralName] = []
    for host in hosts:
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            entries.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(entries)


def make_test_certs(
    directory: str | Path,
    names: Sequence[str] = DEFAULT_NAMES,
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = 30,
) -> dict[str, Path]:
    """Write ``ca.pem``/``ca.key`` and ``NAME.pem``/``NAME.key`` for each name.

    Parameters
    ----------
    directory
        Created if missing; existing files of the same names are overwritten.
    names
        Common names, one certificate each (the identities the ACL matches).
    hosts
        DNS names and IP addresses put in every leaf certificate's SAN, so each can
        serve as a router certificate on those hosts.
    days
        Validity of every certificate, from now.

    Returns
    -------
    dict
        ``{"ca": ca.pem, NAME: NAME.pem, ...}``; each key file sits next to its
        certificate with the ``.key`` suffix (mode 0600).
    """
    if days < 1:
        raise ValueError(f"days must be >= 1, got {days}")
    bad = [n for n in names if not n or "/" in n or n == "ca"]
    if bad:
        raise ValueError(f"invalid certificate names: {bad}")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
    until = now + dt.timedelta(days=days)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name("mpm-monitor test CA")
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(until)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    _write_key(out / "ca.key", ca_key)
    (out / "ca.pem").write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    written = {"ca": out / "ca.pem"}

    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(name))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(_san(hosts), critical=False)
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        _write_key(out / f"{name}.key", key)
        (out / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written[name] = out / f"{name}.pem"
    return written
