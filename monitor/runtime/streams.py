"""Ingest and alignment: one plant's per-signal streams on the sample grid, with hygiene.

Every signal (``mv/CFF``, ``cv/LOAD``, ``sp/LOAD``, ...) arrives on its own key, one
sample per put, carrying its sequence number ``n`` (its slot on the grid, ``t_n = n
T``). :class:`PlantStreams` writes each accepted value into a preallocated ring
buffer indexed by ``n``; a row is *sealed* (final) once every signal has it or once
it is ``reorder`` samples behind the newest sample seen, and a sealed row with a
missing value is a gap (never interpolated). A sample is dropped, and counted by
reason, when:

* its payload fails :func:`monitor.wire.payload.decode_sample` (``malformed``,
  ``schema``, ``oversized``, ``non_finite``, ``out_of_range``);
* its key is not one of the plant's signals (``unknown_key``);
* its time is not its sequence number's slot, ``|t - n T| > T/2`` (``out_of_order``);
* it is more than ``max_ahead`` samples ahead of the newest sample (``future``),
  unless the stream resumed there: when the samples beyond ``max_ahead`` run on for
  ``reorder`` samples while nothing else was accepted (an outage longer than
  ``max_ahead``, not one stray seq), the grid restarts at the newest of them and
  everything between is a gap;
* its row is already sealed (``late``) or it already holds this signal with the same
  value (``duplicate``);
* it already holds this signal with *another* value (``conflict``): two sources
  publish the same seq, and the stream cannot tell which one is the plant.

On a conflict the first value stays (the ring is written once per cell, so rows
already handed on are never changed behind the reader's back) and the second is kept
in :attr:`PlantStreams.conflict_log`; :meth:`PlantStreams.take_conflicts` hands the
conflicts seen since the last call to the main loop, which keeps every analysis off
the rows they touch.

Nothing here raises on bad input, and the ring is written only with accepted, finite
values. The caller holds :attr:`PlantStreams.lock` around :meth:`offer` and
:meth:`seal` when several threads use one instance.
"""

from __future__ import annotations

import threading
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["DROP_REASONS", "Conflicts", "PlantStreams", "RingOverrun", "signal_names"]

DROP_REASONS = (
    "malformed",
    "schema",
    "oversized",
    "non_finite",
    "out_of_range",
    "unknown_key",
    "out_of_order",
    "future",
    "late",
    "duplicate",
    "conflict",
)
CONFLICT_LOG = 64  # the latest conflicting samples kept for health and events
FloatArray = NDArray[np.float64]


@dataclass
class Conflicts:
    """Conflicts seen since the last :meth:`PlantStreams.take_conflicts` (seq range)."""

    count: int = 0
    first_seq: int = -1
    last_seq: int = -1
    last_mv_seq: int = -1  # newest seq with an MV conflict (-1: none)
    signals: set[str] | None = None

    def add(self, seq: int, signal: str) -> None:
        self.count += 1
        self.first_seq = seq if self.first_seq < 0 else min(self.first_seq, seq)
        self.last_seq = max(self.last_seq, seq)
        if signal.startswith("mv/"):
            self.last_mv_seq = max(self.last_mv_seq, seq)
        if self.signals is None:
            self.signals = set()
        self.signals.add(signal)


class RingOverrun(IndexError):
    """Rows asked for were already overwritten: the reader fell behind the ring."""


def signal_names(mvs: Sequence[str], cvs: Sequence[str]) -> list[str]:
    """Column order of a plant's rows: MVs, then CVs, then the CVs' set-points."""
    return [f"mv/{m}" for m in mvs] + [f"cv/{c}" for c in cvs] + [f"sp/{c}" for c in cvs]


class PlantStreams:
    """A ring buffer of aligned rows for one plant, with per-reason drop counters.

    Parameters
    ----------
    signals : column names (see :func:`signal_names`).
    capacity : rows held (samples).
    sample_time_h : T, h.
    reorder : a row is sealed at the latest this many samples behind the newest.
    max_ahead : samples beyond the newest accepted before a sample is ``future``.
    """

    def __init__(
        self,
        signals: Sequence[str],
        capacity: int,
        sample_time_h: float,
        *,
        reorder: int = 6,
        max_ahead: int = 360,
    ) -> None:
        self.signals = list(signals)
        self.column = {s: i for i, s in enumerate(self.signals)}
        self.capacity = int(capacity)
        self.T = float(sample_time_h)
        self.reorder = int(reorder)
        self.max_ahead = int(max_ahead)
        self.values: FloatArray = np.full((self.capacity, len(self.signals)), np.nan)
        self.slot_seq = np.full(self.capacity, -1, dtype=np.int64)
        # Flat memoryviews of the same buffers: scalar reads and writes at Python speed
        # on the per-sample path (numpy scalar indexing costs several times more).
        self._cells = self.values.data.cast("B").cast("d")
        self._seqs = self.slot_seq.data.cast("B").cast("q")
        self._width = len(self.signals)
        self.head = -1
        self.sealed = -1
        self.first = -1
        self.drops: Counter[str] = Counter()
        self.accepted = 0
        self.resumes = 0  # times the grid restarted past an outage longer than max_ahead
        # the run of samples beyond max_ahead: first seq, newest seq, accepted count then
        self._ahead: tuple[int, int, int] | None = None
        self.conflicts = Conflicts()
        # (seq, signal, value kept, value refused) of the latest conflicts
        self.conflict_log: deque[tuple[int, str, float, float]] = deque(maxlen=CONFLICT_LOG)
        self.lock = threading.Lock()

    @property
    def oldest(self) -> int:
        """The oldest seq the ring still holds."""
        return self.head - self.capacity + 1

    @property
    def started(self) -> bool:
        return self.head >= 0

    def start(self, first_seq: int) -> None:
        """Begin (or restart) the grid at ``first_seq``: nothing before it is expected."""
        self.values.fill(np.nan)
        self.slot_seq.fill(-1)
        self.first = int(first_seq)
        self.head = int(first_seq) - 1
        self.sealed = int(first_seq) - 1

    def _advance_head(self, seq: int) -> None:
        """Claim the slots of ``head+1 .. seq`` (cleared: their values are unknown yet)."""
        new = np.arange(max(self.head + 1, seq - self.capacity + 1), seq + 1, dtype=np.int64)
        slots = new % self.capacity
        self.values[slots] = np.nan
        self.slot_seq[slots] = new
        self.head = seq

    def drop(self, reason: str) -> str:
        self.drops[reason] += 1
        return reason

    def offer(self, signal: str, seq: int, t_h: float, value: float) -> str | None:
        """Accept one decoded sample, or return (and count) why it was dropped."""
        col = self.column.get(signal)
        if col is None:
            return self.drop("unknown_key")
        if abs(t_h - seq * self.T) > 0.5 * self.T:
            return self.drop("out_of_order")
        if seq > self.head + self.max_ahead and not self._resumed(seq):
            return self.drop("future")
        slot = seq % self.capacity
        cell = slot * self._width + col
        if seq <= self.sealed:
            held = self._seqs[slot] == seq and self._cells[cell] == self._cells[cell]
            if not held:
                return self.drop("late")
            return self._again(seq, signal, self._cells[cell], value)
        if seq > self.head:
            self._advance_head(seq)
        old = self._cells[cell]
        if old == old:  # not NaN: already held
            return self._again(seq, signal, old, value)
        self._cells[cell] = value
        self.accepted += 1
        return None

    def _resumed(self, seq: int) -> bool:
        """Whether ``seq``, beyond ``max_ahead``, is the stream resuming (module
        docstring); if so the grid restarts just before it (nothing sealed past)."""
        run = self._ahead
        if run is None or run[2] != self.accepted or not run[1] - self.reorder <= seq:
            self._ahead = (seq, seq, self.accepted)  # a new run (or the first)
            return False
        first, newest = run[0], max(run[1], seq)
        if newest - first < self.reorder:
            self._ahead = (first, newest, self.accepted)
            return False
        self._ahead = None
        self.resumes += 1
        self.start(seq)
        return True

    def _again(self, seq: int, signal: str, held: float, value: float) -> str:
        """A second sample for a held cell: a ``duplicate``, or a ``conflict``."""
        if held == value:
            return self.drop("duplicate")
        self.conflicts.add(seq, signal)
        self.conflict_log.append((seq, signal, held, value))
        return self.drop("conflict")

    def take_conflicts(self) -> Conflicts | None:
        """The conflicts seen since the last call (``None``: none)."""
        if not self.conflicts.count:
            return None
        taken, self.conflicts = self.conflicts, Conflicts()
        return taken

    def write_rows(self, first_seq: int, rows: FloatArray) -> None:
        """Write whole rows ``first_seq ..`` (history backfill), newer than the head only."""
        n = rows.shape[0]
        if n == 0:
            return
        last = first_seq + n - 1
        if last > self.head:
            self._advance_head(last)
        seqs = np.arange(first_seq, last + 1, dtype=np.int64)
        keep = seqs > max(self.sealed, last - self.capacity)
        slots = seqs[keep] % self.capacity
        self.values[slots] = rows[keep]
        self.slot_seq[slots] = seqs[keep]
        self.accepted += int(np.isfinite(rows[keep]).sum())

    def seal(self) -> tuple[int, int]:
        """Seal what is final; returns the newly sealed seq range ``[a, b)`` (maybe empty)."""
        old = self.sealed
        self.sealed = max(self.sealed, self.head - self.reorder)
        if self.head > self.sealed:
            seqs = np.arange(self.sealed + 1, self.head + 1, dtype=np.int64)
            complete = ~np.isnan(self.values[seqs % self.capacity]).any(axis=1)
            lead = len(seqs) if complete.all() else int(np.argmin(complete))
            self.sealed += lead
        return old + 1, self.sealed + 1

    def rows(self, a: int, b: int) -> FloatArray:
        """A copy of rows ``[a, b)`` (NaN where missing); they must still be in the ring."""
        if b - a > self.capacity or a < self.head - self.capacity + 1:
            raise RingOverrun(f"rows {a}:{b} are no longer in the ring (head {self.head})")
        seqs = np.arange(a, b, dtype=np.int64)
        out: FloatArray = self.values[seqs % self.capacity].copy()
        out[self.slot_seq[seqs % self.capacity] != seqs] = np.nan
        return out

    def counters(self) -> Mapping[str, int]:
        return {r: int(self.drops.get(r, 0)) for r in DROP_REASONS}
