"""The scaled-time check of ``mpm bench --live-only``: does one monitor keep up with
the load of 5,000 plants?

``n`` plants at ``s`` plant seconds per wall second load the monitor like ``n * s``
real-time plants at 10 s sampling (``[monitor] check_interval_h`` and
``max_interval_h`` at 10 minutes: every plant's excited window is analysed every 10
plant-minutes). The daemon runs in this process with its analysis worker processes;
while the publisher plays the rows, the analysis backlog (handed over, not finished)
is sampled twice a second. Measured, not estimated:

* ``backlog_growth``: the least-squares slope of the backlog over the second half of
  the run times that half's length (analyses; the first half holds the start-up burst
  of the backfilled windows); the backlog is bounded when that growth and the backlog
  at the end are each at most one analysis per plant;
* ``ingest_drop_free``: every value put was taken into a ring and none was dropped;
* ``latency_ms_p99``: put (the publisher's Zenoh timestamp) to window write, every
  value;
* ``analyses_per_s`` beside ``analyses_due_per_s`` (what the load asks for);
* ``kept_up``: all three targets met (backlog bounded, drop-free, p99 at most 50 ms).

The estimate it checks (workers times 600 s over the median analysis time) is given
beside it, and memory per plant is the multi-plant run's.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from monitor.config import Config

__all__ = ["scaled_check", "scaled_line"]

LATENCY_TARGET_MS = 50.0
SAMPLE_EVERY_S = 0.5


def _worker_rss_mb(pids: list[int]) -> float:
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += float(line.split()[1]) / 1024.0
        except OSError:
            continue
    return total


def _growth(samples: list[tuple[float, int]]) -> tuple[float, float]:
    """Backlog slope (analyses/s) over the second half of ``samples`` and the growth it
    makes over that half (analyses)."""
    half = samples[len(samples) // 2 :]
    if len(half) < 2:
        return 0.0, 0.0
    t = np.array([s[0] for s in half])
    b = np.array([s[1] for s in half], dtype=float)
    slope = float(np.polyfit(t - t[0], b, 1)[0])
    return slope, slope * float(t[-1] - t[0])


def scaled_check(
    config: Config,
    *,
    equivalent: int = 5_000,
    plants: int = 20,
    rows: int = 1800,
    timeout: float = 120.0,
) -> dict[str, Any]:
    """Serve ``plants`` at ``equivalent / plants`` plant s per wall s; what was measured.

    ``config`` should analyse every 10 plant-minutes (see :func:`live_bench`).
    """
    from monitor.bench.served import HISTORY_ROWS, REAL_T_S, _served

    speed = equivalent / plants
    live_rows = rows - HISTORY_ROWS
    wall_s = live_rows * REAL_T_S / speed
    samples: list[tuple[float, int]] = []
    with _served(
        config, plants=plants, rows=rows, speed=speed, latency_every=1, timeout=timeout
    ) as (daemon, pub):
        stop = threading.Event()
        t0 = time.monotonic()

        def sample() -> None:
            while not stop.wait(SAMPLE_EVERY_S):
                samples.append((time.monotonic() - t0, len(daemon.sealing.running)))

        sampler = threading.Thread(target=sample, name="mpm-bench-backlog", daemon=True)
        sampler.start()
        start_analyses = len(daemon.analysis_s)
        try:
            done = pub.wait(lambda i: i.get("event") == "done", wall_s + timeout, "the run's end")
            expected = int(done["published"])
            daemon.timed.target = expected
            daemon.timed.reached.wait(timeout)
        finally:
            stop.set()
            sampler.join(2.0)
        elapsed = time.monotonic() - t0
        backlog_end = len(daemon.sealing.running)
        analyses = len(daemon.analysis_s) - start_analyses
        dropped: dict[str, int] = {}
        for p in daemon.plants.values():
            for reason, k in p.health()["dropped"].items():
                dropped[reason] = dropped.get(reason, 0) + k
        counters = daemon.sealing.worker.counters()
        workers = int(counters.get("workers", 1))
        worker_rss = _worker_rss_mb(list(counters.get("worker_pids", [])))
        lat = np.asarray(daemon.timed.latencies) * 1e3
        times = list(daemon.analysis_s)
    slope, growth = _growth(samples)
    bounded = growth <= plants and backlog_end <= plants
    drop_free = daemon.timed.count >= expected and not any(dropped.values())
    p99 = float(np.percentile(lat, 99)) if lat.size else None
    median_s = float(np.median(times)) if times else None
    return {
        "equivalent_plants": equivalent,
        "plants": plants,
        "speed": speed,
        "wall_s": elapsed,
        "analysis_workers": workers,
        "analyses": analyses,
        "analyses_per_s": analyses / max(elapsed, 1e-9),
        "analyses_due_per_s": equivalent / 600.0,
        "analysis_s_median": median_s,
        "backlog_samples": [b for _, b in samples],
        "backlog_max": max((b for _, b in samples), default=0),
        "backlog_at_end": backlog_end,
        "backlog_slope_per_s": slope,
        "backlog_growth": growth,
        "backlog_bounded": bounded,
        "values_published": expected,
        "values_ingested": daemon.timed.count,
        "dropped": {r: k for r, k in dropped.items() if k},
        "ingest_drop_free": drop_free,
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_ms_p99": p99,
        "latency_values": int(lat.size),
        "latency_ok": p99 is not None and p99 <= LATENCY_TARGET_MS,
        "worker_rss_mb": worker_rss,
        "estimate_plants": int(workers * 600.0 / median_s) if median_s else None,
        "kept_up": bool(bounded and drop_free and p99 is not None and p99 <= LATENCY_TARGET_MS),
        "worker_faults": {
            k: counters[k]
            for k in ("workers_lost", "analyses_retried", "analyses_failed")
            if k in counters
        },
    }


def scaled_line(c: dict[str, Any]) -> str:
    """The scaled-time check in one line: measured, with the estimate beside it."""
    p99 = "-" if c["latency_ms_p99"] is None else f"{c['latency_ms_p99']:.1f}"
    return (
        f"load of {c['equivalent_plants']} plants ({c['plants']} at {c['speed']:.0f}x, "
        f"{c['analysis_workers']} analysis workers): "
        f"{'KEPT UP' if c['kept_up'] else 'FELL BEHIND'}; analyses {c['analyses_per_s']:.2f}/s "
        f"of {c['analyses_due_per_s']:.2f}/s due, backlog max {c['backlog_max']}, "
        f"end {c['backlog_at_end']}, growth {c['backlog_growth']:.0f} "
        f"({'bounded' if c['backlog_bounded'] else 'growing'}); ingest "
        f"{'drop-free' if c['ingest_drop_free'] else 'DROPPED'}; latency p99 {p99} ms; "
        f"{c['rss_mb_per_plant']:.2f} MB per plant; estimate {c['estimate_plants']} plants "
        f"({c['estimate_one_thread']} on one thread)"
    )
