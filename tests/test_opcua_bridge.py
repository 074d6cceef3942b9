"""``mpm bridge opcua`` against a real asyncua server in another process, over TCP.

The bridge and the server are real processes; the test reads what the bridge puts on
Zenoh through its own loopback session. The server writes ``start + step k`` at write
``k``, so every published value says which write it came from: bad and uncertain
writes must never appear, and a held value repeated across the server's outage (an
invented sample) shows as a repeated value.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from monitor.operations.keys import trust_for
from monitor.wire.payload import decode_model, decode_sample
from monitor.wire.signing import unseal
from monitor.wire.transport import keys, open_session
from tests.zenoh_helpers import free_endpoint, peer, wait_for

pytest.importorskip("asyncua")

SERVER = Path(__file__).with_name("opcua_server.py")
TAGS = ["Y0", "Y1", "U0", "U1", "Y0_SP", "Y1_SP"]
STEP = 1e-3
BAD_EVERY = 3
SAMPLE_S = 0.5


def free_opcua_port() -> int:
    """A free port of 48400-48499, searched from a per-process start (xdist workers differ)."""
    first = os.getpid() % 100
    for port in (48400 + (first + n) % 100 for n in range(100)):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free port in 48400-48499")


class Process:
    """A child process whose stdout lines are collected by a thread."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def events(self) -> list[dict[str, Any]]:
        return [json.loads(x) for x in self.lines if x.startswith("{")]

    def wait_line(self, start: str, timeout: float = 30.0) -> None:
        """Wait for a line starting with ``start``; fail at once if the process ended."""

        def seen() -> bool:
            if any(x.startswith(start) for x in self.lines):
                return True
            if self.proc.poll() is not None:
                raise AssertionError(
                    f"{self.proc.args} exited {self.proc.returncode}: {self.lines}"
                )
            return False

        wait_for(seen, timeout, start)

    def end(self, sig: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        self.proc.wait(timeout=30)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def start_server(port: int) -> Process:
    server = Process(
        str(SERVER),
        "--port",
        str(port),
        "--tags",
        ",".join(TAGS),
        "--step",
        str(STEP),
        "--period",
        "0.1",
        "--bad-every",
        str(BAD_EVERY),
    )
    server.wait_line("READY")
    return server


def model_file(path: Path) -> Path:
    def sig(name: str, centre: str) -> dict[str, Any]:
        return {"name": name, "unit": "%", centre: 50.0, "min": -1e3, "max": 1e3}

    doc = {
        "format": "mpm-model",
        "format_version": 1,
        "plant": "p22",
        "sample_time_s": SAMPLE_S,
        "time_unit": "s",
        "cvs": [sig("Y0", "y0"), sig("Y1", "y0")],
        "mvs": [sig("U0", "u0"), sig("U1", "u0")],
        "elements": {
            f"g{i}{j}": {"gain": 1.0, "time_constant": 5.0, "delay": 0.5}
            for i in (1, 2)
            for j in (1, 2)
        },
    }
    path.write_text(json.dumps(doc))
    return path


def site_file(tmp: Path, port: int, endpoint: str) -> Path:
    model_file(tmp / "model.json")
    tags = "".join(
        f'[[tag]]\nnode = "ns=2;s=plant.{t}"\nsignal = "{t}"\n'
        + ("scale = 2.0\noffset = 1.0\n" if t == "U0" else "")
        for t in TAGS
    )
    text = (
        '[plant]\nname = "p22"\nmodel = "model.json"\nmax_hold_s = 60.0\n'
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{port}/mpm/"\npublishing_interval_ms = 100\n'
        f"queue_size = 10\n{tags}"
        f'[zenoh]\nlisten = ["{endpoint}"]\n'
    )
    (tmp / "site.toml").write_text(text)
    return tmp / "site.toml"


def write_index(value: float, start: float, scale: float = 1.0, offset: float = 0.0) -> int:
    k = ((value - offset) / scale - start) / STEP
    assert abs(k - round(k)) < 1e-6, f"{value} is not a value the server wrote"
    return round(k)


def test_bridge_publishes_the_grid_drops_bad_quality_and_invents_nothing_across_a_restart(
    tmp_path: Path,
) -> None:
    port = free_opcua_port()
    endpoint = free_endpoint()
    server = start_server(port)
    bridge = Process(
        "-m", "monitor.cli", "bridge", "opcua", "--config", str(site_file(tmp_path, port, endpoint))
    )
    samples: dict[str, list[tuple[int, float, float]]] = {t: [] for t in TAGS}
    k = keys("mpm", "p22")
    try:
        bridge.wait_line('{"event": "ready"')
        with open_session(peer(connect=endpoint)) as session:

            def on_sample(s: zenoh.Sample) -> None:
                kind, name = str(s.key_expr).split("/")[-2:]
                name += "_SP" if kind == "sp" else ""
                got = decode_sample(s.payload.to_bytes())
                samples[name].append((got.seq, got.t_h, got.value))

            session.declare_subscriber(f"{k.root}/*/*", on_sample)
            wait_for(lambda: len(samples["Y0"]) >= 8, 30, "8 grid points before the outage")
            reply = next(iter(session.get(k.model))).ok.payload.to_bytes()
            opened = unseal("model", reply, trust_for(peer()))
            model = decode_model(opened.body)
            alive = list(session.liveliness().get(k.alive_controller))
            server.end(signal.SIGKILL)
            before = len(samples["Y0"])
            time.sleep(2.0)  # the outage (not an assertion)
            server = start_server(port)
            wait_for(
                lambda: len(samples["Y0"]) >= before + 8, 30, "8 grid points after the restart"
            )
        bridge.end()
        ready, stopped = bridge.events()[0], bridge.events()[-1]
    finally:
        server.end(signal.SIGKILL)
        bridge.end(signal.SIGKILL)

    assert model.cvs == ["Y0", "Y1"] and model.mvs == ["U0", "U1"]
    assert model.sample_time_h == SAMPLE_S / 3600 and model.plant == "p22"
    assert len(alive) == 1 and opened.key_id == ready["controller_key"]
    assert stopped["event"] == "stopped" and stopped["outages"] >= 1
    assert stopped["bad"] > 0 and stopped["uncertain"] > 0
    for name, rows in samples.items():
        seqs = [s for s, _, _ in rows]
        assert seqs == sorted(set(seqs)), f"{name}: a grid point published twice"
        assert all(t_h == s * SAMPLE_S / 3600 for s, t_h, _ in rows)
    start = {t: 10.0 * (n + 1) for n, t in enumerate(TAGS)}
    y0 = [write_index(v, start["Y0"]) for _, _, v in samples["Y0"]]
    # Writes k % 3 == 0 are Bad and k % 3 == 1 Uncertain: only k % 3 == 2 may appear.
    assert all(kk % BAD_EVERY == 2 for kk in y0)
    # Engineering scaling: U0 = 2 * raw + 1.
    assert all(write_index(v, start["U0"], 2.0, 1.0) >= 1 for _, _, v in samples["U0"])
    # Nothing held across the outage: a value is never published twice, and the
    # stream has a gap where the server was down, after which writes count from 1 again.
    seqs = [s for s, _, _ in samples["Y0"]]
    restart = next(n for n in range(1, len(y0)) if y0[n] < y0[n - 1])
    for run in (y0[:restart], y0[restart:]):
        assert run == sorted(set(run)), "a value held onto a later grid point"
    assert seqs[restart] - seqs[restart - 1] > 1
