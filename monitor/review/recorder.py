"""The daemon's recorder: one object, called with each plant's new samples and results.

Memory stays bounded on a long run: the file sink streams to disk and rolls over to
a new file per plant and plant-day (``<stem>.<plant>.day<NNNN>.rrd`` next to the
``--rrd`` path; ``roll_hours`` changes the period), each file self-contained (styles,
blueprint and the model in force are logged again at its start); the live server
keeps at most ``server_memory_limit`` and drops the oldest data first. Every call
takes whole arrays (``send_columns``), never one sample at a time.

Thread use: every method sets the stream's time for the calling thread only and
resets it, so the daemon may call from its ingest and analysis threads; calls that
may roll a file over are serialised by a lock.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from monitor.analysis import DetectionOutcome
from monitor.review.blueprint import plant_blueprint
from monitor.review.documents import log_document, log_event, model_markdown, proposal_markdown
from monitor.review.layout import plant_root
from monitor.review.quality import log_detection, log_quality_styles
from monitor.review.signals import (
    log_plant_samples,
    log_residuals,
    log_setpoint_driven,
    log_signal_styles,
    time_columns,
)
from monitor.review.sinks import SinkOptions, open_recording
from monitor.review.steps import log_step_test
from monitor.review.timing import At
from monitor.types import UpdateResult
from monitor.window import Window
from sim.closed_loop import Trajectory
from sim.model import ModelMatrix
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint

__all__ = ["PlantRecorder", "rolling_path"]

FloatArray = NDArray[np.float64]


def rolling_path(rrd: Path, plant_id: str, day: int) -> Path:
    """File of ``plant_id``'s plant-day ``day`` next to ``rrd``."""
    return rrd.with_name(f"{rrd.stem}.{plant_id}.day{day:04d}.rrd")


@dataclass
class _PlantState:
    file: rr.RecordingStream | None = None
    day: int | None = None
    in_force: str | None = None
    residual_until_h: float = -math.inf
    files: list[Path] = field(default_factory=list)


class PlantRecorder:
    """Review recording of the live daemon, per plant under ``plants/<id>``.

    Parameters
    ----------
    options : sinks (``rrd``: rolling files; ``mode``: live server or viewer).
    app_id : the Rerun application id.
    op : operating point whose limits are drawn as bounds.
    roll_hours : plant time covered by one file (24 h: a file per plant-day).
    """

    def __init__(
        self,
        options: SinkOptions,
        *,
        app_id: str = "mpm-monitor",
        recording_id: str | None = None,
        op: OperatingPoint = PAPER_OPERATING_POINT,
        roll_hours: float = 24.0,
    ) -> None:
        if roll_hours <= 0:
            raise ValueError(f"roll_hours must be > 0, got {roll_hours}")
        self.options = options
        self.app_id = app_id
        self.recording_id = recording_id or time.strftime("live-%Y%m%dT%H%M%S")
        self.op = op
        self.roll_hours = roll_hours
        self._plants: dict[str, _PlantState] = {}
        self._lock = threading.Lock()
        self.live: rr.RecordingStream | None = None
        self.url: str | None = None
        if options.mode is not None:
            live_opts = SinkOptions(
                mode=options.mode,
                bind_ip=options.bind_ip,
                port=options.port,
                server_memory_limit=options.server_memory_limit,
                viewer_memory_limit=options.viewer_memory_limit,
            )
            self.live, self.url = open_recording(app_id, self.recording_id, live_opts, None)

    # -- streams -------------------------------------------------------------------
    def files(self, plant_id: str) -> list[Path]:
        """The files written so far for ``plant_id``, oldest first."""
        state = self._plants.get(plant_id)
        return list(state.files) if state else []

    def _state(self, plant_id: str) -> _PlantState:
        state = self._plants.get(plant_id)
        if state is None:
            state = self._plants[plant_id] = _PlantState()
            if self.live is not None:
                root = plant_root(plant_id)
                log_signal_styles(self.live, root)
                log_quality_styles(self.live, root)
                self.live.send_blueprint(plant_blueprint(list(self._plants)), make_active=True)
        return state

    def _streams(self, plant_id: str, t_h: float) -> list[rr.RecordingStream]:
        """The live stream and the plant's file for the plant-day of ``t_h``."""
        with self._lock:
            state = self._state(plant_id)
            out = [self.live] if self.live is not None else []
            if self.options.rrd is None:
                return out
            day = int(t_h // self.roll_hours)
            if state.file is None or state.day != day:
                self._roll(plant_id, state, day)
            assert state.file is not None
            return [*out, state.file]

    def _roll(self, plant_id: str, state: _PlantState, day: int) -> None:
        if state.file is not None:
            state.file.flush(timeout_sec=10.0)
            state.file.disconnect()
        assert self.options.rrd is not None
        path = rolling_path(Path(self.options.rrd), plant_id, day)
        rec, _ = open_recording(
            self.app_id,
            f"{self.recording_id}-{plant_id}-day{day:04d}",
            SinkOptions(rrd=path),
            plant_blueprint([plant_id]),
        )
        root = plant_root(plant_id)
        log_signal_styles(rec, root)
        log_quality_styles(rec, root)
        if state.in_force is not None:
            rec.log(
                f"{root}/documents/in_force",
                rr.TextDocument(state.in_force, media_type=rr.MediaType.MARKDOWN),
                static=True,
            )
        state.file, state.day = rec, day
        state.files.append(path)

    # -- what the daemon calls -------------------------------------------------------
    def samples(
        self,
        plant_id: str,
        t_h: FloatArray,
        y: FloatArray,
        u: FloatArray,
        r: FloatArray,
        *,
        seq: NDArray[np.int64] | None = None,
        wall_s: FloatArray | None = None,
        op: OperatingPoint | None = None,
    ) -> None:
        """New samples of a plant: plant times (h), CVs, MVs, set-points (model units).

        ``op`` gives the bounds drawn (the recorder's operating point by default). A
        batch that crosses a plant-day boundary is split between the two files.
        """
        t_h = np.asarray(t_h, float)
        if len(t_h) == 0:
            return
        days = np.floor(t_h / self.roll_hours)
        for day in np.unique(days):
            m = days == day
            idx = time_columns(
                t_h[m],
                seq=None if seq is None else np.asarray(seq)[m],
                wall_s=None if wall_s is None else np.asarray(wall_s)[m],
            )
            for rec in self._streams(plant_id, float(t_h[m][0])):
                log_plant_samples(rec, plant_root(plant_id), idx, y[m], u[m], r[m], op or self.op)

    def analysis(
        self,
        plant_id: str,
        t_h: float,
        outcome: DetectionOutcome,
        *,
        window: Window | None = None,
        wall_s: float | None = None,
        event: bool = True,
    ) -> None:
        """An analysis at plant time ``t_h``: grid, trends, summary, and its event.

        With ``window``, the residuals and ``u^r`` of the window's samples not logged
        before are logged too (overlapping windows are not drawn twice).
        """
        from monitor.review.study import detection_event

        root = plant_root(plant_id)
        when = At(t_h=t_h, wall_s=wall_s)
        streams = self._streams(plant_id, t_h)
        if window is not None:
            from plugins.setpoint_driven import project_on_setpoints

            state = self._plants[plant_id]
            new = window.t_h > state.residual_until_h
            if np.any(new):
                idx = time_columns(window.t_h[new])
                ur = project_on_setpoints(window).ur[new]
                for rec in streams:
                    log_residuals(rec, root, idx, window.residuals[new])
                    log_setpoint_driven(rec, root, idx, ur)
                state.residual_until_h = float(window.t_h[-1])
        kind, text = detection_event(outcome)
        for rec in streams:
            log_detection(rec, root, outcome, when)
            if event:
                log_event(rec, f"{root}/events", kind, text, when)

    def event(
        self,
        plant_id: str,
        t_h: float,
        kind: str,
        text: str,
        *,
        level: str | None = None,
        wall_s: float | None = None,
    ) -> None:
        """A text-log event (kinds in :data:`monitor.review.documents.EVENT_KINDS`)."""
        for rec in self._streams(plant_id, t_h):
            log_event(rec, f"{plant_root(plant_id)}/events", kind, text, At(t_h, wall_s), level)

    def proposal(
        self,
        plant_id: str,
        t_h: float,
        update: UpdateResult,
        model: ModelMatrix,
        *,
        status: str = "proposed",
        note: str = "",
        wall_s: float | None = None,
    ) -> None:
        """The latest proposal's document with its status (proposed, approved, ...)."""
        text = proposal_markdown(update, model, status=status, note=note)
        for rec in self._streams(plant_id, t_h):
            log_document(rec, f"{plant_root(plant_id)}/documents/proposal", text, At(t_h, wall_s))

    def model_in_force(
        self,
        plant_id: str,
        t_h: float,
        model: ModelMatrix,
        *,
        note: str = "",
        wall_s: float | None = None,
    ) -> None:
        """The model the controller uses from ``t_h`` on (start-up and each redesign)."""
        text = model_markdown("Model in force", model, note)
        streams = self._streams(plant_id, t_h)
        self._plants[plant_id].in_force = text
        for rec in streams:
            log_document(rec, f"{plant_root(plant_id)}/documents/in_force", text, At(t_h, wall_s))

    def step_responses(
        self,
        plant_id: str,
        t_h: float,
        responses: Sequence[tuple[str, Trajectory]],
    ) -> None:
        """Closed-loop step tests (e.g. ``("before", old), ("after", new)``) drawn from
        plant time ``t_h`` on, under ``plants/<id>/<name>/step``."""
        root = plant_root(plant_id)
        for rec in self._streams(plant_id, t_h):
            for name, traj in responses:
                log_step_test(rec, f"{root}/{name}", traj, self.op, offset_h=t_h)

    def close(self) -> None:
        """Flush and close every stream (the live server stops with it)."""
        with self._lock:
            for state in self._plants.values():
                if state.file is not None:
                    state.file.flush(timeout_sec=10.0)
                    state.file.disconnect()
                    state.file = None
            if self.live is not None:
                self.live.flush(timeout_sec=10.0)
                self.live.disconnect()
                self.live = None
