"""Benchmark: OPC UA tag updates per second through ``mpm bridge opcua``.

``python tests/bench_opcua_bridge.py [--seconds 20] [--period 0]`` starts the test
server (tests/opcua_server.py) with the 18 tags of a 6x6 model (CVs, MVs and
set-points) writing as fast as it can (``--period 0``), and the bridge subscribed with
a 100 ms publishing interval and a queue of 1000 per item, so every write is
delivered. It prints the bridge's good notifications per second (from its ``stopped``
counts), the server's write rate, and both processes' CPU time.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from tests.zenoh_helpers import free_endpoint  # noqa: E402

N = 6


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--period", type=float, default=0.0)
    parser.add_argument("--port", type=int, default=48490)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="mpm-bench-bridge-"))
    sig = lambda name, c: {"name": name, "unit": "", c: 0.0, "min": -1e9, "max": 1e9}  # noqa: E731
    cvs, mvs = [f"Y{i}" for i in range(N)], [f"U{j}" for j in range(N)]
    doc = {
        "format": "mpm-model",
        "format_version": 1,
        "plant": "bench",
        "sample_time_s": 1.0,
        "time_unit": "s",
        "cvs": [sig(c, "y0") for c in cvs],
        "mvs": [sig(m, "u0") for m in mvs],
        "elements": {f"g{i + 1}{j + 1}": {"k": 1.0, "a": 1.0} for i in range(N) for j in range(N)},
    }
    (tmp / "model.json").write_text(json.dumps(doc))
    tags = [*cvs, *mvs, *(f"{c}_SP" for c in cvs)]
    site = '[plant]\nname = "bench"\nmodel = "model.json"\n'
    site += f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{args.port}/mpm/"\n'
    site += "publishing_interval_ms = 100\nqueue_size = 1000\n"
    site += "".join(f'[[tag]]\nnode = "ns=2;s=plant.{t}"\nsignal = "{t}"\n' for t in tags)
    site += f'[zenoh]\nlisten = ["{free_endpoint()}"]\n'
    (tmp / "site.toml").write_text(site)
    server = subprocess.Popen(
        [
            sys.executable,
            str(HERE / "opcua_server.py"),
            "--port",
            str(args.port),
            "--tags",
            ",".join(tags),
            "--period",
            str(args.period),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert server.stdout is not None
    server.stdout.readline()  # READY
    bridge = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "monitor.cli",
            "bridge",
            "opcua",
            "--config",
            str(tmp / "site.toml"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert bridge.stdout is not None
    arrived: list[tuple[float, dict[str, object]]] = []

    def read() -> None:
        assert bridge.stdout is not None
        for line in bridge.stdout:
            if line.startswith("{"):
                arrived.append((time.monotonic(), json.loads(line)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    while not any(e["event"] == "opcua_connected" for _, e in arrived):
        time.sleep(0.05)
    t0 = next(t for t, e in arrived if e["event"] == "opcua_connected")
    cpu0 = (cpu_s(bridge.pid), cpu_s(server.pid))
    time.sleep(args.seconds)
    cpu1 = (cpu_s(bridge.pid), cpu_s(server.pid))
    t1 = time.monotonic()
    bridge.send_signal(signal.SIGTERM)
    bridge.wait()
    reader.join(5)
    server.kill()
    server.wait()
    stopped = arrived[-1][1]
    wall = t1 - t0
    good = float(stopped["good"])  # type: ignore[arg-type]
    print(
        json.dumps(
            {
                "tags": len(tags),
                "updates": good,
                "seconds": round(wall, 2),
                "updates_per_s": round(good / wall),
                "published": stopped.get("published"),
                "bridge_cpu": round((cpu1[0] - cpu0[0]) / args.seconds, 2),
                "server_cpu": round((cpu1[1] - cpu0[1]) / args.seconds, 2),
                "loadavg_1min": os.getloadavg()[0],
            }
        )
    )


if __name__ == "__main__":
    main()
