"""The monitor daemon: subscribes to plants over Zenoh, analyses their windows, publishes.

Threads and what they may do:

* The ingest thread and the Zenoh callback threads only route samples into the
  plants' rings or hand messages to the main loop's queue (:mod:`.ingest`). They
  never call Zenoh.
* The main loop (:meth:`Daemon.run`) seals rows, follows the model version, decides
  analyses (:class:`~monitor.runtime.scheduler.PlantSchedule`), publishes verdicts,
  proposals, events and health, and writes the store. It stops when ``should_exit``
  is set (the CLI's signal handlers only set it).
* One analysis worker thread (BLAS capped at one thread) runs the configured detector
  and updater (:class:`~monitor.analysis.Analysis`) on window snapshots, so ingest
  never waits for an analysis.
* A small discovery pool asks a new (or returning) plant's controller for its model
  and its historian for the history (``mpm/<plant>/model``, ``mpm/<plant>/history``).

A plant is served from its first model message or controller liveliness token; the
daemon backfills its window from the history and replays the checks over it, so a
monitor that joins late or restarts makes the decisions one that watched from the
start made (analyses a restarted daemon already recorded are not run again;
:mod:`.discovery`). Finished analyses become verdicts and proposals (:mod:`.results`);
following the model version and scheduling analyses is :mod:`.sealing`; the worker
threads are in :mod:`.workers`.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from concurrent.futures import Future
from typing import Any

import zenoh

from monitor.analysis import Analysis, build_analysis
from monitor.config import Config
from monitor.gate import approval as gate
from monitor.runtime.discovery import Discovery
from monitor.runtime.ingest import Ingest
from monitor.runtime.membership import Membership
from monitor.runtime.plant import LivePlant
from monitor.runtime.results import Results, approved_message, put_approved
from monitor.runtime.sealing import Sealing
from monitor.runtime.sinks import Sink
from monitor.runtime.workers import Pool, Task
from monitor.store.database import Store, StoreError
from monitor.wire.transport import keys

__all__ = ["Daemon", "approved_message", "put_approved"]

FIFO_DEPTH = 1024  # samples; a full FIFO blocks Zenoh (reliable, blocking: no loss)


class Daemon(Ingest, Discovery, Results, Sealing):
    """The monitor of every plant matching ``plants`` (a key-expression chunk)."""

    def __init__(
        self,
        session: zenoh.Session,
        config: Config,
        store: Store,
        *,
        plants: str = "*",
        auto_approve: bool = False,
        sinks: Sequence[Sink] = (),
        analysis: Analysis | None = None,
        membership: Membership | None = None,
    ) -> None:
        self.session = session
        # Several monitors sharing plants: serve only the plants the membership assigns
        # to this one, release those it hands over (see monitor/runtime/membership.py).
        self.membership = membership
        self.unserved: set[str] = set()  # plants seen that another monitor serves
        self.config = config
        self.settings = config.monitor
        self.prefix = config.zenoh.prefix
        self.plants_expr = plants
        self.store = store
        self.auto_approve = auto_approve
        self.auto_approved = False
        self.sinks = list(sinks)
        self.analysis = analysis or build_analysis(config.analysis, source=config.source)
        self.approver = gate.approver_identity(self.settings.approver)
        self.id = uuid.uuid4().hex[:8]
        self.plants: dict[str, LivePlant] = {}
        self.plants_lock = threading.Lock()
        # queue.Queue, not SimpleQueue: on CPython 3.11 a SimpleQueue.get(timeout=...) that a
        # signal handler interrupts past its deadline waits forever (the SIGTERM handler runs
        # in this thread, so the process would never stop).
        self.events: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self.worker = Pool(1, "mpm-analysis")
        self.discovery = Pool(2, "mpm-discovery")
        self.running: list[tuple[Task, Future[Any]]] = []
        self.found: list[tuple[str, Future[Any], bool]] = []
        self.tokens: dict[str, Any] = {}
        self.unknown_plant_drops = 0
        # key -> (plant, "kind/name", name) of the signals seen: the per-sample callback
        # skips parsing the key (cleared when plants are released to another monitor)
        self._routes: dict[str, tuple[LivePlant, str, str]] = {}
        self._n = 0
        self.timestamp_every = 32  # read the Zenoh timestamp of every n-th sample (lag)
        self._last_health = 0.0
        self._declared: list[Any] = []
        self.faults = 0  # errors caught outside any one plant's processing
        self.fifo = True  # samples through a FIFO drained by our thread (else a callback)
        self.ingest_faults = 0
        self._drainer: threading.Thread | None = None
        self._draining = True
        self._samples_sub: Any = None

    # -- set-up and tear-down ----------------------------------------------------------

    def start(self) -> None:
        """Declare the subscribers, the health queryable and the liveliness tokens."""
        p, e = self.prefix, self.plants_expr
        s = self.session
        if self.fifo:
            self._samples_sub = s.declare_subscriber(
                f"{p}/{e}/**", zenoh.handlers.FifoChannel(FIFO_DEPTH)
            )
            self._drainer = threading.Thread(target=self._drain, name="mpm-ingest", daemon=True)
            self._drainer.start()
            first: list[Any] = []
        else:
            first = [s.declare_subscriber(f"{p}/{e}/**", self._on_sample)]
        self._declared = [
            *first,
            s.liveliness().declare_subscriber(
                f"{p}/{e}/alive/controller", self._on_alive, history=True
            ),
            s.declare_queryable(f"{p}/{e}/monitor/health", self._on_health),
            s.liveliness().declare_token(f"{p}/@monitors/{self.id}"),
        ]

    def close(self) -> None:
        """Stop workers, flush resume positions, undeclare (the session is the caller's)."""
        # The ingest thread stops writing now; its FIFO subscriber is undeclared with the
        # session (undeclaring it while the thread waits in ``recv`` is refused).
        self._draining = False
        self.worker.shutdown()
        self.discovery.shutdown()
        while True:  # finalise health queries still queued (their askers get no reply)
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                break
            if ev[0] == "health":
                with ev[2]:
                    pass
        for plant in list(self.plants.values()):
            if plant.streams is not None and plant.schedule is not None:
                self.store.save_resume(
                    plant.id, plant.streams.sealed, max(plant.resume_analysed, -1)
                )
        for obj in [*self.tokens.values(), *self._declared]:
            with contextlib.suppress(zenoh.ZError):
                obj.undeclare()
        self.tokens.clear()
        self._declared.clear()

    def join(self, timeout: float = 30.0) -> bool:
        """Wait up to ``timeout`` s for the daemon's own threads to end (analysis,
        discovery, ingest), after :meth:`close` and after the caller closed the session
        (the ingest thread ends when the session closes its channel); whether they did.

        For a process that embeds the daemon and then returns to the interpreter's
        shutdown: a daemon thread still in native code then is ended by unwinding its
        stack, which aborts the process when the stack holds C++ frames (an analysis in
        scipy's FFT: ``terminate called without an active exception``, SIGABRT, once
        after ``mpm bench --live-only`` had finished) or Rust ones (a Zenoh query).
        ``mpm monitor`` skips the interpreter's teardown and does not wait.
        """
        deadline = time.monotonic() + timeout
        done = self.worker.join(deadline) and self.discovery.join(deadline)
        if self._drainer is not None:
            self._drainer.join(max(deadline - time.monotonic(), 0.0))
            done = done and not self._drainer.is_alive()
        return done

    # -- the main loop ---------------------------------------------------------------------

    def run(self, should_exit: threading.Event) -> None:
        while not should_exit.is_set():
            with self._guard(None, "step"):
                self.step()
            with contextlib.suppress(queue.Empty):
                ev = self.events.get(timeout=0.02)
                with self._guard(self.plants.get(ev[1]), f"event_{ev[0]}"):
                    self._handle_event(ev)

    def step(self) -> None:
        """One pass: events, discoveries, sealing and scheduling, finished analyses."""
        while True:
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                break
            with self._guard(self.plants.get(ev[1]), f"event_{ev[0]}"):
                self._handle_event(ev)
        now = time.monotonic()
        for plant in list(self.plants.values()):
            with self._guard(plant, "advance"):
                if plant.ready:
                    self._advance(plant)
                elif not plant.discovering and now >= plant.next_discovery:
                    with plant.lock:
                        wanted = bool(
                            plant.pending or plant.incoming_models or plant.publisher_alive
                        )
                    if wanted:
                        self._discover(plant, refresh=False)
        self._collect()
        if now - self._last_health > 1.0:
            self._last_health = now
            for plant in list(self.plants.values()):
                if plant.ready:
                    with self._guard(plant, "health"):
                        self.session.put(
                            keys(self.prefix, plant.id).health,
                            json.dumps(self._health(plant)).encode(),
                        )

    @contextlib.contextmanager
    def _guard(self, plant: LivePlant | None, stage: str) -> Iterator[None]:
        """Contain an error of one plant's processing: counted, reported, the loop goes on.

        The plant's analysis window restarts (:meth:`LivePlant.fault`); the other plants
        are untouched. An error outside any plant is counted in :attr:`faults`.
        """
        try:
            yield
        except Exception as err:
            if plant is None:
                self.faults += 1
                return
            plant.fault(stage, err)
            with contextlib.suppress(Exception):
                self._emit(
                    plant.id,
                    {"event": "plant_fault", "stage": stage, "error": repr(err)[:500]},
                    keys(self.prefix, plant.id).monitor_event,
                )

    def _emit(self, plant: str, event: dict[str, Any], key: str | None = None) -> None:
        for sink in self.sinks:
            sink.event(plant, event)
        if key is not None:
            self.session.put(key, json.dumps({"schema": 1, "plant": plant, **event}).encode())

    def _handle_event(self, ev: tuple[Any, ...]) -> None:
        kind, plant_id = ev[0], ev[1]
        if kind == "health":
            self._answer_health(ev[2])
            return
        if kind == "members":
            self._rebalance()
            return
        plant = self._plant(plant_id)
        if plant is None:
            return
        k = keys(self.prefix, plant_id)
        if kind == "alive":
            alive = bool(ev[2])
            was = plant.publisher_alive
            plant.publisher_alive = alive
            if not alive and was is not False:
                self._emit(plant_id, {"event": "publisher_lost"}, k.monitor_event)
            elif alive and was is False:
                self._emit(plant_id, {"event": "publisher_back"}, k.monitor_event)
                if plant.ready and not plant.discovering:
                    self._discover(plant, refresh=True)
        elif kind == "controller":
            msg = ev[2]
            self._emit(
                plant_id,
                {
                    "event": f"controller_{msg.kind}",
                    "proposal_id": msg.proposal_id,
                    "version": msg.version,
                    "reason": msg.reason,
                },
                k.monitor_event,
            )
            if msg.kind == "refused" and msg.proposal_id:
                with contextlib.suppress(StoreError):
                    self.store.transition(
                        msg.proposal_id,
                        to="refused",
                        who="controller",
                        note=msg.reason,
                        allowed_from=("approved",),
                    )

    def _rebalance(self) -> None:
        """After a membership change: hand over the plants now assigned to another monitor,
        and take up at once (model and history queries) those now assigned to this one."""
        for plant in list(self.plants.values()):
            if self._serves(plant.id):
                continue
            self.unserved.add(plant.id)
            if plant.streams is not None and plant.schedule is not None:
                self.store.save_resume(
                    plant.id, plant.streams.sealed, max(plant.resume_analysed, -1)
                )
            token = self.tokens.pop(plant.id, None)
            if token is not None:
                with contextlib.suppress(zenoh.ZError):
                    token.undeclare()
            with self.plants_lock:
                self.plants.pop(plant.id, None)
            self._routes.clear()
            assert self.membership is not None
            self._emit(plant.id, {"event": "released", "owner": self.membership.owner(plant.id)})
        for plant_id in [p for p in self.unserved if self._serves(p)]:
            self.unserved.discard(plant_id)
            taken = self._plant(plant_id)
            if taken is not None and not taken.ready and not taken.discovering:
                self._discover(taken, refresh=False)

    def _collect(self) -> None:
        still = []
        for plant_id, fut, refresh in self.found:
            if not fut.done():
                still.append((plant_id, fut, refresh))
                continue
            plant = self.plants.get(plant_id)
            if plant is None:  # released to another monitor meanwhile
                continue
            plant.discovering = False
            try:
                model, history = fut.result()
            except Exception as err:  # a failed query: try again later
                plant.next_discovery = time.monotonic() + 1.0
                self._emit(plant_id, {"event": "discovery_failed", "error": str(err)})
                continue
            try:
                if refresh and plant.ready:
                    self._refresh(plant, history)
                else:
                    self._apply_discovery(plant, model, history)
            except Exception as err:  # start the plant over: discovery again, later
                plant.fault("discovery", err)
                plant.unbuild()
                plant.next_discovery = time.monotonic() + 1.0
                self._emit(plant_id, {"event": "plant_fault", "stage": "discovery"})
        self.found = still
        while self.running and self.running[0][1].done():
            task, fut = self.running.pop(0)
            try:
                detection, update = fut.result()
            except Exception as err:  # an analysis that failed outside the plugin guards
                self._emit(
                    task.plant,
                    {
                        "event": "analysis_failed",
                        "to_seq": task.decision.to_seq,
                        "error": repr(err),
                    },
                )
                continue
            if task.plant in self.plants:
                with self._guard(self.plants[task.plant], "publish"):
                    self._finished(task, detection, update)
