"""``mpm sim``: a plant under MPC publishing its streams over Zenoh, sample by sample.

One key per signal (``<prefix>/<plant>/{mv,cv,sp}/<NAME>``, reliable, blocking
congestion control, timestamped), the active model on ``.../model`` (put on start and
on every change, and answered as a queryable), a bounded ``.../history`` queryable
standing in for the site historian, a liveliness token ``.../alive/controller``, and
approved models taken from ``.../model/approved`` and applied at a sample boundary
when the controller's gate admits them (:mod:`sim.approval_gate`; events on
``.../model/events``). Model announcements and replies, history replies and events are
signed with the controller's key (:mod:`monitor.wire.signing`).

Zenoh callbacks only put what they receive on one queue; the main loop answers
queries, checks approvals and steps the plant. Signals only set a flag, so SIGINT and
SIGTERM end the run within a sample (at most 0.1 s when paced) and the session is
closed on the way out. Lines on stdout are JSON objects, one per event; the first is
``{"event": "ready", ...}`` once everything is declared.
"""

from __future__ import annotations

import json
import math
import queue
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, Literal, TextIO

import zenoh

from monitor.wire.payload import (
    SCHEMA_VERSION,
    ControllerEvent,
    encode_event,
    encode_history,
    encode_model,
    encode_sample,
)
from monitor.wire.rows import ROW_KEY, encode_rows
from monitor.wire.signing import Signer, seal
from monitor.wire.transport import (
    Keys,
    ZenohSettings,
    history_range,
    keys,
    open_session,
    stream_publisher,
)
from sim.approval_gate import ControllerGate
from sim.live import LiveLoop
from sim.plan_execution import PlanExecutor
from sim.resume import RunState, load_state, replay, run_identity, save_state

__all__ = ["SimOptions", "SimPublisher"]

POLL_S = 0.1
"""Longest wait of the main loop between looks at the stop flag (s)."""
SAVE_EVERY_S = 1.0
"""How often the state file (if any) records the run's progress, wall seconds."""
JSON = zenoh.Encoding.APPLICATION_JSON


@dataclass(frozen=True)
class SimOptions:
    """How ``mpm sim`` runs (see ``mpm sim --help``).

    ``speed`` is the plant-time-to-wall-time ratio (1 = real time, 10 s a sample);
    ``None`` runs as fast as the subscribers keep up. ``duration_h`` ``None`` runs
    until a signal. ``history_h`` bounds what the history queryable serves.
    ``state_file`` makes a restarted simulator resume where it stopped (:mod:`sim.resume`).
    ``hold_at_h`` stops stepping at that plant time until an approved model has been
    applied (``mpm demo``: the second move then comes after the redesign even at full speed).
    ``row_key`` publishes each sample as one put on the plant's batched row key
    (:mod:`monitor.wire.rows`) instead of nine per-signal puts.
    """

    plant: str = "mill"
    speed: float | None = None
    duration_h: float | None = None
    history_h: float = 24.0
    wait_for_subscribers: bool = False
    linger: bool = False
    state_file: Path | None = None
    scenario_source: str = ""
    hold_at_h: float | None = None
    row_key: bool = False


WAIT_NOTE_S = 10.0
"""How often a sim held by ``--wait-for-subscribers`` says what it waits for (s)."""


class SimPublisher:
    """The plant side of the live service: a :class:`~sim.live.LiveLoop` on the bus."""

    def __init__(
        self,
        loop: LiveLoop,
        options: SimOptions,
        zenoh_settings: ZenohSettings,
        *,
        gate: ControllerGate,
        signer: Signer,
        out: TextIO = sys.stdout,
    ) -> None:
        self.loop = loop
        self.gate = gate
        self.signer = signer
        self.options = options
        self.zenoh_settings = zenoh_settings
        self.keys: Keys = keys(zenoh_settings.prefix, options.plant)
        self.out = out
        # queue.Queue, not SimpleQueue: on CPython 3.11 a SimpleQueue.get(timeout=...) that a
        # signal handler interrupts past its deadline waits forever (the SIGTERM handler runs
        # in this thread, so the process would never stop).
        self.inbox: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.stop_reason: str | None = None
        self.signalled_at: float | None = None  # monotonic s of the first signal
        self.published = 0
        self.state: RunState | None = None
        self.resumed_from = 0
        self.row_pub: zenoh.Publisher | None = None

    # -- outside world --------------------------------------------------------------------
    def emit(self, event: str, **fields: Any) -> None:
        """One JSON line on stdout (flushed: orchestrators and tests wait on them)."""
        self.out.write(json.dumps({"event": event, **fields}) + "\n")
        self.out.flush()

    def request_stop(self, reason: str = "signal") -> None:
        """Ask the main loop to finish (safe from a signal handler: it only sets a flag)."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        if self.signalled_at is None:
            self.signalled_at = time.monotonic()
        self.request_stop(signal.Signals(signum).name)

    # -- main -----------------------------------------------------------------------------
    def run(self) -> int:
        """Run until ``duration_h`` or a signal; returns the exit code (0)."""
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self._resume()
            with open_session(self.zenoh_settings) as session:
                self._serve(session)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
            self._save()
        # shutdown_s: signal -> state saved and session closed (what the 2 s bound is about;
        # the interpreter's exit after it is not the program's to control).
        took = None if self.signalled_at is None else time.monotonic() - self.signalled_at
        self.emit(
            "stopped",
            reason=self.stop_reason or "duration",
            samples=self.loop.n,
            shutdown_s=None if took is None else round(took, 3),
        )
        return 0

    def _resume(self) -> None:
        path = self.options.state_file
        if path is None:
            return
        identity = run_identity(self.loop, self.options.scenario_source)
        saved = load_state(path, identity)
        if saved is not None:
            replay(self.loop, saved)
            self.resumed_from = self.loop.n
            for _, approved in saved.approvals:
                self.gate.applied_now(approved.proposal_id)
            if saved.run_id is None:  # a state file from before run ids: named now
                saved.run_id = self.loop.run_id
        self.state = saved or RunState(identity=identity, run_id=self.loop.run_id)

    def _save(self) -> None:
        if self.state is not None and self.options.state_file is not None:
            self.state.next_seq = self.loop.n
            save_state(self.options.state_file, self.state)

    def _serve(self, session: zenoh.Session) -> None:
        k = self.keys
        loop = self.loop
        put = self.inbox.put

        def publisher(key: str) -> zenoh.Publisher:
            return stream_publisher(session, key)

        m = loop.model
        rows = self.options.row_key  # one put per sample on the row key (MVs, CVs, SPs)
        self.row_pub = publisher(f"{k.root}/{ROW_KEY}") if rows else None
        mv_pubs = [] if rows else [publisher(k.mv(name)) for name in m.mv_names]
        cv_pubs = [] if rows else [publisher(k.cv(name)) for name in m.cv_names]
        sp_pubs = [] if rows else [publisher(k.sp(name)) for name in m.cv_names]
        model_pub = publisher(k.model)
        event_pub = publisher(k.events)
        session.declare_queryable(k.model, lambda q: put(("model", q)), complete=True)
        session.declare_queryable(k.history, lambda q: put(("history", q)), complete=True)
        session.declare_subscriber(k.approved, lambda s: put(("approved", s.payload.to_bytes())))
        plan_key = f"{k.root}/plan/approved"
        session.declare_subscriber(plan_key, lambda s: put(("plan", s.payload.to_bytes())))
        if loop.plans is None:  # excitation plans: the controller verifies them itself
            loop.plans = PlanExecutor(
                self.gate.trust, plant=self.options.plant, sample_time_h=loop.sample_time_h,
                op=loop.op, cv_names=tuple(m.cv_names),
            )  # fmt: skip
        token = session.liveliness().declare_token(k.alive_controller)
        model_pub.put(self._model_payload(), timestamp=session.new_timestamp())
        self.emit(
            "ready",
            controller_key=self.signer.key_id,
            plant=self.options.plant,
            prefix=self.zenoh_settings.prefix,
            scenario=loop.scenario.name,
            model_version=loop.version,
            listen=list(self.zenoh_settings.listen),
            connect=list(self.zenoh_settings.connect),
            zid=str(session.zid()),
            sample_time_h=loop.sample_time_h,
            next_seq=loop.n,
            resumed=self.resumed_from > 0,
            run_id=loop.run_id,
        )
        try:
            if self.options.wait_for_subscribers:
                signal_pubs = mv_pubs + cv_pubs + sp_pubs + [p for p in [self.row_pub] if p]
                noted = -math.inf
                while self.stop_reason is None and not all(_matching(p) for p in signal_pubs):
                    if time.monotonic() - noted >= WAIT_NOTE_S:  # say why nothing happens
                        noted = time.monotonic()
                        self._note_waiting([p for p in signal_pubs if not _matching(p)])
                    self._handle_inbox(session, model_pub, event_pub, timeout=0.01)
            self._run_samples(session, mv_pubs, cv_pubs, sp_pubs, model_pub, event_pub)
            if self.options.linger and self.stop_reason is None:
                self.emit("done", samples=loop.n)
                while self.stop_reason is None:
                    self._handle_inbox(session, model_pub, event_pub, timeout=POLL_S)
        finally:
            token.undeclare()
            self._drain_queries()

    def _note_waiting(self, missing: list[zenoh.Publisher]) -> None:
        """The keys without a subscriber, as an event and a line on stderr."""
        names = [str(p.key_expr) for p in missing]
        self.emit("waiting_for_subscribers", missing=names)
        shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
        sys.stderr.write(
            f"mpm sim: --wait-for-subscribers: sample 0 held until every signal key has a "
            f"subscriber; none yet on {shown} (is mpm monitor running on this bus?)\n"
        )
        sys.stderr.flush()

    def _run_samples(
        self,
        session: zenoh.Session,
        mv_pubs: list[zenoh.Publisher],
        cv_pubs: list[zenoh.Publisher],
        sp_pubs: list[zenoh.Publisher],
        model_pub: zenoh.Publisher,
        event_pub: zenoh.Publisher,
    ) -> None:
        loop = self.loop
        T = loop.sample_time_h
        total = None if self.options.duration_h is None else round(self.options.duration_h / T)
        period = None if self.options.speed is None else T * 3600.0 / self.options.speed
        start = time.monotonic() - (0.0 if period is None else loop.n * period)
        inbox = self.inbox
        new_ts = session.new_timestamp
        next_save = time.monotonic() + SAVE_EVERY_S if self.state is not None else math.inf
        hold = None if self.options.hold_at_h is None else round(self.options.hold_at_h / T)
        held_version, holding = loop.version, False
        while self.stop_reason is None and (total is None or loop.n < total):
            if hold is not None and loop.n >= hold:
                if loop.version == held_version:
                    if not holding:
                        holding = True
                        self.emit("holding", seq=loop.n, t_h=loop.time_of(loop.n))
                    self._handle_inbox(session, model_pub, event_pub, timeout=POLL_S)
                    continue
                hold = None
                self.emit("resumed", seq=loop.n, version=loop.version)
                start = time.monotonic() - (0.0 if period is None else loop.n * period)
            if period is not None:
                wait = start + loop.n * period - time.monotonic()
                if wait > 0:
                    self._handle_inbox(session, model_pub, event_pub, timeout=min(wait, POLL_S))
                    continue
            if not inbox.empty():
                self._handle_inbox(session, model_pub, event_pub, timeout=None)
            n, y, u, r = loop.step()
            t_h = loop.time_of(n)
            ts = new_ts()
            if self.row_pub is not None:
                self.row_pub.put(encode_rows(n, t_h, [[*u, *y, *r]]), timestamp=ts)
            else:
                for pubs, values in ((cv_pubs, y), (mv_pubs, u), (sp_pubs, r)):
                    for pub, value in zip(pubs, values, strict=True):
                        pub.put(encode_sample(n, t_h, float(value)), timestamp=ts)
            self.published += 9
            if time.monotonic() >= next_save:
                self._save()
                next_save = time.monotonic() + SAVE_EVERY_S

    # -- inbox ------------------------------------------------------------------------------
    def _handle_inbox(
        self,
        session: zenoh.Session,
        model_pub: zenoh.Publisher,
        event_pub: zenoh.Publisher,
        timeout: float | None,
    ) -> None:
        """Handle what the callbacks queued: wait up to ``timeout`` for the first item."""
        handlers: dict[str, Callable[[Any], None]] = {
            "model": self._answer_model,
            "history": self._answer_history,
            "approved": lambda raw: self._on_approved(session, raw, model_pub, event_pub),
            "plan": self._on_plan,
        }
        try:
            kind, item = self.inbox.get(timeout=timeout) if timeout else self.inbox.get_nowait()
        except queue.Empty:
            return
        while True:
            handlers[kind](item)
            try:
                kind, item = self.inbox.get_nowait()
            except queue.Empty:
                return

    def _answer_model(self, query: zenoh.Query) -> None:
        with query:
            query.reply(self.keys.model, self._model_payload(), encoding=JSON)

    def _answer_history(self, query: zenoh.Query) -> None:
        with query:
            try:
                lo, hi = history_range(query.parameters)
            except ValueError as err:
                query.reply_err(f"history: {err}")
                return
            cap = max(1, round(self.options.history_h / self.loop.sample_time_h))
            reply = self.loop.history(lo, hi, cap)
            body = seal("history", encode_history(reply), self.signer)
            query.reply(self.keys.history, body, encoding=JSON)

    def _model_payload(self) -> bytes:
        """The model in force, signed (announcements and query replies alike)."""
        return seal("model", encode_model(self.loop.model_message()), self.signer)

    def _on_approved(
        self,
        session: zenoh.Session,
        raw: bytes,
        model_pub: zenoh.Publisher,
        event_pub: zenoh.Publisher,
    ) -> None:
        loop = self.loop
        admission = self.gate.admit(raw, loop)
        approved, proposal_id = admission.approved, admission.proposal_id
        kind: Literal["applied", "refused"]
        if approved is None:
            kind = "refused"
            version = loop.version
            reason = admission.reason or "refused"
        else:
            applied = loop.apply(approved)
            self.gate.applied_now(approved.proposal_id)
            version = applied.model.version
            if self.state is not None:
                self.state.approvals.append((applied.active_from_seq, approved))
                self._save()
            model_pub.put(self._model_payload(), timestamp=session.new_timestamp())
            kind, reason = "applied", f"redesigned from sample {applied.active_from_seq}"
            if admission.large:
                reason += " (approved as a large change)"
        event = ControllerEvent(
            schema=SCHEMA_VERSION,
            plant=self.options.plant,
            kind=kind,
            proposal_id=proposal_id,
            version=version,
            reason=reason[:2000],
            t_h=loop.time_of(loop.n),
            seq=loop.n,
        )
        signed = seal("event", encode_event(event), self.signer)
        event_pub.put(signed, timestamp=session.new_timestamp())
        self.emit(kind, proposal_id=proposal_id, version=version, reason=reason, seq=loop.n)

    def _on_plan(self, raw: bytes) -> None:
        """A plan bundle: admitted or refused by the loop's executor, said on stdout."""
        plans = self.loop.plans
        assert plans is not None
        reason = plans.receive(raw, seq=self.loop.n, version=self.loop.version)
        last = plans.events[-1] if plans.events else {}
        kind = "plan_refused" if reason is not None else f"plan_{last.get('event', 'admitted')}"
        self.emit(kind, plan_id=last.get("plan_id"), reason=reason or last.get("reason", ""))

    def _drain_queries(self) -> None:
        """Finish the queries still queued at shutdown (each must be finalised)."""
        while True:
            try:
                kind, item = self.inbox.get_nowait()
            except queue.Empty:
                return
            if kind in ("model", "history"):
                with item:
                    item.reply_err("controller shutting down")


def _matching(pub: zenoh.Publisher) -> bool:
    """Whether ``pub`` has a subscriber (``matching_status`` is an object, not a bool)."""
    return bool(pub.matching_status.matching)  # type: ignore[attr-defined]
