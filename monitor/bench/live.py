"""``mpm bench --live-only``: the monitor daemon's figures, and many plants over Zenoh.

The top-level figures (``ingest_samples_per_s``, ``latency_ms_p50/p99``,
``plants_served``, ``rss_mb_per_plant``) are :mod:`monitor.bench.daemon`'s,
the same as in ``mpm bench``. ``multi_plant`` adds runs of the real
:class:`~monitor.runtime.daemon.Daemon` in this process fed over Zenoh on loopback by
a separate publisher process (:mod:`monitor.bench.live_publisher`: the study's
``gain-g21`` run on N plants, each discovered and backfilled from its history like
a plant of ``mpm sim``); a thin subclass only counts what the ingest callback handled:

* ``ingest_samples_per_s_at_rest``: values (one put each; nine make a plant sample)
  ingested per second from 60 plants at rest (no analysis due), the publisher sending
  as fast as the monitor takes them (reliable, blocking); ``..._while_analysing``: 20
  plants after their set-point move, analysed meanwhile; ``ingest_path_us_per_value``:
  the daemon's decode-and-window-write path alone, without Zenoh.
* ``plants_served_scaled``, scaled time: n plants at ``s`` plant seconds per wall
  second load the monitor like ``n * s`` real-time plants (10 s sampling; ``[monitor]
  check_interval_h`` and ``max_interval_h`` at 10 minutes, so every plant's excited
  window is analysed every 10 plant-minutes). The first load tried is the
  ``plants_served`` estimate; a run keeps up when at its end at most one analysis per
  plant is still queued; the load is doubled after a run that kept up and halved
  after one that did not, three runs at most. What speed does not scale is memory.
* ``latency_ms_p50/p99`` (under ``multi_plant``): publisher put (its Zenoh timestamp,
  same host clock) to the value written into the plant's window, every value of the
  scaled-time runs that kept up, while analyses run; the median over those runs of
  each run's percentile (every run's own figures are in ``plants_served_runs``).
* ``rss_mb_per_plant_over_zenoh``: resident memory growth of this process per plant
  served over Zenoh (windows allocated, history backfilled), from 200 plants.
* ``scaled_check``: the measured check of the load of 5,000 plants
  (:mod:`monitor.bench.scaled`), with the memory per plant above beside it;
  ``members``: three monitors sharing the load of 10,000 plants, one SIGKILLed midway
  (:mod:`monitor.bench.members`).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from monitor.bench.served import HISTORY_ROWS, REAL_T_S, _served
from monitor.config import Config
from monitor.demo.children import ChildError
from monitor.runtime.pool import default_workers
from sim.model_messages import model_message_from_matrix

__all__ = ["LIVE_STAGES", "live_bench", "live_lines"]

LIVE_STAGES = 6
"""Progress stages :func:`live_bench` reports."""

SIGNALS = 9
ANALYSIS_PERIOD_S = 600.0


def _rss_mb() -> float:
    """Resident set size of this process (MB), from /proc (Linux) or getrusage."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _ingest(
    config: Config, plants: int, rows: int, timeout: float, history_rows: int = HISTORY_ROWS
) -> dict[str, Any]:
    with _served(config, plants=plants, rows=rows, timeout=timeout, history_rows=history_rows) as (
        daemon,
        pub,
    ):
        done = pub.wait(lambda i: i.get("event") == "done", timeout, "the end of the blast")
        expected = int(done["published"])
        daemon.timed.target = expected
        if not daemon.timed.reached.wait(timeout):
            raise ChildError(
                f"bench: the daemon ingested {daemon.timed.count} of {expected} values"
            )
        accepted = sum(p.streams.accepted for p in daemon.plants.values() if p.streams is not None)
        dropped: dict[str, int] = {}
        for p in daemon.plants.values():
            for reason, k in p.health()["dropped"].items():
                dropped[reason] = dropped.get(reason, 0) + k
        rate = (daemon.timed.count - 1) / max(daemon.timed.last - daemon.timed.first, 1e-9)
        return {
            "values": expected,
            "rate": rate,
            "accepted": accepted,
            "dropped": {r: k for r, k in dropped.items() if k},
            "publisher_s": done["seconds"],
            "analyses_during": len(daemon.analysis_s),
            "analysis_s": list(daemon.analysis_s),
        }


def _paced(config: Config, plants: int, speed: float, wall_s: float, timeout: float) -> dict:
    """``plants`` at ``speed`` for ``wall_s``: latencies, analyses, backlog at the end."""
    rows = HISTORY_ROWS + max(1, round(wall_s * speed / REAL_T_S))
    with _served(
        config, plants=plants, rows=rows, speed=speed, latency_every=1, timeout=timeout
    ) as (daemon, pub):
        start_analyses = len(daemon.analysis_s)
        pub.wait(lambda i: i.get("event") == "done", wall_s + timeout, "the end of the run")
        backlog = len(daemon.sealing.running)
        lat = np.asarray(daemon.timed.latencies) * 1e3
        return {
            "plants": plants,
            "speed": speed,
            "equivalent_plants": plants * speed,
            "wall_s": wall_s,
            "analyses": len(daemon.analysis_s) - start_analyses,
            "analysis_s": list(daemon.analysis_s),
            "backlog_at_end": backlog,
            "kept_up": backlog <= plants,
            "latency_ms_p50": float(np.percentile(lat, 50)) if lat.size else None,
            "latency_ms_p99": float(np.percentile(lat, 99)) if lat.size else None,
            "latency_values": int(lat.size),
        }


def _ingest_path_us(n_rows: int = 5000) -> float:
    """Microseconds per value of the daemon's decode-and-write path alone (no Zenoh)."""
    from monitor.config import load_config
    from monitor.runtime.plant import LivePlant
    from monitor.runtime.streams import signal_names
    from monitor.wire import payload as pl
    from sim.model import CV_NAMES, MV_NAMES, paper_model
    from sim.operating_point import PAPER_OPERATING_POINT

    model = model_message_from_matrix(paper_model(), PAPER_OPERATING_POINT, plant="x")
    plant = LivePlant("x", load_config().monitor)
    plant.build(model, None, 0)
    plant.backfilling = False
    sigs = signal_names(MV_NAMES, CV_NAMES)
    T = model.sample_time_h
    values = [(s, pl.encode_sample(n, n * T, 0.5)) for n in range(n_rows) for s in sigs]
    t0 = time.perf_counter()
    for i, (sig, payload) in enumerate(values):
        plant.ingest(sig, payload, None)
        if i % 900 == 0:
            with plant.lock:
                assert plant.streams is not None
                plant.streams.seal()
    return (time.perf_counter() - t0) / len(values) * 1e6


def _memory(config: Config, plants: int, timeout: float) -> float:
    base: list[float] = []
    with _served(
        config, plants=plants, rows=HISTORY_ROWS + 1, timeout=timeout,
        before_daemon=lambda: base.append(_rss_mb()),
    ) as (daemon, pub):  # fmt: skip
        pub.wait(lambda i: i.get("event") == "done", timeout, "the end of the run")
        ready = sum(1 for p in daemon.plants.values() if p.ready)
        return (_rss_mb() - base[0]) / max(ready, 1)


def live_bench(
    config: Config,
    *,
    quick: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """``mpm bench --live-only``: the daemon's figures and the multi-plant runs.

    The top-level keys are :func:`monitor.bench.daemon.monitor_bench`'s (as in
    ``mpm bench``); ``multi_plant`` adds this module's runs (see the module docstring),
    among them the scaled-time check of ``plants_served``. ``quick`` runs tiny sizes
    (a test of the keys, not a measurement).
    """
    from monitor.bench.daemon import monitor_bench

    tell = progress or (lambda _stage: None)
    base = monitor_bench(config, samples=2_000) if quick else monitor_bench(config)
    tell(f"single-plant figures: {base['ingest_samples_per_s']:.0f} values/s")
    cadence = 1.0 / 6.0
    workers = config.monitor.analysis_workers or default_workers()  # the pool, measured
    cfg = replace(
        config,
        monitor=replace(
            config.monitor,
            check_interval_h=cadence,
            max_interval_h=cadence,
            analysis_workers=workers,
        ),
    )
    timeout = 120.0
    # At rest (the rows before the 1 h move: no analysis is due), then with analyses.
    rest = _ingest(cfg, 2 if quick else 60, 350, timeout, history_rows=0)
    ingest = _ingest(cfg, 2 if quick else 20, 700 if quick else 1800, timeout)
    tell(f"ingest, many plants: {rest['rate']:.0f} values/s, {ingest['rate']:.0f} analysing")
    candidate = max(1, int(base["plants_served"]))
    n, wall = (2, 3.0) if quick else (8, 20.0)
    tries: list[dict[str, Any]] = []
    for _ in range(1 if quick else 3):
        speed = max(candidate / n, 1.0)
        run = _paced(cfg, n, speed, wall, timeout)
        before = list(tries)
        tries.append({k: v for k, v in run.items() if k != "analysis_s"})
        if run["kept_up"] and all(t["kept_up"] for t in before):
            candidate *= 2  # kept up so far: try twice the load
        elif run["kept_up"] or any(t["kept_up"] for t in before) or candidate <= n:
            break  # bracketed between a kept-up and a failed load, or at the floor
        else:
            candidate = max(n, candidate // 2)
    kept = [t for t in tries if t["kept_up"]]
    timed = kept or tries  # latency at loads the monitor keeps up with
    served = max(kept, key=lambda t: t["equivalent_plants"]) if kept else None
    tell(f"scaled time: kept up with {served['equivalent_plants'] if served else 0:.0f} plants")
    rss = _memory(cfg, 4 if quick else 200, timeout)
    tell(f"memory: {rss:.2f} MB per plant")
    from monitor.bench.scaled import scaled_check

    if quick:
        check = scaled_check(cfg, equivalent=200, plants=2, rows=HISTORY_ROWS + 120)
    else:
        check = scaled_check(cfg, equivalent=5_000, plants=20, rows=1800, timeout=timeout)
    check["rss_mb_per_plant"] = rss
    check["memory_ok"] = rss <= 0.3
    check["estimate_one_thread"] = base["plants_served"]
    tell(f"scaled time: {'kept up' if check['kept_up'] else 'fell behind'}")
    from monitor.bench.members import members_check

    if quick:
        members = members_check(cfg, plants=3, equivalent=300, rows=HISTORY_ROWS + 120)
    else:
        members = members_check(cfg, timeout=timeout)
    tell("done")
    multi = {
        "ingest_samples_per_s_at_rest": rest["rate"],
        "ingest_values_at_rest": rest["values"],
        "ingest_accepted_at_rest": rest["accepted"],
        "ingest_dropped_at_rest": rest["dropped"],
        "plants_at_rest": 2 if quick else 60,
        "ingest_samples_per_s_while_analysing": ingest["rate"],
        "ingest_values_while_analysing": ingest["values"],
        "ingest_analyses_during": ingest["analyses_during"],
        "plants_while_analysing": 2 if quick else 20,
        "ingest_path_us_per_value": _ingest_path_us(500 if quick else 5000),
        "latency_ms_p50": statistics.median(t["latency_ms_p50"] for t in timed),
        "latency_ms_p99": statistics.median(t["latency_ms_p99"] for t in timed),
        "latency_values": sum(t["latency_values"] for t in timed),
        "latency_analyses_during": sum(t["analyses"] for t in timed),
        "plants_served_scaled": int(served["equivalent_plants"]) if served else 0,
        "plants_served_runs": tries,
        "rss_mb_per_plant_over_zenoh": rss,
        "scaled_check": check,
        "members": members,
    }
    return {**base, "multi_plant": multi, "live_quick": quick}


def live_lines(result: dict[str, Any]) -> list[str]:
    """``mpm bench --live-only`` without ``--json``: one line per figure."""
    from monitor.bench.members import members_line
    from monitor.bench.scaled import scaled_line

    m = result["multi_plant"]
    return [
        f"single plant: ingest {result['ingest_samples_per_s']:.0f} values/s; latency p50 "
        f"{result['latency_ms_p50']:.2f} ms, p99 {result['latency_ms_p99']:.1f} ms while "
        f"analysing; {result['plants_served']} plants (limit: "
        f"{result['plants_served_limit']}); {result['rss_mb_per_plant']:.2f} MB per plant",
        f"many plants over Zenoh: ingest {m['ingest_samples_per_s_at_rest']:.0f} values/s "
        f"at rest ({m['plants_at_rest']} plants), "
        f"{m['ingest_samples_per_s_while_analysing']:.0f} while analysing "
        f"({m['plants_while_analysing']} plants); decode and window write alone "
        f"{m['ingest_path_us_per_value']:.1f} us a value",
        f"scaled time: latency p50 {m['latency_ms_p50']:.2f} ms, p99 "
        f"{m['latency_ms_p99']:.1f} ms while analysing; kept up with "
        f"{m['plants_served_scaled']} real-time plants "
        + ", ".join(
            f"{t['equivalent_plants']:.0f}: {'kept up' if t['kept_up'] else 'fell behind'} "
            f"(backlog {t['backlog_at_end']})"
            for t in m["plants_served_runs"]
        ),
        f"memory per plant served over Zenoh: {m['rss_mb_per_plant_over_zenoh']:.2f} MB",
        scaled_line(m["scaled_check"]),
        members_line(m["members"]),
    ]
