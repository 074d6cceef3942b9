"""A flood of made-up plant ids costs the monitor no memory and does not keep a real
plant out (``mpm monitor`` and ``mpm sim`` as real processes, the flood a third one).

Samples under an id whose controller has no liveliness token are counted per reason
and dropped. The test floods 10,000 and 100,000 ids (3 samples each), then starts a
real ``gain-g21`` plant: it is served within 10 s and g21 is proposed. The monitor's
RSS growth over the flood is asserted (at most 50 MB); its CPU in the 10 s after the
flood is measured from ``/proc`` (psutil) and printed (a measurement, not a timed
assertion).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from monitor.demo.json_lines import JsonLines
from monitor.wire.transport import open_session
from tests.live_helpers import hub, reap, start_monitor

FLOOD = r"""
import json, sys, time, zenoh
from monitor.wire import payload as pl
from monitor.wire.transport import ZenohSettings, open_session
endpoint, n = sys.argv[1], int(sys.argv[2])
T = 10.0 / 3600.0
payloads = [pl.encode_sample(q, q * T, 0.45) for q in range(3)]
block = zenoh.CongestionControl.BLOCK
with open_session(ZenohSettings(connect=(endpoint,))) as s:
    probe = s.declare_publisher("mpm/fake0/cv/LOAD", congestion_control=block)
    end = time.monotonic() + 20
    while not probe.matching_status.matching:  # the monitor's subscriber is known here
        assert time.monotonic() < end, "the monitor never matched"
        time.sleep(0.01)
    t0 = time.monotonic()
    for i in range(n):
        key = f"mpm/fake{i}/cv/LOAD"
        for p in payloads:
            s.put(key, p, congestion_control=block)
    print(json.dumps({"sent": 3 * n, "seconds": time.monotonic() - t0}), flush=True)
"""


SIM = [sys.executable, "-m", "monitor.cli", "sim", "gain-g21", "--speed", "3000"]
SIM += ["--duration-h", "3", "--linger"]


def _cpu_s(p: psutil.Process) -> float:
    t = p.cpu_times()
    return float(t.user + t.system)


@pytest.mark.parametrize("ids", [10_000, 100_000])
def test_a_flood_of_plant_ids_leaves_a_real_plant_served(tmp_path: Path, ids: int) -> None:
    from tests.zenoh_helpers import free_endpoint

    endpoint = free_endpoint()
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    sim = None
    with open_session(hub(endpoint)):
        mon, lines = start_monitor(tmp_path, endpoint)
        try:
            me = psutil.Process(mon.pid)
            time.sleep(1.0)  # let start-up settle before the baseline
            rss0 = me.memory_info().rss
            flood = subprocess.run(
                [sys.executable, "-c", FLOOD, endpoint, str(ids)],
                capture_output=True,
                text=True,
                timeout=600,
                env=env,
            )
            sent = json.loads(flood.stdout)
            assert sent["sent"] == 3 * ids, flood.stderr
            counted = lines.wait(
                lambda i: i.get("event") == "unadmitted" and i["dropped_total"] >= 3 * ids,
                timeout=120,
            )
            assert counted["dropped"]["no_controller"] == 3 * ids  # every one, by reason
            assert len(counted["recent_ids"]) <= 16
            rss1 = me.memory_info().rss
            cpu = []  # share of one core, per second, in the 10 s after the flood
            last, t_last = _cpu_s(me), time.monotonic()
            for _ in range(10):
                time.sleep(1.0)
                now, t_now = _cpu_s(me), time.monotonic()
                cpu.append((now - last) / (t_now - t_last))
                last, t_last = now, t_now
            sim = subprocess.Popen(
                [*SIM, "--connect", endpoint],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
                env=env,
            )
            assert sim.stdout is not None
            JsonLines(sim.stdout).wait(lambda i: i.get("event") == "ready", timeout=60)
            started = time.monotonic()
            lines.wait(lambda i: i.get("event") == "plant" and i["plant"] == "mill", timeout=10)
            served_s = time.monotonic() - started
            proposal = lines.wait(
                lambda i: i.get("event") == "proposal" and i["plant"] == "mill", timeout=120
            )
        finally:
            if sim is not None:
                reap(sim)
            reap(mon)
    growth_mb = (rss1 - rss0) / 2**20
    print(
        f"{ids} ids x 3 samples: flood took {sent['seconds']:.1f} s; monitor RSS "
        f"{rss0 / 2**20:.1f} -> {rss1 / 2**20:.1f} MB (+{growth_mb:.1f}); CPU after the "
        f"flood, share of a core per second: {[round(c, 3) for c in cpu]}; real plant "
        f"served {served_s:.2f} s after its sim was ready"
    )
    assert proposal["flagged"] == ["g21"]
    assert growth_mb <= 50.0
