"""A test OPC UA server in its own process: ``python tests/opcua_server.py --port P``.

Serves one Double variable per tag (``ns=<urn:mpm:test>;s=plant.<TAG>``) and writes
``start + step * k`` at write ``k`` (so a client can tell which write a value came
from), at a fixed rate; every ``--bad-every``-th write of the first tag is
BadSensorFailure and the one after it UncertainLastUsableValue. With ``--secure DIR
--trust DIR`` it serves Basic256Sha256 SignAndEncrypt only and accepts only the client
certificates in the trust directory. Prints ``READY`` when serving.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import socket
import time
from datetime import UTC, datetime
from pathlib import Path

from asyncua import Server, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from cryptography.x509.oid import ExtendedKeyUsageOID

NAMESPACE = "urn:mpm:test"


async def secure(server: Server, pki: Path, trust: Path) -> None:
    """Basic256Sha256 SignAndEncrypt only, trusting the client certificates in ``trust``."""
    await server.set_application_uri("urn:mpm:test-plant")
    await setup_self_signed_certificate(
        pki / "server-key.pem",
        pki / "server-cert.der",
        "urn:mpm:test-plant",
        socket.gethostname(),
        [ExtendedKeyUsageOID.SERVER_AUTH],
        {"commonName": "mpm test plant"},
    )
    await server.load_certificate(str(pki / "server-cert.der"))
    await server.load_private_key(str(pki / "server-key.pem"))
    server.set_security_policy([ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt])
    store = TrustStore([trust], [])
    await store.load()
    options = (
        CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_CLIENT
    )
    server.set_certificate_validator(CertificateValidator(options, trust_store=store))


async def serve(
    port: int,
    tags: list[str],
    period: float,
    step: float,
    bad_every: int,
    pki: Path | None = None,
    trust: Path | None = None,
) -> None:
    server = Server()
    await server.init()
    server.set_endpoint(f"opc.tcp://127.0.0.1:{port}/mpm/")
    if pki is not None and trust is not None:
        await secure(server, pki, trust)
    idx = await server.register_namespace(NAMESPACE)
    folder = await server.nodes.objects.add_folder(ua.NodeId("plant", idx), f"{idx}:plant")
    nodes = []
    for n, name in enumerate(tags):
        start = 10.0 * (n + 1)
        var = await folder.add_variable(
            ua.NodeId(f"plant.{name}", idx),
            f"{idx}:{name}",
            start,
            varianttype=ua.VariantType.Double,
        )
        nodes.append((var.nodeid, start))
    async with server:
        print("READY", idx, flush=True)
        k, due = 0, time.monotonic()
        while True:
            k += 1
            now = datetime.now(UTC)
            for j, (nid, start) in enumerate(nodes):
                code = ua.StatusCodes.Good
                if bad_every and j == 0 and k % bad_every == 0:
                    code = ua.StatusCodes.BadSensorFailure
                elif bad_every and j == 0 and k % bad_every == 1 and k > 1:
                    code = ua.StatusCodes.UncertainLastUsableValue
                value = ua.Variant(start + step * k, ua.VariantType.Double)
                dv = ua.DataValue(
                    value, StatusCode=ua.StatusCode(code), SourceTimestamp=now, ServerTimestamp=now
                )
                await server.write_attribute_value(nid, dv)
            due += period
            await asyncio.sleep(max(0.0, due - time.monotonic()))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--tags", required=True, help="comma-separated tag names")
    parser.add_argument("--period", type=float, default=0.1)
    parser.add_argument("--step", type=float, default=1e-3)
    parser.add_argument("--bad-every", type=int, default=0)
    parser.add_argument("--secure", type=Path, help="PKI directory: serve Basic256Sha256 only")
    parser.add_argument("--trust", type=Path, help="directory of trusted client certificates")
    args = parser.parse_args()
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    asyncio.run(
        serve(
            args.port,
            args.tags.split(","),
            args.period,
            args.step,
            args.bad_every,
            args.secure,
            args.trust,
        )
    )


if __name__ == "__main__":
    main()
