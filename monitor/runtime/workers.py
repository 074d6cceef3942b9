"""The daemon's worker threads and the views they are handed.

:class:`Pool` runs the analyses (one thread, BLAS capped at one thread) and the
discovery queries (a few threads); :class:`Task` is one analysis to run and
:class:`Ring` a plant's ring read under its lock.
"""

from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor.analysis import Analysis, DetectionOutcome, UpdateOutcome
from monitor.runtime.plant import LivePlant
from monitor.runtime.scheduler import Decision, cut
from monitor.window import Window
from monitor.wire.payload import ModelMessage

__all__ = ["Pool", "Ring", "Task", "analyse"]


@dataclass(frozen=True)
class Task:
    plant: str
    decision: Decision
    window: Window
    model: ModelMessage
    run_id: str = ""


class Pool:
    """A few daemon worker threads fed by a queue.

    Unlike :class:`concurrent.futures.ThreadPoolExecutor`, whose threads the interpreter
    joins at exit, an analysis or a query still running at shutdown does not hold the
    process: its result would be discarded anyway (the store already has everything
    finished, and a restarted daemon redoes what was not).
    """

    def __init__(self, workers: int, name: str) -> None:
        self.tasks: queue.SimpleQueue[tuple[Future[Any], Any, tuple[Any, ...]] | None] = (
            queue.SimpleQueue()
        )
        self.threads = [
            threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True)
            for i in range(workers)
        ]
        for t in self.threads:
            t.start()

    def _work(self) -> None:
        while (item := self.tasks.get()) is not None:
            fut, fn, args = item
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn(*args))
            except BaseException as err:  # handed to the main loop with the future
                fut.set_exception(err)

    def submit(self, fn: Any, *args: Any) -> Future[Any]:
        fut: Future[Any] = Future()
        self.tasks.put((fut, fn, args))
        return fut

    def shutdown(self) -> None:
        for _ in self.threads:
            self.tasks.put(None)

    def join(self, deadline: float) -> bool:
        """Wait for the threads to end (after :meth:`shutdown`) until ``deadline``
        (``time.monotonic()``); whether they all did."""
        for t in self.threads:
            t.join(max(deadline - time.monotonic(), 0.0))
        return not any(t.is_alive() for t in self.threads)


class Ring:
    """A plant's ring read under its lock (the callback thread writes other rows)."""

    def __init__(self, plant: LivePlant) -> None:
        self.plant = plant

    def rows(self, a: int, b: int) -> np.ndarray:
        assert self.plant.streams is not None
        with self.plant.lock:
            return self.plant.streams.rows(a, b)


def analyse(analysis: Analysis, task: Task) -> tuple[DetectionOutcome, UpdateOutcome | None]:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        window = cut(task.window, task.decision)
        detection = analysis.detect(window)
        update = analysis.update(window, detection)
    return detection, update
