"""The daemon's Rerun sink: ``mpm monitor --rrd PATH`` / ``--rerun serve``.

It implements the daemon's reporting hook (:class:`monitor.service.sinks.Sink`:
``samples``, ``analysis``, ``event``) on top of :class:`~monitor.review.recorder.PlantRecorder`,
plus ``analysis_detail`` (the window, detection and update behind a verdict), which
the daemon calls when a sink has it, so the recording holds the same views as a
study's: residuals and ``u^r`` of each analysed window, the statistic grid with the
correlation curves, excitation, proposals as documents.

Plant time is ``seq * T`` (h) with the sample time of the plant's model; wall time is
when the daemon handed the rows over. On a new proposal, the LOAD step tests are run in a
background thread (never in the daemon's loop): the updated model standing in for
the plant, under the controller of the model in force ("before") and of the proposal
("after"), drawn from the proposal's plant time on.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from monitor.analysis import DetectionOutcome, UpdateOutcome
from monitor.review.recorder import PlantRecorder
from monitor.review.sinks import SinkOptions
from monitor.window import Window
from sim.model import Element, ModelMatrix
from sim.mpc import ControllerSettings
from sim.operating_point import OperatingPoint

__all__ = ["RerunSink"]

_STATUS = {"pending": "proposed"}
"""The store's proposal states shown under the document's wording."""


class _ModelMessage(Protocol):
    version: int
    sample_time_h: float

    def to_matrix(self) -> ModelMatrix: ...

    def to_operating_point(self) -> OperatingPoint: ...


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
        self.controller = controller
        self.step_tests = step_tests
        self._models: dict[str, _ModelMessage] = {}
        self._last_t: dict[str, float] = {}
        self._updates: dict[str, tuple[UpdateOutcome, ModelMatrix]] = {}
        self._lookup: Any = None
        self._proposals: dict[str, dict[str, Any]] = {}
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

    def _model(self, plant: str) -> _ModelMessage | None:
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
        col = {s: i for i, s in enumerate(signals)}
        matrix = model.to_matrix()
        u = rows[:, [col[f"mv/{m}"] for m in matrix.mv_names]]
        y = rows[:, [col[f"cv/{c}"] for c in matrix.cv_names]]
        r = rows[:, [col[f"sp/{c}"] for c in matrix.cv_names]]
        seq = first_seq + np.arange(len(rows), dtype=np.int64)
        t_h = seq.astype(np.float64) * model.sample_time_h
        self._last_t[plant] = float(t_h[-1])
        self.recorder.op = model.to_operating_point()
        wall = np.full(len(rows), time.time())
        self.recorder.samples(plant, t_h, y, u, r, seq=seq, wall_s=wall)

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
        self.recorder.analysis(plant, t_h, detection, window=window, wall_s=time.time())
        if update is not None and update.result is not None and update.result.elements:
            self._updates[plant] = (update, window.model)
        event = self._proposals.pop(plant, None)
        if event is not None:
            self._proposal(plant, event, time.time())

    def event(self, plant: str, event: dict[str, Any]) -> None:
        kind = str(event.get("event", ""))
        now = time.time()
        t_h = self._last_t.get(plant, 0.0)
        model = self._model(plant)
        if kind == "plant":
            if model is not None:
                self.recorder.model_in_force(
                    plant, t_h, model.to_matrix(), note="At start of monitoring.", wall_s=now
                )
            self.recorder.event(
                plant, t_h, "info", f"monitoring on model version {event.get('model_version')}"
            )
        elif kind == "model":
            if model is not None:
                t_h = float(event.get("active_from_seq", 0)) * model.sample_time_h
                matrix = model.to_matrix()
                self.recorder.model_in_force(plant, t_h, matrix, wall_s=now)
            prop = event.get("proposal_id")
            self.recorder.event(
                plant,
                t_h,
                "redesign" if prop else "info",
                f"controller on model version {event.get('version')}"
                + (f" from proposal {prop}" if prop else ""),
                wall_s=now,
            )
        elif kind == "proposal":
            # The daemon announces a proposal before it hands over the analysis behind
            # it (analysis_detail), which carries the update the document shows.
            self._proposals[plant] = event
        elif kind in ("approved", "rejected"):
            prop = event.get("proposal_id")
            auto = " (auto-approve)" if event.get("auto") else ""
            status = "approved" if kind == "approved" else "rejected"
            self.recorder.event(
                plant,
                t_h,
                "approval" if kind == "approved" else "rejection",
                f"proposal {prop} {status}{auto}",
                wall_s=now,
            )
            if plant in self._updates:
                update, base = self._updates[plant]
                assert update.result is not None
                self.recorder.proposal(
                    plant,
                    t_h,
                    update.result,
                    base,
                    status=status,
                    note=f"Proposal {prop}.",
                    wall_s=now,
                )
        elif kind in ("skip", "publisher_lost", "publisher_back", "publisher_restarted"):
            text = ", ".join(f"{k} {v}" for k, v in event.items() if k != "event")
            self.recorder.event(plant, t_h, "info", f"{kind}: {text}", wall_s=now)
        elif kind:
            self.recorder.event(plant, t_h, "info", kind, wall_s=now)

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
        self.recorder.event(
            plant, t_h, "proposal", f"{created} proposal {event.get('id')}: {changes}", wall_s=now
        )
        if plant not in self._updates:
            return
        update, base = self._updates[plant]
        assert update.result is not None
        self.recorder.proposal(
            plant,
            t_h,
            update.result,
            base,
            status=_STATUS.get(str(event.get("state")), str(event.get("state", "proposed"))),
            note=f"Proposal {event.get('id')}.",
            wall_s=now,
        )
        model = self._model(plant)
        if self.step_tests and model is not None and event.get("created", True):
            proposed = base.with_elements(
                {n: Element(e.k, e.a, e.th) for n, e in update.result.elements.items()}
            )
            op = model.to_operating_point()
            self._pending.append(self._pool.submit(self._steps, plant, t_h, base, proposed, op))

    def _steps(
        self, plant: str, t_h: float, base: ModelMatrix, proposed: ModelMatrix, op: OperatingPoint
    ) -> None:
        from sim.closed_loop import step_test

        before = step_test(proposed, base, self.controller, op)
        after = step_test(proposed, proposed, self.controller, op)
        self.recorder.step_responses(plant, t_h, [("before", before), ("after", after)])

    def close(self) -> None:
        """Finish the step tests under way, flush and close the recording."""
        self._pool.shutdown(wait=True)
        self.recorder.close()
