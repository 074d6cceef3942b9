"""A test OPC UA server in its own process: ``python tests/opcua_server.py --port P``.

Serves one Double variable per tag (``ns=<urn:mpm:test>;s=plant.<TAG>``) and writes
``start + step * k`` at write ``k`` (so a client can tell which write a value came
from), at a fixed rate; every ``--bad-every``-th write of the first tag is
BadSensorFailure and the one after it UncertainLastUsableValue. With ``--secure DIR
--trust DIR`` it serves Basic256Sha256 SignAndEncrypt only and accepts only the client
certificates in the trust directory. Prints ``READY`` when serving.

With ``--replay FILE`` (an ``.npz`` of ``names`` and ``rows``, one column per tag, one
row per sample of period ``--sample-s``) it replays a recorded run ``--speed`` times
faster than it ran instead: row ``i`` is written at wall time ``--epoch + i T/speed``
with its source timestamp jittered by up to ``--jitter`` of a (scaled) period, and a
seeded ``--bad`` / ``--uncertain`` fraction of writes carries BadSensorFailure /
UncertainLastUsableValue. A restarted replay server with the same ``--epoch`` resumes
at the row due now (the rows of its outage are never served); ``--not-before`` makes
one started early (its imports done) serve from that wall time on. Before its first row a
tag is BadWaitingForInitialData.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import socket
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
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


async def replay(port: int, args: argparse.Namespace) -> None:
    """Serve the recorded rows of ``args.replay`` in scaled time (see the module docstring)."""
    data = np.load(args.replay)
    names, rows = [str(x) for x in data["names"]], np.asarray(data["rows"], dtype=np.float64)
    period = args.sample_s / args.speed
    rng = np.random.default_rng(args.seed)
    # Per-write draws for the whole run, so a restarted server writes what it would have.
    draw = rng.random(rows.shape)
    jitter = (rng.random(rows.shape[0]) * 2.0 - 1.0) * args.jitter * period
    server = Server()
    await server.init()
    server.set_endpoint(f"opc.tcp://127.0.0.1:{port}/mpm/")
    idx = await server.register_namespace(NAMESPACE)
    folder = await server.nodes.objects.add_folder(ua.NodeId("plant", idx), f"{idx}:plant")
    nodes = []
    waiting = ua.DataValue(
        ua.Variant(None, ua.VariantType.Null),
        StatusCode=ua.StatusCode(ua.StatusCodes.BadWaitingForInitialData),
    )
    for name in names:
        var = await folder.add_variable(
            ua.NodeId(f"plant.{name}", idx), f"{idx}:{name}", 0.0, varianttype=ua.VariantType.Double
        )
        await server.write_attribute_value(var.nodeid, waiting)
        nodes.append(var.nodeid)
    good, bad = ua.StatusCode(ua.StatusCodes.Good), ua.StatusCode(ua.StatusCodes.BadSensorFailure)
    uncertain = ua.StatusCode(ua.StatusCodes.UncertainLastUsableValue)
    await asyncio.sleep(max(0.0, args.not_before - time.time()))
    while True:  # a stand-in started early binds once the server it replaces is gone
        try:
            await server.start()
            break
        except OSError:
            await asyncio.sleep(0.05)
    try:
        first = max(0, int(np.ceil((time.time() - args.epoch) / period)))
        print("READY", idx, first, flush=True)
        for i in range(first, rows.shape[0]):
            due = args.epoch + i * period
            await asyncio.sleep(max(0.0, due - time.time()))
            stamp = datetime.fromtimestamp(due + jitter[i], UTC)
            for j, nid in enumerate(nodes):
                u = draw[i, j]
                code = bad if u < args.bad else uncertain if u < args.bad + args.uncertain else good
                dv = ua.DataValue(
                    ua.Variant(float(rows[i, j]), ua.VariantType.Double),
                    StatusCode=code,
                    SourceTimestamp=stamp,
                    ServerTimestamp=stamp,
                )
                await server.write_attribute_value(nid, dv)
        print("DONE", flush=True)
        await asyncio.Event().wait()
    finally:
        await server.stop()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--tags", default="", help="comma-separated tag names")
    parser.add_argument("--period", type=float, default=0.1)
    parser.add_argument("--step", type=float, default=1e-3)
    parser.add_argument("--bad-every", type=int, default=0)
    parser.add_argument("--secure", type=Path, help="PKI directory: serve Basic256Sha256 only")
    parser.add_argument("--trust", type=Path, help="directory of trusted client certificates")
    parser.add_argument("--replay", type=Path, help=".npz of names and rows to replay")
    parser.add_argument("--sample-s", type=float, default=10.0, help="replayed run's period, s")
    parser.add_argument("--speed", type=float, default=100.0)
    parser.add_argument("--epoch", type=float, default=0.0, help="wall time of row 0, s")
    parser.add_argument("--jitter", type=float, default=0.2, help="fraction of a period")
    parser.add_argument("--bad", type=float, default=0.01)
    parser.add_argument("--uncertain", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--not-before", type=float, default=0.0, help="replay: wall time to start serving, s"
    )
    args = parser.parse_args()
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    if args.replay is not None:
        asyncio.run(replay(args.port, args))
        return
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
