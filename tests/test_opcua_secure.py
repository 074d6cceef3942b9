"""``mpm bridge opcua`` over a Basic256Sha256 SignAndEncrypt channel, real server process.

The server accepts only the client certificates in its trust directory: the bridge with
the trusted certificate publishes samples; the bridge with another certificate is
refused, says why on its event stream, keeps retrying and publishes nothing.
"""

from __future__ import annotations

import asyncio
import shutil
import socket
from pathlib import Path
from typing import Any

import pytest

from monitor.wire.payload import decode_sample
from monitor.wire.transport import keys, open_session
from tests.test_opcua_bridge import Process, free_opcua_port, model_file
from tests.zenoh_helpers import free_endpoint, peer, wait_for

pytest.importorskip("asyncua")

SERVER = Path(__file__).with_name("opcua_server.py")
TAGS = ["Y0", "Y1", "U0", "U1", "Y0_SP", "Y1_SP"]


def client_certificate(directory: Path) -> tuple[Path, Path]:
    from asyncua.crypto.cert_gen import setup_self_signed_certificate
    from cryptography.x509.oid import ExtendedKeyUsageOID

    directory.mkdir(parents=True)
    key, cert = directory / "key.pem", directory / "cert.der"
    asyncio.run(
        setup_self_signed_certificate(
            key,
            cert,
            "urn:mpm:bridge",
            socket.gethostname(),
            [ExtendedKeyUsageOID.CLIENT_AUTH],
            {"commonName": "mpm bridge"},
        )
    )
    return cert, key


def secure_site(tmp: Path, port: int, endpoint: str, cert: Path, key: Path) -> Path:
    model_file(tmp / "model.json")
    tags = "".join(f'[[tag]]\nnode = "ns=2;s=plant.{t}"\nsignal = "{t}"\n' for t in TAGS)
    (tmp / "site.toml").write_text(
        '[plant]\nname = "p22"\nmodel = "model.json"\n'
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{port}/mpm/"\n'
        'security = "Basic256Sha256,SignAndEncrypt"\n'
        f'certificate = "{cert}"\nprivate_key = "{key}"\n'
        f'publishing_interval_ms = 100\n{tags}[zenoh]\nlisten = ["{endpoint}"]\n'
    )
    return tmp / "site.toml"


def run_bridge(
    site_dir: Path, port: int, cert: Path, key: Path, until: str
) -> tuple[list[dict[str, Any]], list[float]]:
    """Run a bridge until ``until`` (``samples`` or ``refusal``); its events and Y0 values."""
    site_dir.mkdir()
    endpoint = free_endpoint()
    bridge = Process(
        "-m",
        "monitor.cli",
        "bridge",
        "opcua",
        "--config",
        str(secure_site(site_dir, port, endpoint, cert, key)),
    )
    got: list[float] = []
    try:
        bridge.wait_line('{"event": "ready"')
        with open_session(peer(connect=endpoint)) as session:
            session.declare_subscriber(
                keys("mpm", "p22").cv("Y0"),
                lambda s: got.append(decode_sample(s.payload.to_bytes()).value),
            )
            if until == "samples":
                wait_for(lambda: len(got) >= 3, 30, "samples over the secure channel")
            else:
                refused = lambda: any(e["event"] == "opcua_unreachable" for e in bridge.events())  # noqa: E731
                wait_for(refused, 30, "the refusal")
    finally:
        bridge.end()
    return bridge.events(), got


def test_trusted_certificate_streams_and_an_untrusted_one_is_refused(tmp_path: Path) -> None:
    trusted = client_certificate(tmp_path / "trusted-client")
    stranger = client_certificate(tmp_path / "other-client")
    (tmp_path / "server-trust").mkdir()
    shutil.copy(trusted[0], tmp_path / "server-trust" / "bridge.der")
    port = free_opcua_port()
    (tmp_path / "server-pki").mkdir()
    server = Process(
        str(SERVER),
        "--port",
        str(port),
        "--tags",
        ",".join(TAGS),
        "--secure",
        str(tmp_path / "server-pki"),
        "--trust",
        str(tmp_path / "server-trust"),
    )
    try:
        server.wait_line("READY")
        good, _ = run_bridge(tmp_path / "good", port, *trusted, until="samples")
        bad, got = run_bridge(tmp_path / "bad", port, *stranger, until="refusal")
    finally:
        server.end()
    connected = [e for e in good if e["event"] == "opcua_connected"]
    assert connected[0]["security"] == "Basic256Sha256,SignAndEncrypt"
    refusal = next(e for e in bad if e["event"] == "opcua_unreachable")
    assert "Untrusted" in refusal["reason"], refusal
    assert got == [] and not any(e["event"] == "opcua_connected" for e in bad)
