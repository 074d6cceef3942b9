"""How fast ``mpm sim --speed max`` publishes to one subscriber in another process.

The simulator runs as a real process listening on a free loopback port and holds
sample 0 until the subscriber (this process) is matched; the rate is counted from the
first to the last value received, so process start-up is excluded. With reliable,
blocking puts the figure is what a subscriber really takes in, not what was offered.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

import zenoh

from monitor.wire.transport import ZenohSettings, keys, open_session

__all__ = ["sim_publish_rate"]

SIGNALS_PER_SAMPLE = 9


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _wait_ready(proc: subprocess.Popen[str], timeout: float) -> None:
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if sel.select(timeout=max(0.0, end - time.monotonic())):
                line = proc.stdout.readline()
                if not line:
                    break
                if json.loads(line).get("event") == "ready":
                    return
    raise RuntimeError("mpm sim did not report ready")


def _one_run(samples: int, timeout: float) -> float:
    """Plant samples per second received over one run of ``samples`` samples."""
    endpoint = _free_endpoint()
    duration_h = samples * 10.0 / 3600.0
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "monitor.cli", "sim", "gain-g21", "--speed", "max"]
    cmd += ["--duration-h", repr(duration_h), "--listen", endpoint]
    cmd += ["--wait-for-subscribers", "--linger"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env
    )
    try:
        _wait_ready(proc, timeout)
        lock = threading.Lock()
        done = threading.Event()
        stamps: list[float] = []
        want = samples * SIGNALS_PER_SAMPLE

        def on_sample(_sample: zenoh.Sample) -> None:
            now = time.perf_counter()
            with lock:
                if len(stamps) < 2:
                    stamps.append(now)
                else:
                    stamps[1] = now
                count[0] += 1
                if count[0] >= want:
                    done.set()

        count = [0]
        k = keys("mpm", "mill")
        with open_session(ZenohSettings(connect=(endpoint,))) as session:
            sub = session.declare_subscriber(f"{k.root}/*/*", on_sample)
            finished = done.wait(timeout)
            sub.undeclare()
        if not finished or len(stamps) < 2:
            raise RuntimeError(f"received {count[0]} of {want} values")
        return (samples - 1) / (stamps[1] - stamps[0])
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


def sim_publish_rate(
    samples: int = 2000, repeats: int = 3, timeout: float = 60.0
) -> dict[str, Any]:
    """Median plant samples/s (and values/s: nine a sample) over ``repeats`` runs."""
    rates = [_one_run(samples, timeout) for _ in range(repeats)]
    rate = statistics.median(rates)
    return {
        "sim_publish_samples_per_s": rate,
        "sim_publish_values_per_s": rate * SIGNALS_PER_SAMPLE,
        "sim_publish_samples": samples,
        "sim_publish_repeats": repeats,
    }
