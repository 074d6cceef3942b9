"""The daemon's ingest against a bare zenoh-python subscriber fed the same way, same run.

One publisher process (:mod:`monitor.bench.ingest_feed`: reliable, blocking, payloads
encoded beforehand) connects over loopback TCP to a session of this process, which
holds in turn:

* ``bare_callback``: a subscriber whose callback only counts;
* ``bare_fifo``: a subscriber with a FIFO channel, a thread taking and counting;
* ``daemon``: the real :class:`~monitor.runtime.daemon.Daemon` (plants discovered,
  samples decoded, validated and written into their rings; its main loop running);
* ``daemon_rows``: the daemon fed on the batched row key (``ROWS_PER_PUT`` rows a put).

Each rate is values per second from the ``go`` sent to the publisher to the last value
counted (the daemon: accepted into its rings). Runs are interleaved (all variants, then
again), the medians reported, and the daemon's per-value rate as a fraction of each
bare subscriber's, for one plant and for :data:`MANY_PLANTS`. Flat out, the daemon's
main loop may seal rows more slowly than they come and skip some (a ring overrun,
reported as it is in service): ``rows_skipped_by_the_main_loop`` gives them per run,
so a rate is read as what ingest took, not what was analysed.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from monitor.config import Config

__all__ = ["MANY_PLANTS", "ROWS_PER_PUT", "ingest_reference"]

MANY_PLANTS = 100
ROWS_PER_PUT = 100
SIGNALS = 9
FEED = "monitor.bench.ingest_feed"
# rows the daemon's main loop skipped (ring overrun: sealing fell behind), per daemon run
_SKIPPED: dict[tuple[int, str], list[int]] = {}


class _Feed:
    """The publisher process, started and waiting for ``go`` (:meth:`go`)."""

    def __init__(self, endpoint: str, plants: int, rows: int, mode: str) -> None:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        args = [endpoint, str(plants), str(rows), mode, str(ROWS_PER_PUT)]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", FEED, *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )

    def ready(self) -> None:
        assert self.proc.stdout is not None
        if self.proc.stdout.readline().strip() != "ready":
            raise RuntimeError("the ingest feed did not start")

    def go(self) -> float:
        assert self.proc.stdin is not None
        t0 = time.perf_counter()
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()
        return t0

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _router(endpoint: str) -> zenoh.Session:
    from monitor.wire.transport import ZenohSettings, open_session

    return open_session(ZenohSettings(mode="router", listen=(endpoint,)))


def _wait(done: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() > end:
            raise RuntimeError(f"ingest reference: {what} within {timeout:.0f} s")
        time.sleep(0.0005)


def _bare(handler: str, plants: int, rows: int, timeout: float) -> float:
    """Values/s a subscriber doing nothing but count takes (``callback`` or ``fifo``)."""
    from monitor.bench.publisher import _free_endpoint

    endpoint = _free_endpoint()
    want = plants * rows * SIGNALS
    count = [0, 0.0]
    done = threading.Event()

    def on_sample(_sample: zenoh.Sample) -> None:
        count[0] += 1
        if count[0] == want:
            count[1] = time.perf_counter()
            done.set()

    def take(sub: Any) -> None:
        n = 0
        try:
            while n < want:
                sub.recv()
                n += 1
        except zenoh.ZError:
            return
        count[1] = time.perf_counter()
        done.set()

    sub: Any
    with _router(endpoint) as session:
        if handler == "callback":
            sub = session.declare_subscriber("mpm/*/*/*", on_sample)
        else:
            sub = session.declare_subscriber("mpm/*/*/*", zenoh.handlers.FifoChannel(1024))
            threading.Thread(target=take, args=(sub,), daemon=True).start()
        feed = _Feed(endpoint, plants, rows, "values")
        try:
            feed.ready()
            t0 = feed.go()
            if not done.wait(timeout):
                raise RuntimeError(f"ingest reference: {handler} took {count[0]} of {want}")
        finally:
            feed.close()
            sub.undeclare() if handler == "callback" else None
    return want / (count[1] - t0)


def _daemon(config: Config, plants: int, rows: int, mode: str, timeout: float) -> float:
    """Values/s the daemon accepts into its rings (``mode``: ``values`` or ``rows``)."""
    from monitor.bench.publisher import _free_endpoint
    from monitor.runtime.daemon import Daemon
    from monitor.store.database import Store

    endpoint = _free_endpoint()
    want = plants * rows * SIGNALS
    skipped = _SKIPPED.setdefault((plants, mode), [])
    ids = [f"b{i:03d}" for i in range(plants)]  # as monitor.bench.ingest_feed names them
    with tempfile.TemporaryDirectory() as state, Store(state) as store, _router(endpoint) as s:
        daemon = Daemon(s, config, store)
        daemon.start()
        stop = threading.Event()
        loop = threading.Thread(target=daemon.run, args=(stop,), name="mpm-bench-daemon")
        feed = _Feed(endpoint, plants, rows, mode)
        try:
            feed.ready()
            loop.start()

            def served() -> bool:
                return all(p in daemon.plants and daemon.plants[p].ready for p in ids)

            _wait(served, 60.0, "every plant served")
            rings = [daemon.plants[p].streams for p in ids]

            def taken() -> bool:
                return sum(r.accepted for r in rings if r is not None) >= want

            t0 = feed.go()
            _wait(taken, timeout, f"{want} values accepted")
            wall = time.perf_counter() - t0
            skipped.append(sum(daemon.plants[p].rows_skipped for p in ids))
        finally:
            stop.set()
            if loop.is_alive():
                loop.join()
            daemon.close()
            feed.close()
    daemon.join()
    return want / wall


def ingest_reference(
    config: Config,
    *,
    rows: int = 20_000,
    many_rows: int = 200,
    batched_rows: int = 200_000,
    repeats: int = 3,
    timeout: float = 120.0,
    quick: bool = False,
) -> dict[str, Any]:
    """The module docstring's figures: medians over ``repeats`` interleaved rounds.

    ``rows`` plant samples from one plant, ``many_rows`` from each of
    :data:`MANY_PLANTS`, ``batched_rows`` from one plant on the row key; ``quick``:
    one round of a quarter of each (a smoke run, not a measurement).
    """
    if quick:
        rows, many_rows, batched_rows, repeats = rows // 4, many_rows // 4, batched_rows // 4, 1
    runs: dict[str, list[float]] = {}
    plan: list[tuple[str, Callable[[], float]]] = [
        ("bare_callback_1", lambda: _bare("callback", 1, rows, timeout)),
        ("bare_fifo_1", lambda: _bare("fifo", 1, rows, timeout)),
        ("daemon_1", lambda: _daemon(config, 1, rows, "values", timeout)),
        ("bare_callback_many", lambda: _bare("callback", MANY_PLANTS, many_rows, timeout)),
        ("bare_fifo_many", lambda: _bare("fifo", MANY_PLANTS, many_rows, timeout)),
        ("daemon_many", lambda: _daemon(config, MANY_PLANTS, many_rows, "values", timeout)),
        ("daemon_rows", lambda: _daemon(config, 1, batched_rows, "rows", timeout)),
    ]
    for _ in range(repeats):
        for name, run in plan:
            runs.setdefault(name, []).append(run())
    med = {name: statistics.median(r) for name, r in runs.items()}
    out: dict[str, Any] = {f"{name}_values_per_s": v for name, v in med.items()}
    for n in ("1", "many"):
        out[f"daemon_{n}_vs_bare_callback"] = med[f"daemon_{n}"] / med[f"bare_callback_{n}"]
        out[f"daemon_{n}_vs_bare_fifo"] = med[f"daemon_{n}"] / med[f"bare_fifo_{n}"]
    out.update(
        many_plants=MANY_PLANTS,
        rows_per_put=ROWS_PER_PUT,
        repeats=repeats,
        rows_skipped_by_the_main_loop={
            "one_plant": _SKIPPED.pop((1, "values"), []),
            "many_plants": _SKIPPED.pop((MANY_PLANTS, "values"), []),
            "rows": _SKIPPED.pop((1, "rows"), []),
        },
        values_per_run={
            "one_plant": rows * SIGNALS,
            "many_plants": many_rows * SIGNALS * MANY_PLANTS,
            "rows": batched_rows * SIGNALS,
        },
        runs_values_per_s=runs,
    )
    return out
