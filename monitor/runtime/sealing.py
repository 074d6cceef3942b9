"""How the daemon moves a plant on: sealed rows to the sinks and the schedule, model
versions followed at the sample they take effect, analyses handed to the worker.

The main loop calls :meth:`Sealing.advance` for every ready plant on every pass and
takes the analyses back from :meth:`Sealing.finished`; an analysis the store says was
already run (a restarted daemon) is not run again. Conflicts the ring found since the
last pass are reported first (and published verdicts they touch withdrawn), so no
window decided afterwards holds them. The analyses run on the worker pool
(:mod:`~monitor.runtime.pool`) in any order; they come back in the order they were
handed over within each plant.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from concurrent.futures import Future
from typing import Any

from monitor.analysis import Analysis
from monitor.runtime.plant import LivePlant, in_force
from monitor.runtime.pool import AnalysisPool, InProcess
from monitor.runtime.scheduler import Decision
from monitor.runtime.sinks import Reporter
from monitor.runtime.streams import RingOverrun
from monitor.runtime.workers import Ring, Task
from monitor.store.database import Store
from monitor.store.outbox import Outbox
from monitor.window import Window
from monitor.wire.payload import ModelMessage
from monitor.wire.transport import keys
from sim.model_messages import message_matrix

__all__ = ["Sealing"]


class Sealing:
    """Seals each plant's rows, follows its model versions and schedules its analyses.

    Parameters
    ----------
    prefix : first chunk of every key.
    store : where model versions are recorded.
    report : the sinks and the bus.
    analysis : the detector and updater run on every window worth analysing.
    outbox : the store's writes, kept while it cannot take them (default: its own).
    pool : the analysis workers (default: one thread running ``analysis``).

    Attributes
    ----------
    worker : the analysis workers.
    running : the analyses handed to them, oldest first.
    """

    def __init__(
        self,
        prefix: str,
        store: Store,
        report: Reporter,
        analysis: Analysis,
        *,
        outbox: Outbox | None = None,
        pool: AnalysisPool | None = None,
    ) -> None:
        self.prefix = prefix
        self.store = store
        self.outbox = outbox or Outbox(store)
        self.report = report
        self.analysis = analysis
        self.worker: AnalysisPool = pool or InProcess(analysis)
        self.running: list[tuple[Task, Future[Any]]] = []
        self._queued: set[tuple[str, str, int, int]] = set()  # the store's verdict keys

    def record_model(self, plant: LivePlant, m: ModelMessage) -> None:
        """Store a model version the plant now runs and announce it (once per version)."""
        matrix = message_matrix(m).as_dict()

        def recorded(new: bool) -> None:
            if new:
                self._model_event(plant, m)

        self.outbox.write(
            "model",
            lambda s: s.record_model(
                plant.id, m.version, m.active_from_seq, matrix, m.proposal_id, m.run_id or ""
            ),
            recorded,
        )

    def _model_event(self, plant: LivePlant, m: ModelMessage) -> None:
        self.report.event(
            plant.id,
            {
                "event": "model",
                "version": m.version,
                "active_from_seq": m.active_from_seq,
                "proposal_id": m.proposal_id,
            },
            keys(self.prefix, plant.id).monitor_event,
        )

    def advance(self, plant: LivePlant) -> None:
        """Seal the rows written since the last pass and feed them to the schedule."""
        assert plant.streams is not None and plant.schedule is not None
        with plant.lock:
            s0, s1 = plant.streams.seal()
            models = sorted(plant.incoming_models, key=lambda m: m.version)
            plant.incoming_models.clear()
        conflict = plant.take_conflicts()
        if conflict is not None:
            self.conflicted(plant, conflict)
        current = plant.model.version if plant.model else 0
        queue_ = [m for m in models if m.version > current]
        ring = Ring(plant)
        try:
            while True:
                if queue_ and queue_[0].active_from_seq <= s0:
                    m = queue_.pop(0)
                    plant.schedule.set_model(in_force(m))
                    plant.model = m
                    self.record_model(plant, m)
                    continue
                if s0 >= s1:
                    break
                stop = min(s1, queue_[0].active_from_seq) if queue_ else s1
                try:
                    rows = ring.rows(s0, stop)
                    self.report.samples(plant.id, s0, rows, plant.streams.signals)
                    for decision, window in plant.schedule.feed(s0, rows, ring):
                        self.decided(plant, decision, window)
                except RingOverrun:  # the loop fell behind the callbacks: skip ahead
                    first = plant.skip_ahead(s0, s1)
                    self.report.event(
                        plant.id, {"event": "overrun", "from_seq": s0, "to_seq": first}
                    )
                    s0 = first
                    continue
                s0 = stop
        finally:
            if queue_:
                with plant.lock:
                    plant.incoming_models[:0] = queue_

    def conflicted(self, plant: LivePlant, conflict: dict[str, Any]) -> None:
        """Report a conflict; withdraw the published verdicts (and pending proposals) it
        touches: their windows held rows whose values are in doubt."""
        self.report.event(plant.id, conflict, keys(self.prefix, plant.id).monitor_event)
        note = f"window holds conflicting samples at seq {conflict['first_seq']}.."
        note += str(conflict["last_seq"])
        for w in conflict["withdrawn"]:
            args = (plant.id, w["model_version"], w["to_seq"], w["proposal_id"], note, plant.run_id)
            self.outbox.write("withdraw", functools.partial(_withdraw, args=args))

    def decided(self, plant: LivePlant, decision: Decision, window: Window | None) -> None:
        """Hand an analysis to the worker, or report why the window is skipped."""
        if decision.analyse and window is not None:
            if decision.to_seq <= plant.resume_analysed:
                return
            assert plant.model is not None
            task = Task(plant.id, decision, window, plant.model, plant.run_id)
            if (key := _key(task)) in self._queued:  # replayed (rediscovery) while it runs
                return
            self._queued.add(key)
            self.running.append((task, self.worker.submit(task)))
            return
        if decision.reason != plant.last_skip:
            plant.last_skip = decision.reason
            self.report.event(
                plant.id,
                {
                    "event": "skip",
                    "reason": decision.reason,
                    "to_seq": decision.to_seq,
                    "from_seq": decision.from_seq,
                },
            )

    def finished(self) -> Iterator[tuple[Task, Future[Any]]]:
        """The analyses done since the last call, each plant's in the order they were
        handed over (one plant's unfinished analysis holds back only its own)."""
        waiting: set[str] = set()
        kept: list[tuple[Task, Future[Any]]] = []
        done: list[tuple[Task, Future[Any]]] = []
        for task, fut in self.running:
            if task.plant not in waiting and fut.done():
                done.append((task, fut))
            else:
                waiting.add(task.plant)
                kept.append((task, fut))
        self.running = kept
        for task, _ in done:
            self._queued.discard(_key(task))
        yield from done

    def close(self) -> None:
        """Stop the analysis workers (a running analysis is abandoned)."""
        self.worker.shutdown()

    def join(self, deadline: float) -> bool:
        """Wait until ``deadline`` (``time.monotonic()``) for the analysis workers to end."""
        return self.worker.join(deadline)


def _key(task: Task) -> tuple[str, str, int, int]:
    """The store's key of the verdict ``task`` makes (plant, run, model version, window end)."""
    return (task.plant, task.run_id, task.model.version, task.decision.to_seq)


def _withdraw(store: Store, *, args: tuple[str, int, int, str | None, str, str]) -> None:
    store.withdraw(*args)
