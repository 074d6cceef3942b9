"""How the daemon takes up a plant: its model and history, the backfill, a returning publisher.

A plant is served from its first model message or controller liveliness token; a
discovery thread asks its controller for the model and its historian for the history
(``mpm/<plant>/model``, ``mpm/<plant>/history``), the main loop builds the plant on
them, backfills its window and replays the checks over it, so a monitor that joins
late or restarts makes the decisions one that watched from the start made.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

import numpy as np
import zenoh

from monitor.runtime.announcements import trusted_history, trusted_model
from monitor.runtime.plant import LivePlant
from monitor.runtime.registry import PlantRegistry
from monitor.runtime.sealing import Sealing
from monitor.runtime.sinks import Reporter
from monitor.runtime.workers import Pool
from monitor.store.database import Store
from monitor.wire.payload import HistoryReply, ModelMessage, PayloadError
from monitor.wire.signing import SignatureRejected, Trust
from monitor.wire.transport import keys

__all__ = ["Discovery"]

BACKFILL_CHUNK = 720

_T = TypeVar("_T")


class Discovery:
    """Takes up plants: queries in a small pool, the plant built on the main loop.

    Parameters
    ----------
    session : the daemon's Zenoh session (queries, the monitor's liveliness tokens).
    prefix : first chunk of every key.
    store : where resume positions are read and reset.
    report : the sinks and the bus.
    sealing : seals the backfilled rows and records the plant's first model.
    trust : the controller keys whose signed model and history replies are believed
        (default: those of this user's key directory).

    Attributes
    ----------
    pool : the discovery threads.
    tokens : the monitor's liveliness token per plant taken up.
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        store: Store,
        report: Reporter,
        sealing: Sealing,
        trust: Trust | None = None,
    ) -> None:
        if trust is None:
            from monitor.operations.keys import trust_for
            from monitor.wire.transport import ZenohSettings

            trust = trust_for(ZenohSettings(prefix=prefix))
        self.session = session
        self.trust = trust
        self.untrusted: list[tuple[str, str]] = []  # (plant, reason) of replies refused
        self.prefix = prefix
        self.store = store
        self.report = report
        self.sealing = sealing
        self.pool = Pool(2, "mpm-discovery")
        self.found: list[tuple[str, Future[Any], bool]] = []
        self.tokens: dict[str, Any] = {}

    def discover(self, plant: LivePlant, *, refresh: bool) -> None:
        """Ask for the plant's model and history (``refresh``: its publisher came back)."""
        plant.discovering = True
        fut = self.pool.submit(self._fetch, plant.id)
        self.found.append((plant.id, fut, refresh))

    def collect(self, registry: PlantRegistry) -> None:
        """Build (or refresh) the plants whose queries came back; retry failed ones later."""
        while self.untrusted:  # replies whose signature did not hold: reported, not used
            plant_id, reason = self.untrusted.pop(0)
            self.report.event(
                plant_id,
                {"event": "untrusted_message", "what": reason.split(":")[0], "reason": reason},
                keys(self.prefix, plant_id).monitor_event,
            )
        still = []
        for plant_id, fut, refresh in self.found:
            if not fut.done():
                still.append((plant_id, fut, refresh))
                continue
            plant = registry.plants.get(plant_id)
            if plant is None:  # released to another monitor meanwhile
                continue
            plant.discovering = False
            try:
                model, history = fut.result()
            except Exception as err:  # a failed query: try again later
                plant.next_discovery = time.monotonic() + 1.0
                self.report.event(plant_id, {"event": "discovery_failed", "error": str(err)})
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
                self.report.event(plant_id, {"event": "plant_fault", "stage": "discovery"})
        self.found = still

    def release(self, plant_id: str) -> None:
        """Withdraw the monitor's liveliness token of a plant handed over."""
        token = self.tokens.pop(plant_id, None)
        if token is not None:
            with contextlib.suppress(zenoh.ZError):
                token.undeclare()

    def close(self) -> None:
        """Stop the discovery threads once idle and withdraw every token."""
        self.pool.shutdown()
        for plant_id in list(self.tokens):
            self.release(plant_id)

    def join(self, deadline: float) -> bool:
        """Wait until ``deadline`` (``time.monotonic()``) for the discovery threads."""
        return self.pool.join(deadline)

    def _fetch(self, plant_id: str) -> tuple[ModelMessage | None, HistoryReply | None]:
        k = keys(self.prefix, plant_id)
        model = self._last_reply(k.model, "model", plant_id, trusted_model, 2.0)
        history = self._last_reply(k.history, "history", plant_id, trusted_history, 5.0)
        return model, history

    def _last_reply(
        self,
        key: str,
        what: str,
        plant_id: str,
        trusted: Callable[[bytes, Trust, str], _T],
        timeout: float,
    ) -> _T | None:
        """The last reply to a query on ``key`` that decodes and whose signature holds
        (bad replies are passed over; forged ones are also reported)."""
        found = None
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is not None:
                try:
                    found = trusted(reply.ok.payload.to_bytes(), self.trust, plant_id)
                except SignatureRejected as err:
                    self.untrusted.append((plant_id, f"{what} reply: {err}"))
                except PayloadError:
                    continue
        return found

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
        plant.run_id = initial[-1].run_id or ""
        later = [m for m in candidates if m.version > initial[-1].version]
        with plant.lock:
            plant.incoming_models.extend(later)
        for m in initial[-1:]:
            self.sealing.record_model(plant, m)
        resume = self.store.resume(plant.id, plant.run_id)
        plant.resume_analysed = resume["last_analysed_seq"] if resume else -1
        self.report.event(
            plant.id,
            {
                "event": "plant",
                "run_id": plant.run_id,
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
            self.sealing.advance(plant)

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
        # A controller that announces another run id is a new run even if its samples
        # happen to agree (the same scenario and seed restarted).
        new_run = bool(history.model_versions) and (history.model_versions[-1].run_id or "") != (
            plant.run_id
        )
        if (new_run or not same) and streams.sealed >= 0:
            self.report.event(plant.id, {"event": "publisher_restarted", "seq_to": history.seq_to})
            with plant.lock:
                plant.streams = None
                plant.pending.clear()
            plant.schedule = None
            plant.model = None
            plant.resume_analysed = -1
            self.store.save_resume(plant.id, -1, -1, plant.run_id)
            self._apply_discovery(plant, None, history)
            return
        first = max(history.seq_from, streams.sealed + 1)
        if first < history.seq_to:
            with plant.lock:
                streams.write_rows(first, rows[first - history.seq_from :])

    def _first_pending_seq(self, plant: LivePlant) -> int | None:
        from monitor.wire.payload import decode_sample

        seqs = []
        with plant.lock:
            for _, payload in list(plant.pending)[:1000]:
                try:
                    seqs.append(decode_sample(payload).seq)
                except PayloadError:
                    continue
        return min(seqs) if seqs else None
