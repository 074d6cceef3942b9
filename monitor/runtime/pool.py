"""The analysis worker processes: every core runs analyses, ingest never waits for one.

:class:`ProcessPool` keeps ``workers`` processes (started with ``spawn``: a fork of the
daemon, which holds Zenoh's threads, could inherit a lock held by one of them), each
building the configured plugins once and running one analysis at a time with BLAS
capped at one thread. A task is a window snapshot (numpy arrays, the model, the
decision), pickled to the worker over its own pipe, so the pool knows which task each
worker holds. A worker that dies (killed, out of memory, a plugin's segfault) is
replaced and its task run once more; a task whose second worker dies too fails with
:class:`WorkerLost`, which the daemon reports like any failed analysis. The counters
(:meth:`ProcessPool.counters`) go out with every plant's health.

:class:`InProcess` runs a given :class:`~monitor.analysis.Analysis` object on one
thread of the daemon instead (an analysis built in code rather than from the
configuration, which a spawned worker could not rebuild).

A program that embeds the daemon must guard its main module (``if __name__ ==
"__main__":``), as for any process started with ``spawn``: the workers import it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import signal
import threading
import time
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from typing import Any, Protocol

from monitor.analysis import Analysis
from monitor.config import AnalysisConfig
from monitor.runtime.workers import Pool, Task, analyse

__all__ = ["AnalysisPool", "InProcess", "ProcessPool", "WorkerLost", "default_workers"]

RESTART_BACKOFF_S = 1.0
"""Wait before replacing a worker that died before it was ready (a plugin that cannot
even be imported must not make the pool spawn in a tight loop)."""


def default_workers() -> int:
    """The cores this process may run on (at least one)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not Linux
        return max(os.cpu_count() or 1, 1)


class WorkerLost(RuntimeError):
    """The workers that ran a task died before returning its result, twice."""


class AnalysisPool(Protocol):
    def start(self) -> None: ...
    def wait_ready(self, timeout: float) -> bool: ...
    def submit(self, task: Task) -> Future[Any]: ...
    def counters(self) -> dict[str, Any]: ...
    def shutdown(self) -> None: ...
    def join(self, deadline: float) -> bool: ...


class InProcess:
    """One daemon thread running ``analysis`` (BLAS capped at one thread)."""

    def __init__(self, analysis: Analysis) -> None:
        self.analysis = analysis
        self.pool = Pool(1, "mpm-analysis")

    def start(self) -> None:
        return None

    def wait_ready(self, timeout: float) -> bool:
        return True

    def submit(self, task: Task) -> Future[Any]:
        return self.pool.submit(analyse, self.analysis, task)

    def counters(self) -> dict[str, Any]:
        return {"kind": "thread", "workers": 1}

    def shutdown(self) -> None:
        self.pool.shutdown()

    def join(self, deadline: float) -> bool:
        return self.pool.join(deadline)


def _serve(conn: Connection, config: AnalysisConfig, source: str) -> None:
    """A worker's life: build the plugins, then run tasks until told to stop (or until
    the daemon is gone: its end of the pipe closed)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the daemon's
    with contextlib.suppress(EOFError, OSError):
        _run_tasks(conn, config, source)


def _run_tasks(conn: Connection, config: AnalysisConfig, source: str) -> None:
    from monitor.analysis import build_analysis

    analysis = build_analysis(config, source=source)
    conn.send(("ready", os.getpid()))
    while True:
        task = conn.recv()
        if task is None:
            return
        try:
            reply: tuple[str, Any] = ("ok", analyse(analysis, task))
        except Exception as err:  # handed back with the task, like a thread's future
            reply = ("error", err)
        try:
            conn.send(reply)
        except (pickle.PicklingError, TypeError, AttributeError):
            conn.send(("error", RuntimeError(repr(reply[1])[:2000])))


@dataclass
class _Item:
    future: Future[Any]
    task: Task
    attempts: int = 0


@dataclass
class _Slot:
    process: BaseProcess | None = None
    conn: Connection | None = None
    pid: int | None = None
    ready: bool = False
    item: _Item | None = None
    restart_at: float = 0.0
    started: float = field(default_factory=time.monotonic)


class ProcessPool:
    """``workers`` spawned analysis processes fed by one dispatcher thread.

    Parameters
    ----------
    workers : how many processes (started at the first task).
    config : the ``[analysis]`` configuration each worker builds its plugins from.
    source : the configuration file's name (for the plugins' error messages).
    """

    def __init__(self, workers: int, config: AnalysisConfig, source: str) -> None:
        self.workers = max(int(workers), 1)
        self.config = config
        self.source = source
        self._ctx = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()
        self._pending: deque[_Item] = deque()
        self._slots: list[_Slot] = []
        self._wake_r, self._wake_w = os.pipe()
        self._closed = False
        self._thread: threading.Thread | None = None
        self.lost = 0
        self.retried = 0
        self.failed = 0

    # -- the daemon's side ---------------------------------------------------------------

    def start(self) -> None:
        """Start the workers now (else at the first task), so the first analysis does
        not wait for a worker's start-up."""
        with self._lock:
            self._start_locked()

    def _start_locked(self) -> None:
        if self._thread is None and not self._closed:
            self._slots = [_Slot() for _ in range(self.workers)]
            self._thread = threading.Thread(
                target=self._dispatch, name="mpm-analysis-pool", daemon=True
            )
            self._thread.start()

    def wait_ready(self, timeout: float) -> bool:
        """Start the workers and wait up to ``timeout`` s until each has built its
        plugins (a benchmark measures the steady state, not the start-up); whether they
        all had."""
        self.start()
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if all(s.ready for s in self._slots):
                    return True
            time.sleep(0.05)
        return False

    def submit(self, task: Task) -> Future[Any]:
        """Queue ``task``; its future holds ``(detection, update)`` or the error."""
        fut: Future[Any] = Future()
        with self._lock:
            if self._closed:
                fut.cancel()
                return fut
            self._pending.append(_Item(fut, task))
            self._start_locked()
        self._wake()
        return fut

    def counters(self) -> dict[str, Any]:
        """Workers, their pids, and the faults: workers lost, tasks retried and failed."""
        with self._lock:
            pids = [s.pid for s in self._slots if s.pid is not None and s.ready]
            return {
                "kind": "process",
                "workers": self.workers,
                "worker_pids": pids,
                "busy": sum(s.item is not None for s in self._slots),
                "queued": len(self._pending),
                "workers_lost": self.lost,
                "analyses_retried": self.retried,
                "analyses_failed": self.failed,
            }

    def shutdown(self) -> None:
        """Stop dispatching; idle workers are told to stop, busy ones are terminated
        (a running analysis is abandoned: a restarted daemon redoes it)."""
        with self._lock:
            self._closed = True
            slots = list(self._slots)
            for item in self._pending:
                item.future.cancel()
            self._pending.clear()
        self._wake()
        for slot in slots:
            if slot.process is None:
                continue
            if slot.item is None and slot.conn is not None:
                with contextlib.suppress(OSError, ValueError):
                    slot.conn.send(None)
            else:
                with contextlib.suppress(OSError, ValueError):
                    slot.process.terminate()

    def join(self, deadline: float) -> bool:
        """Wait until ``deadline`` (``time.monotonic()``) for the workers and the
        dispatcher to end; kill the workers still alive then; whether all had ended."""
        clean = True
        if self._thread is not None:
            self._thread.join(max(deadline - time.monotonic(), 0.0))
            clean = not self._thread.is_alive()
        for slot in list(self._slots):
            if slot.process is None:
                continue
            slot.process.join(max(deadline - time.monotonic(), 0.0))
            if slot.process.is_alive():
                clean = False
                slot.process.kill()
                slot.process.join(1.0)
        return clean

    # -- the dispatcher thread -----------------------------------------------------------

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _start(self, slot: _Slot) -> None:
        parent, child = self._ctx.Pipe()
        p = self._ctx.Process(
            target=_serve, args=(child, self.config, self.source), name="mpm-analysis-worker"
        )
        p.daemon = True
        p.start()
        child.close()
        slot.process, slot.conn, slot.pid = p, parent, p.pid
        slot.ready, slot.started = False, time.monotonic()

    def _cannot_start(self, slot: _Slot, err: Exception) -> None:
        """A worker could not even be started: try again later; meanwhile, with no
        worker running, the queued tasks fail with the reason (reported, not held)."""
        with self._lock:
            self.lost += 1
            slot.restart_at = time.monotonic() + RESTART_BACKOFF_S
            if any(s.process is not None for s in self._slots):
                return
            items, self._pending = list(self._pending), deque()
            self.failed += len(items)
        for item in items:
            if item.attempts > 0 or item.future.set_running_or_notify_cancel():
                item.future.set_exception(RuntimeError(f"no analysis worker starts: {err!r}"))

    def _dispatch(self) -> None:
        while True:
            with self._lock:
                if self._closed:
                    return
                now = time.monotonic()
                due = [s for s in self._slots if s.process is None and now >= s.restart_at]
                idle = [s for s in self._slots if s.ready and s.item is None]
            for slot in due:  # outside the lock: a spawn must not hold up submit()
                try:
                    self._start(slot)
                except Exception as err:  # e.g. a main module without its __main__ guard
                    self._cannot_start(slot, err)
            for slot in idle:
                self._hand(slot)
            watched: list[Any] = [self._wake_r]
            for s in self._slots:
                if s.process is not None and s.conn is not None:
                    watched += [s.conn, s.process.sentinel]
            ready = wait(watched, timeout=RESTART_BACKOFF_S)
            if self._wake_r in ready:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
            for slot in self._slots:
                if slot.process is not None:
                    self._check(slot, ready)

    def _hand(self, slot: _Slot) -> None:
        with self._lock:
            if not self._pending:
                return
            item = self._pending.popleft()
            if item.attempts == 0 and not item.future.set_running_or_notify_cancel():
                return
            slot.item = item
        assert slot.conn is not None
        try:
            slot.conn.send(item.task)
        except (OSError, ValueError):  # the worker died: seen at its sentinel
            pass
        except Exception as err:  # the task does not pickle: it fails, the worker lives
            slot.item = None
            item.future.set_exception(err)

    def _check(self, slot: _Slot, ready: list[Any]) -> None:
        """Take a worker's reply (a result first, even from a worker that then died),
        then its death."""
        assert slot.conn is not None and slot.process is not None
        try:
            while slot.conn.poll():
                raw = slot.conn.recv_bytes()
                try:
                    msg = pickle.loads(raw)
                except Exception as err:  # e.g. an exception class that does not unpickle
                    msg = ("error", RuntimeError(f"the worker's reply does not load: {err!r}"))
                self._reply(slot, msg)
        except (EOFError, OSError):
            pass
        if slot.process.sentinel in ready or not slot.process.is_alive():
            self._lost(slot)

    def _reply(self, slot: _Slot, msg: tuple[str, Any]) -> None:
        kind, body = msg
        if kind == "ready":
            slot.ready = True
            return
        item, slot.item = slot.item, None
        if item is None:
            return
        if kind == "ok":
            item.future.set_result(body)
        else:
            item.future.set_exception(body)

    def _lost(self, slot: _Slot) -> None:
        """Replace a dead worker; run its task once more, or fail it the second time."""
        assert slot.process is not None and slot.conn is not None
        slot.process.join(0.1)
        code, pid = slot.process.exitcode, slot.pid
        with contextlib.suppress(OSError):
            slot.conn.close()
        with self._lock:
            self.lost += 1
            item, slot.item = slot.item, None
            was_ready = slot.ready
            slot.process = slot.conn = slot.pid = None
            slot.ready = False
            slot.restart_at = 0.0 if was_ready else time.monotonic() + RESTART_BACKOFF_S
            if item is None:
                return
            if item.attempts == 0:
                item.attempts = 1
                self.retried += 1
                self._pending.appendleft(item)
                return
            self.failed += 1
        item.future.set_exception(
            WorkerLost(
                f"analysis of {item.task.plant} to seq {item.task.decision.to_seq}: "
                f"its worker died twice (the last, pid {pid}, exit code {code})"
            )
        )
