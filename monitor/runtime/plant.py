"""One served plant: its streams, schedule, model history and counters.

Shared by the Zenoh callback thread (which only decodes samples and writes them into
the ring under :attr:`LivePlant.lock`, or keeps them aside until the plant is ready)
and the daemon's main loop (which seals rows, tracks the model, decides analyses).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from monitor.config import MonitorSettings
from monitor.runtime.row_streams import offer_row_put
from monitor.runtime.scheduler import ModelInForce, PlantSchedule
from monitor.runtime.streams import PlantStreams, signal_names
from monitor.wire.payload import HistoryReply, ModelMessage, PayloadError, decode_sample
from monitor.wire.rows import ROW_KEY
from sim.model_messages import message_matrix, message_operating_point

__all__ = ["LivePlant"]

PENDING_MAX = 200_000
MAX_AHEAD_H = 1.0  # a sample further ahead of the newest is dropped as `future`


@dataclass
class LivePlant:
    """State of one plant (see the module docstring for who touches what)."""

    id: str
    settings: MonitorSettings
    lock: threading.Lock = field(default_factory=threading.Lock)
    streams: PlantStreams | None = None
    schedule: PlantSchedule | None = None
    model: ModelMessage | None = None
    incoming_models: list[ModelMessage] = field(default_factory=list)
    pending: deque[tuple[str, bytes]] = field(default_factory=lambda: deque(maxlen=PENDING_MAX))
    early_drops: Counter[str] = field(default_factory=Counter)
    publisher_alive: bool | None = None
    discovering: bool = False
    next_discovery: float = 0.0
    analyses: int = 0
    last_verdict: dict[str, Any] | None = None
    last_skip: str = ""
    last_sample_wall: float = 0.0
    last_sample_ts: float | None = None
    resume_analysed: int = -1
    run_id: str = ""  # the controller run served, from its model announcement
    backfilling: bool = False
    latency: list[float] | None = None  # seconds from put to ring write (benchmarks)
    overruns: int = 0  # times the main loop fell behind the ring and skipped ahead
    rows_skipped: int = 0  # sealed rows never analysed because of those overruns
    faults: Counter[str] = field(default_factory=Counter)  # errors caught, by stage
    last_fault: str = ""
    conflicts: int = 0  # samples refused as conflicting with a held value
    # seq ranges [first, last] holding conflicts, and the analyses published lately
    # as (first seq the window's state used, to_seq, model version, proposal id)
    conflict_ranges: deque[tuple[int, int]] = field(default_factory=lambda: deque(maxlen=256))
    published: deque[tuple[int, int, int, str | None]] = field(
        default_factory=lambda: deque(maxlen=64)
    )

    @property
    def ready(self) -> bool:
        """Built and backfilled: live samples go straight into the ring."""
        return self.streams is not None and not self.backfilling

    # -- callback thread ---------------------------------------------------------------

    def ingest(self, signal: str, payload: bytes, ts: float | None, name: str = "") -> None:
        """Decode one sample of ``signal`` (``kind/name``) and write it (no lock held)."""
        name = name or signal.partition("/")[2]
        with self.lock:
            self.last_sample_wall = now = time.time()
            if ts is not None:
                self.last_sample_ts = ts
                if self.latency is not None:
                    self.latency.append(now - ts)
            if self.streams is None or self.backfilling:
                if len(self.pending) == self.pending.maxlen:
                    self.early_drops["not_ready"] += 1
                self.pending.append((signal, payload))
                return
            self._offer(signal, name, payload, count_old=True)

    def stamp(self, ts: float) -> None:
        """The Zenoh timestamp of a sample just written (lag; latency in benchmarks)."""
        with self.lock:
            self.last_sample_ts = ts
            if self.latency is not None:
                self.latency.append(time.time() - ts)

    def _offer(self, signal: str, name: str, payload: bytes, *, count_old: bool) -> None:
        assert self.streams is not None
        if signal == ROW_KEY:  # a batched row put (monitor/wire/rows.py)
            offer_row_put(self.streams, payload, count_old=count_old)
            return
        try:
            sample = decode_sample(payload, name)
        except PayloadError as err:
            self.streams.drop(err.reason)
            return
        if not count_old and sample.seq <= self.streams.sealed:
            return  # already covered by the history backfill
        self.streams.offer(signal, sample.seq, sample.t_h, sample.value)

    def add_model(self, msg: ModelMessage) -> None:
        with self.lock:
            self.incoming_models.append(msg)

    # -- main loop -----------------------------------------------------------------------

    def build(self, model: ModelMessage, history: HistoryReply | None, first_live: int) -> int:
        """(Re)start the plant on ``model`` with the history backfill; returns the first seq."""
        sch = PlantSchedule(self.settings, model.sample_time_h, len(model.mvs))
        ahead = max(1, round(MAX_AHEAD_H / model.sample_time_h))  # in the model's samples
        streams = PlantStreams(
            signal_names(model.mvs, model.cvs),
            sch.ring_rows + ahead + 2 * self.settings.reorder_samples + 16,
            model.sample_time_h,
            reorder=self.settings.reorder_samples,
            max_ahead=ahead,
        )
        first = history.seq_from if history is not None else first_live
        sch.set_model(_in_force(model))
        sch.start(first)
        streams.start(first)
        self.schedule, self.model = sch, model
        with self.lock:
            self.streams = streams
            self.backfilling = True  # live samples wait in `pending` until replay_pending
        return first

    def history_rows(self, history: HistoryReply) -> np.ndarray:
        """The history reply as rows in the plant's column order (NaN where absent)."""
        assert self.model is not None
        n = history.seq_to - history.seq_from
        cols = []
        for kind, names in (("mv", self.model.mvs), ("cv", self.model.cvs), ("sp", self.model.cvs)):
            group = getattr(history, kind)
            for name in names:
                vals = group.get(name)
                cols.append(np.asarray(vals, dtype=float) if vals else np.full(n, np.nan))
        return np.column_stack(cols) if cols else np.empty((n, 0))

    def replay_pending(self) -> None:
        """Offer the samples kept aside during the backfill; live ingest resumes."""
        with self.lock:
            items = list(self.pending)
            self.pending.clear()
            for signal, payload in items:
                self._offer(signal, signal.partition("/")[2], payload, count_old=False)
            self.backfilling = False

    def skip_ahead(self, s0: int, s1: int) -> int:
        """The loop fell behind: restart the schedule past the lost rows; the new seq.

        Rows ``s0 ..`` were overwritten (or would be soon) while the loop lagged. The
        schedule restarts at a seq the ring holds with a margin (a quarter of it) for
        what the callback writes meanwhile, capped at ``s1``; the state anchor restarts
        from a guess, so the warm-up runs again (the state propagation lost rows).
        """
        assert self.streams is not None and self.schedule is not None
        with self.lock:
            oldest = self.streams.oldest
            margin = self.streams.capacity // 4
            width = len(self.streams.signals)
        first = min(s1, max(s0, oldest + margin))
        self.overruns += 1
        self.rows_skipped += first - s0
        self.early_drops["overrun"] += (first - s0) * width
        self.schedule.start(first)
        return first

    def take_conflicts(self) -> dict[str, Any] | None:
        """The ``conflict`` event for conflicts seen since the last call, or ``None``.

        The schedule keeps every later window off the conflicting rows; analyses
        already published whose rows (state included) hold one are listed under
        ``withdrawn``, for the caller to withdraw. A conflict is a plant fault.
        """
        if self.streams is None:
            return None
        with self.lock:
            found = self.streams.take_conflicts()
            examples = list(self.streams.conflict_log)[-5:]
        if found is None:
            return None
        if self.schedule is not None:
            self.schedule.mark_conflict(found.last_seq, found.last_mv_seq)
        self.conflicts += found.count
        self.conflict_ranges.append((found.first_seq, found.last_seq))
        self.faults["conflict"] += 1
        self.last_fault = (
            f"conflict: {found.count} samples at seq {found.first_seq}..{found.last_seq} "
            "differ from the values held"
        )
        withdrawn = [
            {"from_seq": a, "to_seq": b, "model_version": v, "proposal_id": pid}
            for a, b, v, pid in self.published
            if a <= found.last_seq and found.first_seq < b
        ]
        return {
            "event": "conflict",
            "count": found.count,
            "first_seq": found.first_seq,
            "last_seq": found.last_seq,
            "signals": sorted(found.signals or ()),
            "kept": "first",
            "examples": [
                {"seq": q, "signal": sig, "kept": a, "refused": b} for q, sig, a, b in examples
            ],
            "withdrawn": withdrawn,
            "reason": "two values for one seq: no analysis uses these rows",
        }

    def poisoned(self, first_seq: int, to_seq: int) -> bool:
        """Whether rows ``[first_seq, to_seq)`` hold a conflict seen so far."""
        return any(a < to_seq and first_seq <= b for a, b in self.conflict_ranges)

    def fault(self, stage: str, err: BaseException) -> None:
        """Count an error caught in ``stage``; an analysis window in progress restarts."""
        self.faults[stage] += 1
        self.last_fault = f"{stage}: {err!r}"[:500]
        if self.streams is not None and self.schedule is not None and self.schedule.model:
            with self.lock:
                first = self.streams.sealed + 1
            self.schedule.start(first)

    def unbuild(self) -> None:
        """Back to unbuilt (a discovery that failed half-way); live samples wait again."""
        with self.lock:
            self.streams = None
            self.backfilling = False
        self.schedule = None
        self.model = None

    def health(self) -> dict[str, Any]:
        with self.lock:
            s = self.streams
            drops = dict(s.counters()) if s else {}
            for k, v in self.early_drops.items():
                drops[k] = drops.get(k, 0) + v
            lag_s = None
            if self.last_sample_ts is not None:
                lag_s = max(time.time() - self.last_sample_ts, 0.0)
            sch = self.schedule
            return {
                "schema": 1,
                "plant": self.id,
                "ready": s is not None,
                # whole samples' worth of the values accepted (one value per signal)
                "samples_in": s.accepted // len(s.signals) if s else 0,
                "values_in": s.accepted if s else 0,
                "dropped": drops,
                "dropped_total": sum(drops.values()),
                "pending": len(self.pending),
                "head_seq": s.head if s else None,
                "sealed_seq": s.sealed if s else None,
                "gaps": sch.gap_rows if sch else 0,
                "setpoints_held": sch.setpoint_rows if sch else 0,
                "analyses_run": self.analyses,
                "last_verdict": _summary(self.last_verdict),
                "last_skip": self.last_skip,
                "model_version": self.model.version if self.model else None,
                "resumes": s.resumes if s else 0,
                "overruns": self.overruns,
                "rows_skipped": self.rows_skipped,
                "faults": dict(self.faults),
                "last_fault": self.last_fault,
                "conflicts": self.conflicts,
                "state_trusted_from_seq": sch.anchor.trusted_from if sch and sch.anchor else None,
                "publisher_alive": self.publisher_alive,
                "lag_s": lag_s,
                "seconds_since_sample": (
                    time.time() - self.last_sample_wall if self.last_sample_wall else None
                ),
            }


def _in_force(model: ModelMessage) -> ModelInForce:
    op = message_operating_point(model)
    return ModelInForce(message_matrix(model), model.active_from_seq, op.u0, op.y0)


def in_force(model: ModelMessage) -> ModelInForce:
    """The scheduler's view of a model message."""
    return _in_force(model)


def _summary(v: dict[str, Any] | None) -> dict[str, Any] | None:
    if v is None:
        return None
    return {k: v.get(k) for k in ("status", "flagged", "t_h", "window", "model_version")}
