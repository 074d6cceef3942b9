"""The monitor daemon: subscribes to plants over Zenoh, analyses their windows, publishes.

Threads and what they may do:

* The ingest thread (:meth:`Daemon._drain`) takes the samples from the subscriber's
  FIFO; it and the Zenoh callback threads only decode samples and write them into a
  plant's ring (under the plant's lock), or hand a model message, controller event,
  liveliness change or health query to the main loop's queue. They never call Zenoh.
* The main loop (:meth:`Daemon.run`) seals rows, follows the model version, decides
  analyses (:class:`~monitor.service.scheduler.PlantSchedule`), publishes verdicts,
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
start made (analyses a restarted daemon already recorded are not run again).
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
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from monitor.analysis import Analysis, DetectionOutcome, UpdateOutcome, build_analysis
from monitor.config import Config
from monitor.service import gate
from monitor.service.membership import Membership
from monitor.service.payload import (
    ApprovedModel,
    ElementParams,
    HistoryReply,
    ModelMessage,
    PayloadError,
    decode_event,
    decode_history,
    decode_model,
    encode_approved,
)
from monitor.service.plant import LivePlant, in_force
from monitor.service.scheduler import Decision, cut, gate_verdicts
from monitor.service.sinks import Sink
from monitor.service.store import Proposal, Store, StoreError
from monitor.service.streams import RingOverrun
from monitor.service.transport import keys
from monitor.window import Window

__all__ = ["Daemon"]

MAX_PLANTS = 10_000
IGNORED = ("monitor", "alive", "history")
BACKFILL_CHUNK = 720
MAX_ROUTES = 100_000
FIFO_DEPTH = 10_000  # samples; a full FIFO blocks Zenoh (reliable, blocking: no loss)
IDLE_MIN_S, IDLE_MAX_S = 0.0001, 0.005


@dataclass(frozen=True)
class _Task:
    plant: str
    decision: Decision
    window: Window
    model: ModelMessage


class _Pool:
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


class _Ring:
    """A plant's ring read under its lock (the callback thread writes other rows)."""

    def __init__(self, plant: LivePlant) -> None:
        self.plant = plant

    def rows(self, a: int, b: int) -> np.ndarray:
        assert self.plant.streams is not None
        with self.plant.lock:
            return self.plant.streams.rows(a, b)


def _analyse(analysis: Analysis, task: _Task) -> tuple[DetectionOutcome, UpdateOutcome | None]:
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        window = cut(task.window, task.decision)
        detection = analysis.detect(window)
        update = analysis.update(window, detection)
    return detection, update


class Daemon:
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
        # to this one, release those it hands over (see monitor/service/membership.py).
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
        self.events: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()
        self.worker = _Pool(1, "mpm-analysis")
        self.discovery = _Pool(2, "mpm-discovery")
        self.running: list[tuple[_Task, Future[Any]]] = []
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

    def _drain(self) -> None:
        """The ingest thread: take samples from the subscriber's FIFO, write them.

        Measured faster than a Python callback per put (``mpm bench``; the README has
        the figures). When the FIFO is empty it sleeps, 0.1 ms doubling to 5 ms while
        idle. An error in one sample's handling is counted (``ingest_faults``); the
        thread goes on.
        """
        sub, on = self._samples_sub, self._on_sample
        idle = IDLE_MIN_S
        while self._draining:
            try:
                while self._draining and (sample := sub.try_recv()) is not None:
                    on(sample)
                    idle = IDLE_MIN_S
            except Exception:
                self.ingest_faults += 1
                continue
            time.sleep(idle)
            idle = min(2 * idle, IDLE_MAX_S)

    def close(self) -> None:
        """Stop workers, flush resume positions, undeclare (the session is the caller's)."""
        if self._drainer is not None:
            self._draining = False
            self._drainer.join(5)
            with contextlib.suppress(zenoh.ZError):
                self._samples_sub.undeclare()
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

    # -- Zenoh callbacks (no Zenoh calls here) -------------------------------------------

    def _serves(self, plant_id: str) -> bool:
        return self.membership is None or self.membership.owns(plant_id)

    def _plant(self, plant_id: str) -> LivePlant | None:
        p = self.plants.get(plant_id)
        if p is None:
            if not self._serves(plant_id):
                self.unserved.add(plant_id)
                return None
            with self.plants_lock:
                p = self.plants.get(plant_id)
                if p is None:
                    if len(self.plants) >= MAX_PLANTS:
                        return None
                    p = self.plants[plant_id] = LivePlant(plant_id, self.settings)
        return p

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        route = self._routes.get(key)
        if route is None:
            self._on_other(sample, key)
            return
        plant, signal, name = route
        self._n += 1
        ts = None
        if self._n % self.timestamp_every == 0 and sample.timestamp is not None:
            ts = sample.timestamp.get_time().timestamp()
        plant.ingest(signal, sample.payload.to_bytes(), ts, name)

    def _on_other(self, sample: zenoh.Sample, key: str) -> None:
        """A key not seen yet as a served plant's signal: parse it (and remember signals)."""
        parts = key[len(self.prefix) + 1 :].split("/")
        if len(parts) < 2 or parts[1] in IGNORED:
            return
        plant = self._plant(parts[0])
        if plant is None:
            if self._serves(parts[0]):
                self.unknown_plant_drops += 1
            return
        kind = parts[1:]
        if kind[0] in ("mv", "cv", "sp") and len(kind) == 2:
            if len(self._routes) >= MAX_ROUTES:  # many distinct (hostile) keys: start over
                self._routes.clear()
            self._routes[key] = (plant, f"{kind[0]}/{kind[1]}", kind[1])
            self._on_sample(sample)
        elif kind == ["model"]:
            try:
                plant.add_model(decode_model(sample.payload.to_bytes()))
            except PayloadError as err:
                with plant.lock:
                    plant.early_drops[f"model_{err.reason}"] += 1
                return
            self.events.put(("model", parts[0]))
        elif kind == ["model", "events"]:
            try:
                self.events.put(("controller", parts[0], decode_event(sample.payload.to_bytes())))
            except PayloadError as err:
                with plant.lock:
                    plant.early_drops[f"event_{err.reason}"] += 1
        elif kind != ["model", "approved"]:
            with plant.lock:
                plant.early_drops["unknown_key"] += 1

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr)[len(self.prefix) + 1 :].split("/")
        self.events.put(("alive", parts[0], sample.kind == zenoh.SampleKind.PUT))

    def _on_health(self, query: zenoh.Query) -> None:
        self.events.put(("health", "", query))  # answered by the main loop

    def _health(self, plant: LivePlant) -> dict[str, Any]:
        """The plant's health, with the errors the daemon caught outside any plant."""
        return {
            **plant.health(),
            "monitor_faults": {"loop": self.faults, "ingest": self.ingest_faults},
        }

    def _answer_health(self, query: zenoh.Query) -> None:
        with query:  # finalised here, after the replies
            for plant in list(self.plants.values()):
                k = keys(self.prefix, plant.id).health
                if zenoh.KeyExpr(k).intersects(query.key_expr):
                    query.reply(k, json.dumps(self._health(plant)).encode())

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

    # -- discovery and backfill -------------------------------------------------------------

    def _discover(self, plant: LivePlant, *, refresh: bool) -> None:
        plant.discovering = True
        fut = self.discovery.submit(self._fetch, plant.id)
        self.found.append((plant.id, fut, refresh))

    def _fetch(self, plant_id: str) -> tuple[ModelMessage | None, HistoryReply | None]:
        k = keys(self.prefix, plant_id)
        model = None
        for reply in self.session.get(k.model, timeout=2.0):
            if reply.ok is not None:
                try:
                    model = decode_model(reply.ok.payload.to_bytes())
                except PayloadError:
                    continue
        history = None
        for reply in self.session.get(k.history, timeout=5.0):
            if reply.ok is not None:
                try:
                    history = decode_history(reply.ok.payload.to_bytes())
                except PayloadError:
                    continue
        return model, history

    def _apply_discovery(
        self, plant: LivePlant, model: ModelMessage | None, history: HistoryReply | None
    ) -> None:
        with plant.lock:
            candidates = [*plant.incoming_models]
            plant.incoming_models.clear()
        if model is not None:
            candidates.append(model)
        if history is not None:
            candidates.extend(history.model_versions)
        if not candidates:
            plant.next_discovery = time.monotonic() + 1.0
            return
        candidates.sort(key=lambda m: m.version)
        first_live = self._first_pending_seq(plant)
        if history is None and first_live is None:
            with plant.lock:
                plant.incoming_models.extend(candidates)
            plant.next_discovery = time.monotonic() + 1.0
            return
        start = history.seq_from if history is not None else int(first_live or 0)
        initial = [m for m in candidates if m.active_from_seq <= start] or candidates[:1]
        plant.build(initial[-1], history, start)
        later = [m for m in candidates if m.version > initial[-1].version]
        with plant.lock:
            plant.incoming_models.extend(later)
        for m in initial[-1:]:
            self._record_model(plant, m)
        resume = self.store.resume(plant.id)
        plant.resume_analysed = resume["last_analysed_seq"] if resume else -1
        self._emit(
            plant.id,
            {
                "event": "plant",
                "model_version": initial[-1].version,
                "backfill": None
                if history is None
                else {"from_seq": history.seq_from, "to_seq": history.seq_to},
                "resume_analysed_seq": plant.resume_analysed,
            },
        )
        if history is not None:
            self._backfill(plant, history)
        plant.replay_pending()
        self.tokens[plant.id] = self.session.liveliness().declare_token(
            keys(self.prefix, plant.id).alive_monitor
        )

    def _backfill(self, plant: LivePlant, history: HistoryReply) -> None:
        rows = plant.history_rows(history)
        assert plant.streams is not None
        for a in range(0, rows.shape[0], BACKFILL_CHUNK):
            with plant.lock:
                plant.streams.write_rows(history.seq_from + a, rows[a : a + BACKFILL_CHUNK])
            self._advance(plant)

    def _refresh(self, plant: LivePlant, history: HistoryReply | None) -> None:
        """The publisher came back: fill what was missed, or start over on a new run.

        It is the same run (a controller resumed from its state, possibly a little behind
        what was published) when its history agrees with the rows held; otherwise (a new
        run from seq 0, other values) the plant is rebuilt from its history.
        """
        assert plant.streams is not None
        if history is None:
            return
        rows = plant.history_rows(history)
        streams = plant.streams
        lo = max(history.seq_from, streams.head - streams.capacity + 1, streams.first)
        hi = min(history.seq_to, streams.sealed + 1)
        same = False
        if hi > lo:
            a = max(lo, hi - 100)
            with plant.lock:
                held = streams.rows(a, hi)
            theirs = rows[a - history.seq_from : hi - history.seq_from]
            full = ~np.isnan(held).any(axis=1)  # rows with a gap say nothing either way
            same = bool(full.any()) and bool(np.array_equal(held[full], theirs[full]))
        if not same and streams.sealed >= 0:
            self._emit(plant.id, {"event": "publisher_restarted", "seq_to": history.seq_to})
            with plant.lock:
                plant.streams = None
                plant.pending.clear()
            plant.schedule = None
            plant.model = None
            plant.resume_analysed = -1
            self.store.save_resume(plant.id, -1, -1)
            self._apply_discovery(plant, None, history)
            return
        first = max(history.seq_from, streams.sealed + 1)
        if first < history.seq_to:
            with plant.lock:
                streams.write_rows(first, rows[first - history.seq_from :])

    def _first_pending_seq(self, plant: LivePlant) -> int | None:
        from monitor.service.payload import decode_sample

        seqs = []
        with plant.lock:
            for _, payload in list(plant.pending)[:1000]:
                try:
                    seqs.append(decode_sample(payload).seq)
                except PayloadError:
                    continue
        return min(seqs) if seqs else None

    # -- sealing, models, decisions ----------------------------------------------------------

    def _record_model(self, plant: LivePlant, m: ModelMessage) -> None:
        matrix = m.to_matrix()
        if self.store.record_model(
            plant.id, m.version, m.active_from_seq, matrix.as_dict(), m.proposal_id
        ):
            self._emit(
                plant.id,
                {
                    "event": "model",
                    "version": m.version,
                    "active_from_seq": m.active_from_seq,
                    "proposal_id": m.proposal_id,
                },
                keys(self.prefix, plant.id).monitor_event,
            )

    def _advance(self, plant: LivePlant) -> None:
        assert plant.streams is not None and plant.schedule is not None
        with plant.lock:
            s0, s1 = plant.streams.seal()
            models = sorted(plant.incoming_models, key=lambda m: m.version)
            plant.incoming_models.clear()
        current = plant.model.version if plant.model else 0
        queue_ = [m for m in models if m.version > current]
        ring = _Ring(plant)
        try:
            while True:
                if queue_ and queue_[0].active_from_seq <= s0:
                    m = queue_.pop(0)
                    plant.schedule.set_model(in_force(m))
                    plant.model = m
                    self._record_model(plant, m)
                    continue
                if s0 >= s1:
                    break
                stop = min(s1, queue_[0].active_from_seq) if queue_ else s1
                try:
                    rows = ring.rows(s0, stop)
                    for sink in self.sinks:
                        sink.samples(plant.id, s0, rows, plant.streams.signals)
                    for decision, window in plant.schedule.feed(s0, rows, ring):
                        self._decided(plant, decision, window)
                except RingOverrun:  # the loop fell behind the callbacks: skip ahead
                    first = plant.skip_ahead(s0, s1)
                    self._emit(plant.id, {"event": "overrun", "from_seq": s0, "to_seq": first})
                    s0 = first
                    continue
                s0 = stop
        finally:
            if queue_:
                with plant.lock:
                    plant.incoming_models[:0] = queue_

    def _decided(self, plant: LivePlant, decision: Decision, window: Window | None) -> None:
        if decision.analyse and window is not None:
            if decision.to_seq <= plant.resume_analysed:
                return
            assert plant.model is not None
            task = _Task(plant.id, decision, window, plant.model)
            self.running.append((task, self.worker.submit(_analyse, self.analysis, task)))
            return
        if decision.reason != plant.last_skip:
            plant.last_skip = decision.reason
            self._emit(
                plant.id,
                {
                    "event": "skip",
                    "reason": decision.reason,
                    "to_seq": decision.to_seq,
                    "from_seq": decision.from_seq,
                },
            )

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

    # -- results -------------------------------------------------------------------------------

    def _finished(
        self, task: _Task, detection: DetectionOutcome, update: UpdateOutcome | None
    ) -> None:
        plant = self.plants[task.plant]
        d = task.decision
        T = task.model.sample_time_h
        verdict: dict[str, Any] = {
            "schema": 1,
            "plant": plant.id,
            "status": "analysed" if detection.result is not None else "error",
            "model_version": task.model.version,
            "window": {
                "from_seq": d.from_seq,
                "to_seq": d.to_seq,
                "from_t_h": d.from_seq * T,
                "to_t_h": d.to_seq * T,
                "span": d.reason,
            },
            "t_h": d.to_seq * T,
            "last_move_seq": d.last_move_seq,
            "detector": detection.detector,
            "analysis_s": detection.seconds + (update.seconds if update else 0.0),
            "flagged": detection.flagged,
            "proposal_id": None,
        }
        if detection.result is not None:
            verdict["excitation_ok"] = detection.excitation_ok
            verdict["elements"] = gate_verdicts(detection.result)
        else:
            verdict["error"] = detection.error
        proposal = self._propose(plant, task, detection, update)
        if proposal is not None:
            verdict["proposal_id"] = proposal.id
        plant.analyses += 1
        plant.last_verdict = verdict
        plant.resume_analysed = max(plant.resume_analysed, d.to_seq)
        self.store.record_verdict(plant.id, verdict)
        assert plant.streams is not None
        self.store.save_resume(plant.id, plant.streams.sealed, plant.resume_analysed)
        self.session.put(keys(self.prefix, plant.id).verdict, json.dumps(verdict).encode())
        for sink in self.sinks:
            sink.analysis(plant.id, verdict)
            detail = getattr(sink, "analysis_detail", None)  # the Rerun sink's richer view
            if detail is not None:
                detail(plant.id, verdict, task.window, detection, update)
        if proposal is not None and self.auto_approve and not self.auto_approved:
            self._auto_approve(plant, proposal)

    def _propose(
        self,
        plant: LivePlant,
        task: _Task,
        detection: DetectionOutcome,
        update: UpdateOutcome | None,
    ) -> Proposal | None:
        if update is None or update.result is None or not update.result.elements:
            return None
        op = task.model.to_operating_point()
        base = {
            "model": task.window.model.as_dict(),
            "operating_point": {
                k: getattr(op, k).tolist() for k in ("u0", "u_min", "u_max", "y0", "y_min", "y_max")
            },
        }
        proposal, created = self.store.upsert_proposal(
            plant=plant.id,
            base_version=task.model.version,
            flagged=detection.flagged,
            window=(task.decision.from_seq, task.decision.to_seq),
            t_h=task.decision.to_seq * task.model.sample_time_h,
            elements={n: e.as_dict() for n, e in update.result.elements.items()},
            base_model=base,
            detection=detection.as_dict(),
            update=update.as_dict(),
        )
        body = {"event": "proposal", "created": created, **proposal.as_dict()}
        self._emit(plant.id, body, keys(self.prefix, plant.id).proposal)
        return proposal

    def _auto_approve(self, plant: LivePlant, proposal: Proposal) -> None:
        try:
            gate.approve(
                self.store,
                proposal.id,
                who=f"{self.approver} (auto-approve)",
                note="mpm monitor --auto-approve",
                publish=self.publish_approved,
            )
        except StoreError as err:
            self._emit(plant.id, {"event": "auto_approve_refused", "reason": str(err)})
            return
        self.auto_approved = True
        self._emit(plant.id, {"event": "approved", "proposal_id": proposal.id, "auto": True})

    def publish_approved(self, proposal: Proposal, who: str, note: str) -> None:
        """Put the ApprovedModel of ``proposal`` on ``<prefix>/<plant>/model/approved``."""
        put_approved(self.session, self.prefix, proposal, who, note)


def approved_message(proposal: Proposal, who: str, note: str) -> ApprovedModel:
    """The ApprovedModel the controller receives for ``proposal`` (all nine elements)."""
    return ApprovedModel(
        schema=1,
        plant=proposal.plant,
        proposal_id=proposal.id,
        approver=who,
        base_version=proposal.base_version,
        elements={n: ElementParams(**p) for n, p in gate.approved_elements(proposal).items()},
        note=note,
    )


def put_approved(
    session: zenoh.Session, prefix: str, proposal: Proposal, who: str, note: str
) -> None:
    session.put(
        keys(prefix, proposal.plant).approved,
        encode_approved(approved_message(proposal, who, note)),
    )
