"""Benchmarks of the monitor daemon: ingest rate, latency while analysing, plants, memory.

* ``ingest_samples_per_s``: values (one put each, nine per plant sample) a monitor in
  this process takes into its ring from a publisher in another process over loopback
  TCP (reliable, blocking), counted from the first put to the last value written.
* ``latency_ms_p50`` / ``p99``: from each put (its Zenoh timestamp) to its write into
  the ring, in a second run paced at 9,000 values/s (ten times what a thousand plants
  send), while a thread of the monitor's process runs the
  configured detector and updater on a 5 h ``gain-g21`` window back to back (the GIL
  and CPU contention an analysis really causes).
* ``plants_served``: the plants one monitor process keeps up with at 10 s sampling and
  an analysis every 10 plant-minutes, computed from the two limits measured here: the
  analysis worker (600 s / the median analysis time) and ingest (the rate above / 0.9
  values per plant-second); the smaller one, and which it is.
* ``ingest_samples_per_s_with_rrd`` and ``ingest_rrd_ratio``: the same flat-out run
  with the Rerun sink of ``mpm monitor --rrd`` writing a recording, and its rate
  relative to the run without.
* ``rss_mb_per_plant``: resident memory added per plant served (ring, schedule, state),
  measured over 200 plants built in this process.
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from monitor.config import Config

__all__ = ["monitor_bench"]

PUBLISHER = r"""
import sys, time, zenoh
from monitor.operations.keys import signer_for
from monitor.wire import payload as pl
from monitor.wire.signing import seal
from monitor.wire.transport import ZenohSettings, keys, open_session
from sim.model import paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP
endpoint, n, rate = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
k = keys("mpm", "bench")
sigs = [f"{g}/{s}" for g, names in (("mv", ("CFF", "MFS", "SFW")), ("cv", ("PSE", "LOAD", "SLEV")),
        ("sp", ("PSE", "LOAD", "SLEV"))) for s in names]
vals = [442.0, 100.0, 267.0, 0.8, 0.45, 30.0, 0.8, 0.45, 30.0]
signer = signer_for(ZenohSettings(), "controller")
plain = pl.encode_model(model_message_from_matrix(paper_model(), OP, plant="bench"))
model = seal("model", plain, signer)
with open_session(ZenohSettings(connect=(endpoint,))) as s:
    q = s.declare_queryable(k.model, lambda query: query.reply(k.model, model))
    token = s.liveliness().declare_token(k.alive_controller)
    empty = seal("history", pl.encode_history(pl.HistoryReply(schema=1, plant="bench",
        seq_from=0, seq_to=0, sample_time_h=10.0 / 3600.0, mv={}, cv={}, sp={},
        model_versions=[pl.decode_model(plain)])), signer)
    h = s.declare_queryable(k.history, lambda query: query.reply(k.history, empty))
    pubs = [s.declare_publisher(f"{k.root}/{g}", congestion_control=zenoh.CongestionControl.BLOCK)
            for g in sigs]
    end = time.monotonic() + 20
    while not all(p.matching_status.matching for p in pubs):
        if time.monotonic() > end:
            sys.exit("no subscriber")
        time.sleep(0.01)
    s.put(k.model, model)
    T = 10.0 / 3600.0
    # flat out: payloads encoded beforehand, so the monitor is what is timed
    pre = [[pl.encode_sample(i, i * T, v) for v in vals] for i in range(n)] if rate == 0 else []
    print("ready", flush=True)
    sys.stdin.readline()
    t0 = time.perf_counter()
    if rate == 0:
        for i in range(n):
            for p, b in zip(pubs, pre[i]):
                p.put(b)
    for i in range(n if rate > 0 else 0):
        for p, v in zip(pubs, vals):
            p.put(pl.encode_sample(i, i * T, v), timestamp=s.new_timestamp())
        if rate > 0:  # paced: sample i+1 is due at (i+1) * 9 / rate
            ahead = t0 + (i + 1) * 9 / rate - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)
    print("sent", flush=True)
    sys.stdin.readline()
"""


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:  # not Linux: peak RSS is the best available
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _analysis_load(config: Config, stop: threading.Event, times: list[float]) -> None:
    from monitor.analysis import build_analysis
    from monitor.study import run_streams, simulate_run
    from monitor.window import Window
    from sim.model import paper_model
    from sim.operating_point import PAPER_OPERATING_POINT
    from sim.scenario import load_scenario

    sc = load_scenario("gain-g21")
    model = paper_model()
    traj = simulate_run(sc, sc.plant_model(model), model, config, run_streams(sc.seed)[1])
    window = Window.from_trajectory(traj, model, PAPER_OPERATING_POINT)
    analysis = build_analysis(config.analysis, source=config.source)
    while not stop.is_set():
        t0 = time.perf_counter()
        analysis.update(window, analysis.detect(window))
        times.append(time.perf_counter() - t0)


def _ingest(
    config: Config, samples: int, rate: float, analyse: bool, *, rrd: bool = False
) -> dict[str, Any]:
    import tempfile

    from monitor.bench.publisher import _free_endpoint
    from monitor.runtime.daemon import Daemon
    from monitor.store.database import Store
    from monitor.wire.transport import ZenohSettings, open_session

    endpoint = _free_endpoint()
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    stop = threading.Event()
    analysis_times: list[float] = []
    with (
        tempfile.TemporaryDirectory() as state,
        Store(state) as store,
        open_session(ZenohSettings(mode="router", listen=(endpoint,))) as session,
    ):
        review = _review_sink(config, state) if rrd else None
        sinks = [] if review is None else [review]
        daemon = Daemon(session, config, store, plants="bench", sinks=sinks)
        if review is not None:
            review.attach(daemon)
        if rate > 0:  # paced: every value's latency; flat out: the daemon as deployed
            daemon.ingest.timestamp_every = 1
        daemon.start()
        pub = subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, endpoint, str(samples), str(rate)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        loop_stop = threading.Event()
        loop = threading.Thread(target=daemon.run, args=(loop_stop,))
        load = threading.Thread(target=_analysis_load, args=(config, stop, analysis_times))
        try:
            assert pub.stdin is not None and pub.stdout is not None
            if pub.stdout.readline().strip() != "ready":
                raise RuntimeError("the bench publisher did not start")
            loop.start()
            end = time.monotonic() + 30
            while not ("bench" in daemon.plants and daemon.plants["bench"].ready):
                if time.monotonic() > end:
                    raise RuntimeError("the monitor did not serve the bench plant")
                time.sleep(0.005)
            plant = daemon.plants["bench"]
            plant.latency = []
            if analyse:
                load.start()
                while not analysis_times:  # an analysis is under way before timing starts
                    time.sleep(0.01)
            t0 = time.perf_counter()
            pub.stdin.write("go\n")
            pub.stdin.flush()
            want = samples * 9
            end = time.monotonic() + 120
            while plant.streams is not None and plant.streams.accepted < want:
                if time.monotonic() > end:
                    raise RuntimeError(f"only {plant.streams.accepted} of {want} values arrived")
                time.sleep(0.0005)
            wall = time.perf_counter() - t0
            lat = np.asarray(plant.latency) * 1e3
        finally:
            stop.set()
            loop_stop.set()
            if load.is_alive():
                load.join()
            if loop.is_alive():
                loop.join()
            daemon.close()
            if review is not None:
                review.close()
            if pub.stdin is not None:
                pub.stdin.close()
            pub.wait(10)
            if pub.stdout is not None:
                pub.stdout.close()
    daemon.join()  # the session is closed: its threads can end now
    return {
        "ingest_samples_per_s": want / wall,
        "latency_ms_p50": float(np.percentile(lat, 50)),
        "latency_ms_p99": float(np.percentile(lat, 99)),
        "latency_samples": int(lat.size),
        "analyses_during_ingest": len(analysis_times),
        "analysis_s_median": statistics.median(analysis_times) if analysis_times else None,
    }


def _review_sink(config: Config, directory: str) -> Any:
    """The Rerun sink of ``mpm monitor --rrd`` writing into ``directory`` (logging on)."""
    from pathlib import Path

    from monitor.review.daemon_sink import RerunSink
    from monitor.review.sinks import SinkOptions

    os.environ["RERUN"] = "on"  # measure the logging even where Rerun is switched off
    return RerunSink(SinkOptions(rrd=Path(directory) / "bench.rrd"), config.controller)


def _memory(config: Config, plants: int = 200) -> float:
    from monitor.runtime.plant import LivePlant
    from sim.model import paper_model
    from sim.model_messages import model_message_from_matrix
    from sim.operating_point import PAPER_OPERATING_POINT

    msg = model_message_from_matrix(paper_model(), PAPER_OPERATING_POINT, plant="m")
    before = _rss_mb()
    held = []
    for i in range(plants):
        p = LivePlant(f"p{i}", config.monitor)
        p.build(msg, None, 0)
        assert p.streams is not None
        p.streams.values[:] = 1.0  # touch every page, as a full ring would
        held.append(p)
    return (_rss_mb() - before) / plants


def monitor_bench(
    config: Config, *, samples: int = 20_000, paced_rate: float = 9_000.0
) -> dict[str, Any]:
    """The daemon's figures (module docstring), as one JSON-ready mapping.

    Two runs: ``samples`` plant samples flat out for the ingest rate, then the same
    number paced at ``paced_rate`` values/s (a thousand plants at 10 s sampling is 900)
    with analyses running, for the latency.
    """
    flat = _ingest(config, samples, 0.0, analyse=False)
    previous = os.environ.get("RERUN")
    try:
        recorded = _ingest(config, samples, 0.0, analyse=False, rrd=True)
    finally:
        if previous is None:
            os.environ.pop("RERUN", None)
        else:
            os.environ["RERUN"] = previous
    paced = _ingest(config, samples // 4, paced_rate, analyse=True)
    by_analysis = int(600.0 / paced["analysis_s_median"])
    by_ingest = int(flat["ingest_samples_per_s"] / 0.9)
    return {
        "ingest_samples_per_s": flat["ingest_samples_per_s"],
        "ingest_samples_per_s_with_rrd": recorded["ingest_samples_per_s"],
        "ingest_rrd_ratio": recorded["ingest_samples_per_s"] / flat["ingest_samples_per_s"],
        "ingest_latency_ms_p50_flat_out": flat["latency_ms_p50"],
        "latency_ms_p50": paced["latency_ms_p50"],
        "latency_ms_p99": paced["latency_ms_p99"],
        "latency_rate_values_per_s": paced_rate,
        "latency_samples": paced["latency_samples"],
        "analyses_during_latency_run": paced["analyses_during_ingest"],
        "analysis_s_median": paced["analysis_s_median"],
        "plants_served": min(by_analysis, by_ingest),
        "plants_served_limit": "analysis worker" if by_analysis <= by_ingest else "ingest",
        "plants_by_analysis": by_analysis,
        "plants_by_ingest": by_ingest,
        "rss_mb_per_plant": _memory(config),
    }
