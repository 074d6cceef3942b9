"""The daemon's Rerun sink: ``mpm monitor --rrd PATH`` / ``--rerun serve``.

It implements the daemon's reporting hook (:class:`monitor.runtime.sinks.Sink`:
``samples``, ``analysis``, ``event``) on top of :class:`~monitor.review.recorder.PlantRecorder`,
plus ``analysis_detail`` (the window, detection and update behind a verdict), which
the daemon calls when a sink has it, so the recording holds the same views as a
study's: residuals and ``u^r`` of each analysed window, the statistic grid with the
correlation curves, excitation, proposals as documents.

Plant time is ``seq * T`` (h) with the sample time of the plant's model; wall time is
when the daemon handed the rows over. Rows are buffered per plant and sent in batches
of up to one plant-hour, or after half a second (with the next rows), and always
before an analysis or an event, so logging stays off the daemon's ingest path.

On a new proposal, the LOAD step tests are run in a background thread (never in
the daemon's loop): the updated model standing in for the plant, under the controller
of the model in force ("before") and of the proposal ("after"), drawn from the
proposal's plant time on.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor.analysis import DetectionOutcome, UpdateOutcome
from monitor.review.recorder import PlantRecorder
from monitor.review.sinks import SinkOptions
from monitor.window import Window
from monitor.wire.payload import ModelMessage
from sim.model import Element, ModelMatrix
from sim.model_messages import message_matrix, message_operating_point
from sim.mpc import ControllerSettings
from sim.operating_point import OperatingPoint

__all__ = ["RerunSink"]

_STATUS = {"pending": "proposed"}
"""The store's proposal states shown under the document's wording."""


BATCH_ROWS = 360
"""Rows buffered per plant before they are sent (one plant-hour at 10 s sampling)."""
BATCH_SECONDS = 0.5
"""Wall time after which buffered rows are sent with the next batch, whatever its size."""


class _Batch:
    """Rows of one plant waiting to be sent together (fewer, larger ``send_columns``)."""

    def __init__(self, op: OperatingPoint, since: float) -> None:
        self.op, self.since, self.n = op, since, 0
        self.parts: list[tuple[NDArray[Any], ...]] = []

    def add(
        self,
        t_h: NDArray[Any],
        y: NDArray[Any],
        u: NDArray[Any],
        r: NDArray[Any],
        seq: NDArray[Any],
        wall: float,
    ) -> None:
        self.parts.append((t_h, y, u, r, seq, np.full(len(t_h), wall)))
        self.n += len(t_h)

    def arrays(self) -> tuple[NDArray[Any], ...]:
        return tuple(np.concatenate(cols) for cols in zip(*self.parts, strict=True))


class _Async:
    """``proxy.method(...)`` submits ``recorder.method(...)`` to the worker thread."""

    def __init__(
        self, target: PlantRecorder, worker: ThreadPoolExecutor, failed: Callable[..., None]
    ) -> None:
        self._target, self._worker, self._failed = target, worker, failed

    def __getattr__(self, name: str) -> Callable[..., None]:
        method = getattr(self._target, name)

        def submit(*args: Any, **kwargs: Any) -> None:
            future = self._worker.submit(method, *args, **kwargs)
            future.add_done_callback(
                lambda f: self._failed(f.exception()) if f.exception() else None
            )

        return submit


class RerunSink:
    """Daemon sink writing a review recording (see the module docstring).

    Parameters
    ----------
    options : the sinks (rolling ``.rrd`` files per plant-day, live server or viewer).
    controller : the controller settings the step tests use.
    step_tests : run the before/after LOAD step tests on each new proposal.
    """

    def __init__(
        self,
        options: SinkOptions,
        controller: ControllerSettings,
        *,
        step_tests: bool = True,
        roll_hours: float = 24.0,
    ) -> None:
        self.recorder = PlantRecorder(options, roll_hours=roll_hours)
        # Every Rerun call runs on one worker thread, in order: the daemon's loop only
        # hands data over and never waits on the logging.
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="mpm-review")
        self.log = _Async(self.recorder, self._worker, self._failed)
        self.errors: list[BaseException] = []
        self.controller = controller
        self.step_tests = step_tests
        self._models: dict[str, ModelMessage] = {}
        self._last_t: dict[str, float] = {}
        self._updates: dict[str, tuple[UpdateOutcome, ModelMatrix]] = {}
        self._lookup: Any = None
        self._proposals: dict[str, dict[str, Any]] = {}
        self._columns: dict[tuple[Any, ...], Any] = {}
        self._rows: dict[str, _Batch] = {}
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="mpm-review-steps")
        self._pending: list[Future[None]] = []
        self._lock = threading.Lock()

    @property
    def url(self) -> str | None:
        """The live viewer URL (``--rerun serve``), or None."""
        return self.recorder.url

    def attach(self, daemon: Any) -> None:
        """Read plants' models (sample time, limits, parameters) from ``daemon.plants``."""
        self._lookup = daemon

    def _model(self, plant: str) -> ModelMessage | None:
        live = getattr(self._lookup, "plants", {}).get(plant) if self._lookup else None
        model = getattr(live, "model", None)
        if model is not None:
            self._models[plant] = model
        return self._models.get(plant)

    # -- the daemon's Sink protocol ----------------------------------------------------
    def samples(
        self, plant: str, first_seq: int, rows: NDArray[np.float64], signals: Sequence[str]
    ) -> None:
        model = self._model(plant)
        if model is None or len(rows) == 0:
            return
        key = (plant, id(model), tuple(signals))
        cached = self._columns.get(key)
        if cached is None:  # per model and signal layout, not per batch
            col = {s: i for i, s in enumerate(signals)}
            matrix = message_matrix(model)
            cached = (
                [col[f"mv/{m}"] for m in matrix.mv_names],
                [col[f"cv/{c}"] for c in matrix.cv_names],
                [col[f"sp/{c}"] for c in matrix.cv_names],
                message_operating_point(model),
            )
            self._columns = {k: v for k, v in self._columns.items() if k[0] != plant}
            self._columns[key] = cached
        mv_cols, cv_cols, sp_cols, op = cached
        seq = first_seq + np.arange(len(rows), dtype=np.int64)
        t_h = seq.astype(np.float64) * model.sample_time_h
        self._last_t[plant] = float(t_h[-1])
        now = time.time()
        buf = self._rows.setdefault(plant, _Batch(op, now))
        if buf.op is not op:
            self._flush(plant)
            buf = self._rows.setdefault(plant, _Batch(op, now))
        buf.add(t_h, rows[:, cv_cols], rows[:, mv_cols], rows[:, sp_cols], seq, now)
        if buf.n >= BATCH_ROWS or now - buf.since >= BATCH_SECONDS:
            self._flush(plant)

    def _flush(self, plant: str | None = None) -> None:
        """Send the buffered rows of ``plant`` (all plants when None) in one batch each."""
        for pid in [plant] if plant is not None else list(self._rows):
            buf = self._rows.pop(pid, None)
            if buf is not None and buf.n:
                t_h, y, u, r, seq, wall = buf.arrays()
                self.log.samples(pid, t_h, y, u, r, seq=seq, wall_s=wall, op=buf.op)

    def analysis(self, plant: str, verdict: dict[str, Any]) -> None:
        # Everything is logged from analysis_detail (called right after this).
        self._last_t[plant] = float(verdict.get("t_h", self._last_t.get(plant, 0.0)))

    def analysis_detail(
        self,
        plant: str,
        verdict: dict[str, Any],
        window: Window,
        detection: DetectionOutcome,
        update: UpdateOutcome | None,
    ) -> None:
        """The grid, residuals, ``u^r``, summary and detection event of one analysis."""
        t_h = float(verdict.get("t_h", window.t_h[-1]))
        self._flush(plant)
        self.log.analysis(plant, t_h, detection, window=window, wall_s=time.time())
        if update is not None and update.result is not None and update.result.elements:
            self._updates[plant] = (update, window.model)
        event = self._proposals.pop(plant, None)
        if event is not None:
            self._proposal(plant, event, time.time())

    def event(self, plant: str, event: dict[str, Any]) -> None:
        if not plant:  # the monitor's own (store, unadmitted ids): no plant timeline
            return
        self._flush(plant)
        kind = str(event.get("event", ""))
        now = time.time()
        t_h = self._last_t.get(plant, 0.0)
        model = self._model(plant)
        if kind == "plant":
            if model is not None:
                self.log.model_in_force(
                    plant, t_h, message_matrix(model), note="At start of monitoring.", wall_s=now
                )
            self.log.event(
                plant, t_h, "info", f"monitoring on model version {event.get('model_version')}"
            )
        elif kind == "model":
            if model is not None:
                t_h = float(event.get("active_from_seq", 0)) * model.sample_time_h
                matrix = message_matrix(model)
                self.log.model_in_force(plant, t_h, matrix, wall_s=now)
            prop = event.get("proposal_id")
            self.log.event(
                plant,
                t_h,
                "redesign" if prop else "info",
                f"controller on model version {event.get('version')}"
                + (f" from proposal {prop}" if prop else ""),
                wall_s=now,
            )
            if prop and plant in self._updates:
                update, base = self._updates[plant]
                assert update.result is not None
                note = f"Proposal {prop}, model version {event.get('version')}."
                self.log.proposal(
                    plant, t_h, update.result, base, status="applied", note=note, wall_s=now
                )
        elif kind == "proposal":
            # The daemon announces a proposal before it hands over the analysis behind
            # it (analysis_detail), which carries the update the document shows.
            self._proposals[plant] = event
        elif kind in ("approved", "rejected"):
            prop = event.get("proposal_id")
            auto = " (auto-approve)" if event.get("auto") else ""
            status = "approved" if kind == "approved" else "rejected"
            self.log.event(
                plant,
                t_h,
                "approval" if kind == "approved" else "rejection",
                f"proposal {prop} {status}{auto}",
                wall_s=now,
            )
            self._proposal_document(plant, t_h, status, f"Proposal {prop}.", now)
        elif kind in ("conflict", "analysis_withdrawn"):
            text = ", ".join(
                f"{k} {event[k]}"
                for k in ("count", "first_seq", "last_seq", "signals", "from_seq", "to_seq")
                if k in event
            )
            self.log.event(plant, t_h, "error", f"{kind}: {text}: {event['reason']}", wall_s=now)
        elif kind in ("skip", "publisher_lost", "publisher_back", "publisher_restarted"):
            text = ", ".join(f"{k} {v}" for k, v in event.items() if k != "event")
            self.log.event(plant, t_h, "info", f"{kind}: {text}", wall_s=now)
        elif kind:
            self.log.event(plant, t_h, "info", kind, wall_s=now)

    def _proposal(self, plant: str, event: dict[str, Any], now: float) -> None:
        # at the analysis that made or refreshed it (the proposal's own t_h is its first)
        t_h = self._last_t.get(plant, float(event.get("t_h", 0.0)))
        elements = event.get("elements", {})
        changes = ", ".join(
            f"{n}: k {p.get('before', {}).get('k', float('nan')):.4g} -> {p.get('k'):.4g}"
            for n, p in elements.items()
            if isinstance(p, dict) and "k" in p
        )
        created = "new" if event.get("created", True) else "updated"
        self.log.event(
            plant, t_h, "proposal", f"{created} proposal {event.get('id')}: {changes}", wall_s=now
        )
        status = _STATUS.get(str(event.get("state")), str(event.get("state", "proposed")))
        if not self._proposal_document(plant, t_h, status, f"Proposal {event.get('id')}.", now):
            return
        update, base = self._updates[plant]
        assert update.result is not None
        model = self._model(plant)
        if self.step_tests and model is not None and event.get("created", True):
            proposed = base.with_elements(
                {n: Element(e.k, e.a, e.th) for n, e in update.result.elements.items()}
            )
            op = message_operating_point(model)
            self._pending.append(self._pool.submit(self._steps, plant, t_h, base, proposed, op))

    def _proposal_document(
        self, plant: str, t_h: float, status: str, note: str, now: float
    ) -> bool:
        """Log the plant's proposal document in ``status``; False when no update is known."""
        if plant not in self._updates:
            return False
        update, base = self._updates[plant]
        assert update.result is not None
        self.log.proposal(plant, t_h, update.result, base, status=status, note=note, wall_s=now)
        return True

    def _steps(
        self, plant: str, t_h: float, base: ModelMatrix, proposed: ModelMatrix, op: OperatingPoint
    ) -> None:
        from sim.closed_loop import step_test

        before = step_test(proposed, base, self.controller, op)
        after = step_test(proposed, proposed, self.controller, op)
        self.log.step_responses(plant, t_h, [("before", before), ("after", after)])

    def _failed(self, err: BaseException) -> None:
        if not self.errors:
            sys.stderr.write(f"mpm: Rerun logging failed (recording incomplete): {err!r}\n")
        self.errors.append(err)

    def close(self) -> None:
        """Finish the step tests and the logging under way, flush and close the recording."""
        self._flush()
        self._pool.shutdown(wait=True)
        self._worker.shutdown(wait=True)
        self.recorder.close()
