"""The plant side of the live benchmarks: many plants from one process, fast or paced.

``python -m monitor.bench.live_publisher --connect EP --plants N ...`` plays the
study's ``gain-g21`` mismatch run (closed loop, computed once) onto the keys of N
plants ``b0000``, ``b0001``, ... with the live payload functions: the model (put and
answered as a queryable), a liveliness token and a history queryable serving rows
``[0, --history-rows)`` per plant, like ``mpm sim`` does. Once the monitor has
declared its token for every plant it publishes rows ``--history-rows .. --rows``,
row by row across plants, as fast as the monitor takes them (reliable, blocking) or
paced at ``--speed`` plant seconds per wall second; the history queryable then serves
every row published so far (a monitor taking a plant over midway rebuilds its window
from it). ``--router`` makes its session a Zenoh router (monitors in client mode meet
through it). JSON lines on stdout: ``ready``,
``serving``, ``done`` (with what it published and how long it took); it exits on
SIGTERM. Queries are answered from the main loop, never inside a Zenoh callback.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
import time
from typing import Any

import numpy as np
import zenoh

from monitor.operations.keys import signer_for
from monitor.runtime.streams import signal_names
from monitor.wire import payload as pl
from monitor.wire.signing import seal
from monitor.wire.transport import ZenohSettings, keys, open_session
from sim.model_messages import model_message_from_matrix

__all__ = ["bench_rows", "main"]


def bench_rows() -> np.ndarray:
    """Rows (MV, CV, SP) of the study's ``gain-g21`` mismatch run (5 h, seeded)."""
    from monitor.config import load_config
    from monitor.study import run_streams, simulate_run
    from sim.model import paper_model
    from sim.scenario import load_scenario

    sc = load_scenario("gain-g21")
    model = paper_model()
    traj = simulate_run(sc, sc.plant_model(model), model, load_config(), run_streams(sc.seed)[1])
    return np.hstack([traj.u, traj.y, traj.r])


def _history(plant: str, rows: np.ndarray, model: pl.ModelMessage, signals: list[str]) -> bytes:
    groups: dict[str, dict[str, list[float]]] = {"mv": {}, "cv": {}, "sp": {}}
    for j, sig in enumerate(signals):
        kind, name = sig.split("/")
        groups[kind][name] = rows[:, j].tolist()
    reply = pl.HistoryReply(
        schema=pl.SCHEMA_VERSION,
        plant=plant,
        seq_from=0,
        seq_to=len(rows),
        sample_time_h=model.sample_time_h,
        mv=groups["mv"],
        cv=groups["cv"],
        sp=groups["sp"],
        model_versions=[model],
    )
    return pl.encode_history(reply)


def _line(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    from sim.model import CV_NAMES, MV_NAMES, paper_model
    from sim.operating_point import PAPER_OPERATING_POINT

    ap = argparse.ArgumentParser(prog="live_bench_pub")
    ap.add_argument("--listen", required=True)
    ap.add_argument("--plants", type=int, default=1)
    ap.add_argument("--history-rows", type=int, default=0)
    ap.add_argument("--rows", type=int, default=1800)
    ap.add_argument("--speed", type=float, default=0.0, help="plant s per wall s; 0 = max")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--router", action="store_true", help="a router session, not a peer")
    args = ap.parse_args(argv)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    rows = bench_rows()[: args.rows]
    signals = signal_names(MV_NAMES, CV_NAMES)
    T = paper_model().sample_time_h
    ids = [f"b{i:04d}" for i in range(args.plants)]
    models = {
        p: model_message_from_matrix(paper_model(), PAPER_OPERATING_POINT, plant=p) for p in ids
    }
    signer = signer_for(ZenohSettings(), "controller")  # as mpm sim signs
    inbox: queue.SimpleQueue[tuple[str, zenoh.Query]] = queue.SimpleQueue()
    served: set[str] = set()
    upto = [args.history_rows]  # rows published so far (history serves them all)
    lock = threading.Lock()

    def on_monitor(sample: zenoh.Sample) -> None:
        plant = str(sample.key_expr).split("/")[1]
        with lock:
            if sample.kind == zenoh.SampleKind.PUT:
                served.add(plant)

    def answer() -> None:
        while True:
            try:
                kind, q = inbox.get_nowait()
            except queue.Empty:
                return
            with q:
                plant = str(q.key_expr).split("/")[1]
                if plant not in models:
                    continue
                k = keys("mpm", plant)
                if kind == "model":
                    q.reply(k.model, seal("model", pl.encode_model(models[plant]), signer))
                else:
                    hist = rows[: upto[0]]
                    body = _history(plant, hist, models[plant], signals)
                    q.reply(k.history, seal("history", body, signer))

    out: dict[str, Any] = {}
    mode = "router" if args.router else "peer"
    with open_session(ZenohSettings(mode=mode, listen=(args.listen,))) as session:
        decl: list[Any] = [
            session.declare_queryable("mpm/*/model", lambda q: inbox.put(("model", q))),
            session.declare_queryable("mpm/*/history", lambda q: inbox.put(("history", q))),
            session.liveliness().declare_subscriber(
                "mpm/*/alive/monitor", on_monitor, history=True
            ),
        ]
        tokens = [session.liveliness().declare_token(keys("mpm", p).alive_controller) for p in ids]
        pubs = [
            [
                session.declare_publisher(
                    f"{keys('mpm', p).root}/{sig}",
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                for sig in signals
            ]
            for p in ids
        ]
        for p in ids:
            session.put(keys("mpm", p).model, seal("model", pl.encode_model(models[p]), signer))
        _line({"event": "ready", "plants": len(ids)})
        deadline = time.monotonic() + args.timeout
        while not stop.is_set():
            answer()
            with lock:
                if len(served) >= len(ids):
                    break
            if time.monotonic() > deadline:
                _line({"event": "error", "served": len(served)})
                return 1
            stop.wait(0.01)
        _line({"event": "serving"})
        t0 = time.monotonic()
        period = None if args.speed <= 0 else T * 3600.0 / args.speed
        sent = 0
        encode = pl.encode_sample
        for n in range(args.history_rows, len(rows)):
            if stop.is_set():
                break
            if period is not None:
                wait = t0 + (n - args.history_rows) * period - time.monotonic()
                if wait > 0:
                    stop.wait(wait)
            answer()
            t_h = n * T
            row = rows[n].tolist()
            for plant_pubs in pubs:
                ts = session.new_timestamp()
                for pub, value in zip(plant_pubs, row, strict=True):
                    pub.put(encode(n, t_h, value), timestamp=ts)
                sent += len(row)
            upto[0] = n + 1
        out = {"event": "done", "published": sent, "seconds": time.monotonic() - t0}
        _line(out)
        while not stop.is_set():
            answer()
            stop.wait(0.05)
        for t in tokens:
            t.undeclare()
        for d in decl:
            d.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
