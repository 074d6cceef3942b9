"""When a plant's window is worth analysing, which span it uses, and how verdicts are gated.

:class:`PlantSchedule` is fed the plant's sealed rows in order (from
:class:`~monitor.runtime.streams.PlantStreams`), keeps the model state anchor
(:mod:`monitor.runtime.state`), and at every check boundary (a multiple of
``check_interval_h`` of plant time, so the decisions do not depend on how the rows
were batched) decides:

* the span: the last ``window_h`` before the boundary, cut to start no earlier than
  the model in force (a window never mixes models: after a redesign it restarts at
  the new model's ``active_from_seq``), the sample from which the model state is
  trusted (warm-up), and the sample after the last gap (an MV gap is never
  interpolated; a CV gap removes the samples before it as well, so the span is the
  longest gap-free stretch ending at the boundary; a set-point missing from a row is
  no gap: a set-point holds between moves, so the row takes the last one seen, and a
  move hidden in the gap is dated at the first row after it), and the sample after
  the last conflict (two values for one seq: :meth:`PlantSchedule.mark_conflict`;
  never analysed, and an MV conflict restarts the state warm-up like an MV gap);
* whether to analyse it: a set-point move inside the span, at least
  ``min_response_h`` of response after the last move (early windows mislead: a
  verdict 0.02-0.05 h after a move could not see the mismatch or names the wrong
  element), and new information since the last analysis (a move not analysed yet,
  or ``max_interval_h`` since the last analysis).

:func:`gate_verdicts` turns a detector's element verdicts into the published ones:
an element is "ok" only when the analysis could have shown a material mismatch of
it (its bound is at or below the materiality threshold); otherwise "inconclusive".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor.config import MonitorSettings
from monitor.runtime.state import Anchor, switch_model, warmup_needed_h
from monitor.types import DetectionResult
from monitor.window import Window
from sim.model import ModelMatrix

__all__ = ["Decision", "ModelInForce", "PlantSchedule", "cut", "gate_verdicts", "held_setpoints"]

FloatArray = NDArray[np.float64]
CHUNK = 360


@dataclass(frozen=True)
class Decision:
    """The outcome of one check: analyse ``[from_seq, to_seq)`` or skip, and why."""

    to_seq: int
    from_seq: int
    analyse: bool
    reason: str
    last_move_seq: int


@dataclass(frozen=True)
class ModelInForce:
    model: ModelMatrix
    active_from_seq: int
    u0: FloatArray
    y0: FloatArray


def samples(hours: float, T: float) -> int:
    return max(1, round(hours / T))


class PlantSchedule:
    """The per-plant bookkeeping of the daemon's main loop (not thread-safe by design)."""

    def __init__(self, settings: MonitorSettings, sample_time_h: float, n_mv: int) -> None:
        T = sample_time_h
        self.T = T
        self.n_mv = n_mv
        self.window_n = samples(settings.window_h, T)
        self.warmup_h = settings.warmup_h  # at most; the model in force may need less
        self.warmup_n = samples(settings.warmup_h, T) if settings.warmup_h > 0 else 0
        self.check_n = samples(settings.check_interval_h, T)
        self.response_n = round(settings.min_response_h / T)
        self.max_interval_n = samples(settings.max_interval_h, T)
        self.lag_n = self.window_n + self.warmup_n
        self.model: ModelInForce | None = None
        self.anchor: Anchor | None = None
        self.processed = -1  # last seq fed
        self.last_gap = -1
        self.gap_rows = 0
        self.setpoint_rows = 0  # rows whose missing set-points were held
        self.last_conflict = -1
        self.last_move = -1
        self.prev_sp: FloatArray | None = None
        self.last_analysed_move = -1
        self.last_analysed_end = -1

    @property
    def ring_rows(self) -> int:
        """Rows the plant's ring must hold behind the newest sealed row."""
        return self.lag_n + 2 * CHUNK

    # -- inputs ----------------------------------------------------------------------

    def set_model(self, model: ModelInForce) -> None:
        """A new model in force (or the first one); the warm-up becomes what it needs."""
        need_h = min(self.warmup_h, warmup_needed_h(model.model))
        self.warmup_n = samples(need_h, self.T) if need_h > 0 else 0
        if self.anchor is not None and self.model is not None:
            self.anchor = switch_model(self.anchor, self.model.model, model.model, self.warmup_n)
        self.model = model

    def mark_conflict(self, last_seq: int, last_mv_seq: int) -> None:
        """Rows up to ``last_seq`` hold a conflict (MV columns up to ``last_mv_seq``).

        No window will hold them. An MV conflict poisons the state carried over it, so
        the anchor restarts from the guess after it (as after an MV gap); rows not fed
        yet are covered too, since the limit is a seq, not a row seen.
        """
        self.last_conflict = max(self.last_conflict, last_seq)
        if last_mv_seq >= 0 and self.model is not None and self.anchor is not None:
            seq = max(self.anchor.seq, last_mv_seq + 1)
            self.anchor = Anchor.guess(self.model.model, seq, self.warmup_n)

    def start(self, first_seq: int) -> None:
        """The first row the daemon will be fed (backfill start, or a fresh stream)."""
        if self.model is None:
            raise RuntimeError("set_model before start")
        self.anchor = Anchor.guess(self.model.model, first_seq, self.warmup_n)
        self.processed = first_seq - 1
        self.prev_sp = None

    def feed(
        self, first_seq: int, rows: FloatArray, ring: Any
    ) -> list[tuple[Decision, Window | None]]:
        """Sealed rows ``first_seq ..`` (columns MV, CV, SP); returns the checks they complete.

        ``ring`` gives rows back (``ring.rows(a, b)``) for the state anchor and the
        windows. A decision to analyse comes with its window, built at once (before the
        anchor moves on) from the window's rows and the anchor before them; the caller
        cuts it to the decision's span with :meth:`Window.slice` (in the worker).
        """
        if first_seq <= self.processed:
            raise ValueError(f"rows must follow seq {self.processed}, got {first_seq}")
        if first_seq > self.processed + 1:  # the stream resumed past an outage: a gap
            self._jump(first_seq)
        decisions: list[tuple[Decision, Window | None]] = []
        n = rows.shape[0]
        done = 0
        while done < n:
            seq = first_seq + done
            next_check = (seq // self.check_n + 1) * self.check_n  # first boundary > seq
            take = min(n - done, next_check - seq)
            self._rows(seq, rows[done : done + take], ring)
            done += take
            end = seq + take
            if end % self.check_n == 0:
                decision = self._check(end)
                window = self.full_window(decision, ring) if decision.analyse else None
                decisions.append((decision, window))
        return decisions

    def _jump(self, first_seq: int) -> None:
        """Rows ``processed + 1 .. first_seq - 1`` never came: an MV gap (the state
        restarts from a guess at ``first_seq``, with the warm-up the model needs)."""
        self.gap_rows += first_seq - self.processed - 1
        self.last_gap = first_seq - 1
        if self.model is not None:
            self.anchor = Anchor.guess(self.model.model, first_seq, self.warmup_n)
        self.processed = first_seq - 1

    def _rows(self, first: int, rows: FloatArray, ring: Any) -> None:
        nmv, ncv = self.n_mv, (rows.shape[1] - self.n_mv) // 2
        missing = np.isnan(rows)
        bad = missing[:, : nmv + ncv].any(axis=1)  # set-points are held (module docstring)
        self.setpoint_rows += int((missing[:, nmv + ncv :].any(axis=1) & ~bad).sum())
        if bad.any():
            last = first + int(np.nonzero(bad)[0][-1])
            self.gap_rows += int(bad.sum())
            self.last_gap = last
            mv_bad = missing[:, :nmv].any(axis=1)
            if mv_bad.any() and self.model is not None:
                gap = first + int(np.nonzero(mv_bad)[0][-1])
                self.anchor = Anchor.guess(self.model.model, gap + 1, self.warmup_n)
        sp = rows[:, nmv + ncv :]
        valid = ~np.isnan(sp).any(axis=1)
        if valid.any():
            idx = np.nonzero(valid)[0]
            vals = sp[idx]
            prev = self.prev_sp if self.prev_sp is not None else vals[0]
            stacked = np.vstack([prev[None, :], vals])
            changed = np.nonzero((np.diff(stacked, axis=0) != 0).any(axis=1))[0]
            if len(changed):
                self.last_move = first + int(idx[changed[-1]])
            self.prev_sp = vals[-1].copy()
        self.processed = first + rows.shape[0] - 1
        self._advance_anchor(ring)

    def _advance_anchor(self, ring: Any) -> None:
        if self.anchor is None or self.model is None:
            return
        target = self.processed + 1 - self.lag_n
        if target - self.anchor.seq < CHUNK:
            return
        du = ring.rows(self.anchor.seq, target)[:, : self.n_mv] - self.model.u0
        self.anchor = self.anchor.advance(self.model.model, du)

    # -- decisions ---------------------------------------------------------------------

    def span_start(self, end: int) -> tuple[int, str]:
        """The first sample a window ending at ``end`` may use, and what bounded it."""
        assert self.model is not None and self.anchor is not None
        limits = [
            (end - self.window_n, "window_h"),
            (self.model.active_from_seq, "model version"),
            (self.anchor.trusted_from, "state warm-up"),
            (self.last_gap + 1, "gap"),
            (self.last_conflict + 1, "conflict"),
            (self.anchor.seq, "history held"),
        ]
        start, why = max(limits, key=lambda x: x[0])
        return max(start, 0), why

    def _check(self, end: int) -> Decision:
        decision = self._decide(end)
        conflict = self.last_conflict
        if not decision.analyse and conflict >= 0 and conflict >= end - self.window_n:
            why = f"conflicting samples up to seq {self.last_conflict} are never analysed"
            return Decision(
                end, decision.from_seq, False, f"{why}: {decision.reason}", decision.last_move_seq
            )
        return decision

    def _decide(self, end: int) -> Decision:
        if self.model is None or self.anchor is None:
            return Decision(end, end, False, "no model yet", self.last_move)
        start, bound_by = self.span_start(end)
        move = self.last_move
        if start >= end:
            return Decision(end, start, False, f"no usable samples ({bound_by})", move)
        if bound_by == "state warm-up" and self.anchor.trusted_from > end - self.response_n:
            return Decision(end, start, False, "warm-up: model state not known yet", move)
        if move <= start:
            return Decision(end, start, False, "no set-point move in the window", move)
        if end - move < self.response_n:
            return Decision(end, start, False, "waiting for response after the move", move)
        fresh = move > self.last_analysed_move
        due = end - self.last_analysed_end >= self.max_interval_n
        if not (fresh or due):
            return Decision(end, start, False, "no new information", move)
        self.last_analysed_move = move
        self.last_analysed_end = end
        return Decision(end, start, True, f"span bounded by {bound_by}", move)

    def full_window(self, decision: Decision, ring: Any) -> Window:
        """Rows from the anchor to the decision's end, with the anchor's state (copied)."""
        assert self.model is not None and self.anchor is not None
        a = self.anchor.seq
        rows = ring.rows(a, decision.to_seq)
        nmv = self.n_mv
        ncv = (rows.shape[1] - nmv) // 2
        full = Window(
            t_h=np.arange(a, decision.to_seq, dtype=np.float64) * self.T,
            u=rows[:, :nmv],
            y=rows[:, nmv : nmv + ncv],
            r=held_setpoints(rows[:, nmv + ncv :]),
            model=self.model.model,
            initial_state=self.anchor.state,
            u0=self.model.u0,
            y0=self.model.y0,
        )
        return full


def held_setpoints(r: FloatArray) -> FloatArray:
    """``r`` with each missing set-point holding the last one seen (the first one seen
    before any), per column; a column never seen stays NaN."""
    valid = ~np.isnan(r)
    idx = np.where(valid, np.arange(r.shape[0])[:, None], -1)
    last = np.maximum.accumulate(idx, axis=0)
    first = np.where(valid.any(axis=0), valid.argmax(axis=0), 0)
    take = np.where(last >= 0, last, first[None, :])
    out: FloatArray = np.take_along_axis(r, take, axis=0)
    return out


def cut(window: Window, decision: Decision) -> Window:
    """The decision's span of a :meth:`PlantSchedule.full_window` (state carried over)."""
    first = round(window.t_h[0] / window.sample_time_h)
    k = decision.from_seq - first
    return window if k == 0 else window.slice(k)


def gate_verdicts(result: DetectionResult) -> dict[str, dict[str, Any]]:
    """Published element verdicts: "ok" only when a material mismatch was detectable."""
    out: dict[str, dict[str, Any]] = {}
    for name, v in result.elements.items():
        verdict = v.verdict
        why = ""
        if verdict == "ok":
            seeable = (
                v.bound is not None
                and v.threshold is not None
                and math.isfinite(v.bound)
                and v.bound <= v.threshold
            )
            if not seeable:
                verdict = "inconclusive"
                why = "the analysis could not have shown a material mismatch (bound > threshold)"
        out[name] = {
            "verdict": verdict,
            "detector_verdict": v.verdict,
            "score": _num(v.score),
            "bound": _num(v.bound),
            "threshold": _num(v.threshold),
            "why": why,
        }
    return out


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)
