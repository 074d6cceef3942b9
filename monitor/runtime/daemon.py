"""The monitor daemon: subscribes to plants over Zenoh, analyses their windows, publishes.

Its lifecycle is :meth:`Daemon.start` (declare on the bus), :meth:`Daemon.run` (the
main loop, until ``should_exit`` is set), :meth:`Daemon.close` (stop the parts, flush
resume positions, undeclare) and :meth:`Daemon.join` (wait for its threads, with a
deadline). What it does is done by the parts it owns, each given what it needs:

* :class:`~.ingest.Ingest`, on the ingest thread and the Zenoh callback threads, only
  routes samples into the plants' rings or hands messages to the main loop's queue. It
  never calls Zenoh.
* :class:`~.sealing.Sealing` seals rows, follows the model version and decides
  analyses (:class:`~monitor.runtime.scheduler.PlantSchedule`); the analysis worker
  processes (:class:`~.pool.ProcessPool`, ``[monitor] analysis_workers``, BLAS at one
  thread each) run the configured detector and updater
  (:class:`~monitor.analysis.Analysis`) on window snapshots, so ingest never waits for
  an analysis.
* :class:`~.discovery.Discovery` asks a new (or returning) plant's controller for its
  model and its historian for the history (``mpm/<plant>/model``,
  ``mpm/<plant>/history``) on a small pool, backfills its window and replays the checks
  over it, so a monitor that joins late or restarts makes the decisions one that
  watched from the start made (analyses a restarted daemon already recorded are not run
  again).
* :class:`~.results.Results` turns finished analyses into verdicts and proposals;
  :class:`~.health.Health` publishes and answers the plants' health.

They share the :class:`~.registry.PlantRegistry` (the served plants), the
:class:`~.sinks.Reporter` (sinks and bus) and the :class:`~.health.Faults` counters.
The main loop runs every part's main-loop work; the CLI's signal handlers only set
``should_exit``.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import socket
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from typing import Any

import zenoh

from monitor.analysis import Analysis, build_analysis
from monitor.config import Config
from monitor.evidence import AlarmBudget, EvidenceLedger
from monitor.gate import approval as gate
from monitor.operations.keys import signer_for, trust_for
from monitor.runtime.discovery import Discovery
from monitor.runtime.health import Faults, Health
from monitor.runtime.ingest import Ingest
from monitor.runtime.membership import Membership
from monitor.runtime.plant import LivePlant
from monitor.runtime.pool import AnalysisPool, ProcessPool
from monitor.runtime.registry import PlantRegistry
from monitor.runtime.results import Results, Signing
from monitor.runtime.sealing import Sealing
from monitor.runtime.sinks import Reporter, Sink
from monitor.store.database import Store, StoreError, StoreIOError
from monitor.store.outbox import Outbox
from monitor.wire.transport import keys

__all__ = ["Daemon"]


class Daemon:
    """The monitor of every plant matching ``plants`` (a key-expression chunk).

    Parameters
    ----------
    session : an open Zenoh session (the caller's: it closes it after :meth:`close`).
    config : the ``mpm.toml`` configuration (``[monitor]``, ``[analysis]``, ``[zenoh]``).
    store : the state directory's store.
    plants : which plants to serve (``*``: all).
    auto_approve : approve the first proposal (the demo).
    sinks : where events, verdicts and sealed rows are reported besides the bus.
    analysis : the detector and updater, run on one thread of this process (default:
        those of ``config``, run by ``config.monitor.analysis_workers`` processes, or on
        one thread when that is 0).
    membership : the monitors sharing plants (serve only those it assigns here).
    """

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
        self.config = config
        self.prefix = prefix = config.zenoh.prefix
        self.plants_expr = plants
        self.store = store
        self.id = uuid.uuid4().hex[:8]
        # queue.Queue, not SimpleQueue: on CPython 3.11 a SimpleQueue.get(timeout=...) that a
        # signal handler interrupts past its deadline waits forever (the SIGTERM handler runs
        # in this thread, so the process would never stop).
        self.events: queue.Queue[tuple[Any, ...]] = queue.Queue()
        self.faults = Faults()
        # Several monitors sharing plants: serve only the plants the membership assigns
        # to this one, release those it hands over (see monitor/runtime/membership.py).
        self.registry = PlantRegistry(config.monitor, membership)
        self.plants = self.registry.plants
        self.report = Reporter(session, sinks)
        self.sinks = self.report.sinks
        # Built here even for the worker processes: a bad plugin option fails at start.
        pool: AnalysisPool | None = None
        if analysis is None:
            analysis = build_analysis(config.analysis, source=config.source)
            workers = config.monitor.analysis_workers
            if workers > 0:
                pool = ProcessPool(workers, config.analysis, config.source)
        # Controller messages are believed only when signed by a trusted controller key;
        # proposals are signed with this monitor's key (monitor/wire/signing.py).
        self.trust = trust_for(config.zenoh)
        # Every store write of the daemon: kept in memory while the store cannot take it.
        self.outbox = Outbox(store)
        self._store_state = "ok"
        self.ingest = Ingest(prefix, self.registry, self.events, self.faults, self.trust)
        self.sealing = Sealing(prefix, store, self.report, analysis, outbox=self.outbox, pool=pool)
        self.discovery = Discovery(session, prefix, store, self.report, self.sealing, self.trust)
        self.results = Results(
            session,
            prefix,
            store,
            self.report,
            approver=gate.approver_identity(config.monitor.approver),
            auto_approve=auto_approve,
            evidence=EvidenceLedger(AlarmBudget(check_interval_h=config.monitor.check_interval_h)),
            signing=Signing(
                signer_for(config.zenoh, "monitor"),
                self.trust,
                approver_key=lambda: signer_for(config.zenoh, "approval"),
                max_change_factor=config.max_change_factor,
                horizon_steps=config.controller.prediction_horizon,
            ),
            outbox=self.outbox,
        )
        self._untrusted_reported: dict[str, float] = {}
        self.health = Health(
            session,
            prefix,
            self.registry,
            self.faults,
            monitor={
                "id": self.id,
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "state_dir": str(store.dir.resolve()),
            },
            running=lambda plant_id: sum(t.plant == plant_id for t, _ in self.sealing.running),
            outbox=self.outbox,
            unadmitted=self.ingest.unadmitted,
            pool=self.sealing.worker.counters,
        )
        self._declared: list[Any] = []

    # -- start -------------------------------------------------------------------------

    def start(self) -> None:
        """Start the analysis workers; declare the subscribers, the health queryable and
        the monitor's token."""
        self.sealing.worker.start()
        p, s = self.prefix, self.session
        self._declared = [
            *self.ingest.start(s, self.plants_expr),
            s.liveliness().declare_token(f"{p}/@monitors/{self.id}"),
        ]

    # -- loop --------------------------------------------------------------------------

    def run(self, should_exit: threading.Event) -> None:
        """The main loop: a pass, then wait briefly for an event; until ``should_exit``."""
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
        for plant in self.registry.served():
            with self._guard(plant, "advance"):
                if plant.ready:
                    self.sealing.advance(plant)
                elif not plant.discovering and now >= plant.next_discovery:
                    with plant.lock:
                        wanted = bool(
                            plant.pending or plant.incoming_models or plant.publisher_alive
                        )
                    if wanted:
                        self.discovery.discover(plant, refresh=False)
        self._collect()
        self._store()
        if self.health.due(now):
            unadmitted = self.ingest.unadmitted.report()
            if unadmitted is not None:
                self.report.event("", unadmitted)
            for plant in self.registry.served():
                if plant.ready:
                    with self._guard(plant, "health"):
                        self.health.publish(plant)

    def _store(self) -> None:
        """Retry the writes the store refused; report when it degrades and recovers."""
        self.outbox.flush()
        self.results.approve_filed()
        state = self.outbox.health()
        if state["state"] != self._store_state:
            self._store_state = state["state"]
            event = "store_degraded" if state["state"] == "degraded" else "store_recovered"
            self.report.event("", {"event": event, **state})

    @contextlib.contextmanager
    def _guard(self, plant: LivePlant | None, stage: str) -> Iterator[None]:
        """Contain an error of one plant's processing: counted, reported, the loop goes on.

        The plant's analysis window restarts (:meth:`LivePlant.fault`); the other plants
        are untouched. An error outside any plant is counted in ``faults.loop``.
        """
        try:
            yield
        except Exception as err:
            if plant is None:
                self.faults.loop += 1
                return
            plant.fault(stage, err)
            with contextlib.suppress(Exception):
                self.report.event(
                    plant.id,
                    {"event": "plant_fault", "stage": stage, "error": repr(err)[:500]},
                    keys(self.prefix, plant.id).monitor_event,
                )

    def _handle_event(self, ev: tuple[Any, ...]) -> None:
        kind, plant_id = ev[0], ev[1]
        if kind == "health":
            self.health.answer(ev[2])
            return
        if kind == "members":
            self._rebalance()
            return
        plant = self.registry.plants.get(plant_id)  # taken up on its controller's token
        if plant is None:
            return
        k = keys(self.prefix, plant_id)
        if kind == "alive":
            alive = bool(ev[2])
            was = plant.publisher_alive
            plant.publisher_alive = alive
            if not alive and was is not False:
                self.report.event(plant_id, {"event": "publisher_lost"}, k.monitor_event)
            elif alive and was is False:
                self.report.event(plant_id, {"event": "publisher_back"}, k.monitor_event)
                if plant.ready and not plant.discovering:
                    self.discovery.discover(plant, refresh=True)
        elif kind == "untrusted":
            # A forged controller message: counted per plant (health), reported at most
            # once a second per plant so a flood of them cannot flood the bus.
            now = time.monotonic()
            if now - self._untrusted_reported.get(plant_id, -math.inf) >= 1.0:
                self._untrusted_reported[plant_id] = now
                self.report.event(
                    plant_id,
                    {"event": "untrusted_message", "what": ev[2], "reason": ev[3]},
                    k.monitor_event,
                )
        elif kind == "controller":
            msg = ev[2]
            self.report.event(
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
                # The controller's refusal (signed) sends the proposal back to pending,
                # its reason in the audit trail: nothing it refuses can trap a proposal.
                self.outbox.write("decision", lambda s: _refused(s, msg.proposal_id, msg.reason))

    def _rebalance(self) -> None:
        """After a membership change: hand over the plants now assigned to another monitor,
        and take up at once (model and history queries) those now assigned to this one."""
        registry = self.registry
        for plant in registry.served():
            if registry.serves(plant.id):
                continue
            self._save_resume(plant)
            self.discovery.release(plant.id)
            registry.release(plant.id)
            self.ingest.forget_routes()
            assert registry.membership is not None
            owner = registry.membership.owner(plant.id)
            self.report.event(plant.id, {"event": "released", "owner": owner})
        for plant_id in [p for p in registry.unserved if registry.serves(p)]:
            registry.unserved.discard(plant_id)
            taken = registry.get(plant_id)
            if taken is not None and not taken.ready and not taken.discovering:
                self.discovery.discover(taken, refresh=False)

    def _collect(self) -> None:
        """Take up the plants whose discovery came back; publish the finished analyses."""
        self.discovery.collect(self.registry)
        for task, fut in self.sealing.finished():
            try:
                detection, update = fut.result()
            except Exception as err:  # an analysis that failed outside the plugin guards
                self.report.event(
                    task.plant,
                    {
                        "event": "analysis_failed",
                        "to_seq": task.decision.to_seq,
                        "error": repr(err),
                    },
                )
                continue
            plant = self.plants.get(task.plant)
            if plant is not None:
                with self._guard(plant, "publish"):
                    self.results.finished(plant, task, detection, update)

    def _save_resume(self, plant: LivePlant) -> None:
        if plant.streams is not None and plant.schedule is not None:
            sealed, analysed = plant.streams.sealed, max(plant.resume_analysed, -1)
            run = plant.run_id
            self.outbox.write(
                "resume",
                lambda s: s.save_resume(plant.id, sealed, analysed, run),
                key=f"resume/{plant.id}",
            )

    # -- stop --------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the parts, flush resume positions, undeclare (the session is the caller's)."""
        # The ingest thread stops writing now; its FIFO subscriber is undeclared with the
        # session (undeclaring it while the thread waits in ``recv`` is refused).
        self.ingest.stop()
        self.sealing.close()
        self.discovery.close()
        while True:  # finalise health queries still queued (their askers get no reply)
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                break
            if ev[0] == "health":
                with ev[2]:
                    pass
        for plant in self.registry.served():
            self._save_resume(plant)
        if not self.outbox.flush(force=True):  # the store still refuses: say what is lost
            self.report.event("", {"event": "store_unsaved", **self.outbox.health()})
        for obj in self._declared:
            with contextlib.suppress(zenoh.ZError):
                obj.undeclare()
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
        done = self.sealing.join(deadline) and self.discovery.join(deadline)
        return self.ingest.join(deadline) and done


def _refused(store: Store, proposal: str, reason: str) -> None:
    """Record the controller's refusal of an approved proposal (if it is approved): back
    to pending, the reason in its audit trail."""
    try:
        store.transition(
            proposal,
            to="pending",
            who="controller",
            note=f"refused by the controller: {reason}",
            allowed_from=("approved",),
            action="controller_refused",
        )
    except StoreIOError:
        raise  # the outbox keeps it for later
    except StoreError:
        pass  # not approved (any more): nothing to record
