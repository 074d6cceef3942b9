"""``mpm certs``: a test CA and certificates that chain, name their identity, stay private."""

from __future__ import annotations

import ipaddress
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from monitor.cli.main import main


def test_certs_command_writes_a_chain(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "certs"
    assert main(["certs", str(out), "--name", "controller.mill", "--name", "approver"]) == 0
    io = capsys.readouterr()
    assert "TEST certificates" in io.err
    assert {line.split("\t")[0] for line in io.out.splitlines()} == {
        "ca",
        "controller.mill",
        "approver",
    }
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for name in ("controller.mill", "approver"):
        cert = x509.load_pem_x509_certificate((out / f"{name}.pem").read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if not signed by the CA
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == name
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert san.get_values_for_type(x509.DNSName) == ["localhost"]
        assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("127.0.0.1")]
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        key_path = out / f"{name}.key"
        assert stat.S_IMODE(key_path.stat().st_mode) == 0o600
        assert isinstance(cert.public_key(), ec.EllipticCurvePublicKey)
    assert stat.S_IMODE((out / "ca.key").stat().st_mode) == 0o600


def test_certs_command_rejects_bad_names(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["certs", str(tmp_path), "--name", "a/b"]) == 2
    assert "certs: invalid certificate names" in capsys.readouterr().err
    assert main(["certs", str(tmp_path), "--days", "0"]) == 2
