"""The live benchmarks' harness: a publisher process serving many plants, and the daemon here.

:func:`_served` starts :mod:`monitor.bench.live_publisher` on a free loopback port and
a :class:`~monitor.runtime.daemon.Daemon` in this process that counts what its ingest
handled (:class:`_TimedIngest`) and keeps each analysis time; it yields both once the
publisher serves every plant. :mod:`monitor.bench.live` and :mod:`monitor.bench.scaled`
both run on it.
"""

from __future__ import annotations

import math
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from monitor.config import Config
from monitor.demo.children import Child, ChildError, free_endpoint
from monitor.runtime.daemon import Daemon
from monitor.runtime.ingest import Ingest
from monitor.store.database import Store
from monitor.wire.transport import ZenohSettings, open_session

__all__ = ["HISTORY_ROWS", "PUB", "REAL_T_S"]

PUB = "monitor.bench.live_publisher"
HISTORY_ROWS = 576
"""Rows (1.6 h) the publisher's history serves: the window holds the 1 h move."""
REAL_T_S = 10.0


class _TimedIngest(Ingest):
    """The daemon's ingest with its batch handler timed (counts, first/last, latencies)."""

    def __init__(self, *args: Any, latency_every: int = 0) -> None:
        super().__init__(*args)
        self.count = 0
        self.first = self.last = 0.0
        self.target = math.inf
        self.reached = threading.Event()
        self.latency_every = latency_every
        self.latencies: list[float] = []

    def on_batch(self, batch: list[zenoh.Sample]) -> None:
        super().on_batch(batch)
        now = time.perf_counter()
        before = self.count
        self.count += len(batch)
        if before == 0:
            self.first = now
        self.last = now
        every = self.latency_every
        if every:
            # the samples whose running count is a multiple of ``every``
            for sample in batch[(-before - 1) % every :: every]:
                if sample.timestamp is not None:
                    sent = sample.timestamp.get_time().timestamp()
                    self.latencies.append(time.time() - sent)
        if self.count >= self.target:
            self.reached.set()


class _AnalysisTimes:
    """A sink keeping each verdict's analysis time (detection and update, s)."""

    def __init__(self) -> None:
        self.seconds: list[float] = []

    def samples(self, *args: Any) -> None:
        return None

    def analysis(self, plant: str, verdict: dict[str, Any]) -> None:
        self.seconds.append(verdict["analysis_s"])

    def event(self, plant: str, event: dict[str, Any]) -> None:
        return None


class _Measured(Daemon):
    """The daemon with its ingest timed (:attr:`timed`) and its analysis times kept."""

    def __init__(self, *args: Any, latency_every: int = 0, **kwargs: Any) -> None:
        times = _AnalysisTimes()
        super().__init__(*args, sinks=[times], **kwargs)
        self.analysis_s = times.seconds
        self.ingest = self.timed = _TimedIngest(
            self.prefix, self.registry, self.events, self.faults, latency_every=latency_every
        )


@contextmanager
def _served(
    config: Config,
    *,
    plants: int,
    rows: int,
    speed: float = 0.0,
    history_rows: int = HISTORY_ROWS,
    latency_every: int = 0,
    timeout: float = 60.0,
    before_daemon: Callable[[], None] | None = None,
) -> Iterator[tuple[_Measured, Child]]:
    """A publisher process serving ``plants`` and the daemon here, both ready."""
    endpoint = free_endpoint()
    pub_args = ["--listen", endpoint, "--plants", str(plants), "--rows", str(rows)]
    pub_args += ["--history-rows", str(history_rows), "--speed", str(speed)]
    pub_args += ["--timeout", str(timeout)]
    pub = Child("bench publisher", pub_args, module=PUB)
    stop = threading.Event()
    thread: threading.Thread | None = None
    daemon: _Measured | None = None
    try:
        pub.wait(lambda i: i.get("event") == "ready", timeout, "its ready line")
        if before_daemon is not None:
            before_daemon()
        with (
            tempfile.TemporaryDirectory(prefix="mpm-bench-") as tmp,
            Store(Path(tmp)) as store,
            open_session(ZenohSettings(connect=(endpoint,))) as session,
        ):
            daemon = _Measured(session, config, store, latency_every=latency_every)
            daemon.start()
            if not daemon.sealing.worker.wait_ready(timeout):
                raise ChildError(f"bench: the analysis workers did not start in {timeout:g} s")
            thread = threading.Thread(target=daemon.run, args=(stop,), name="mpm-bench-daemon")
            thread.start()
            try:
                pub.wait(lambda i: i.get("event") == "serving", timeout, "all plants served")
                yield daemon, pub
            finally:
                stop.set()
                thread.join(10)
                daemon.close()
    finally:
        if daemon is not None:  # the session is closed: its threads can end now
            daemon.join()
        pub.stop()
