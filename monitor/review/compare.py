"""``mpm compare --rrd``: one recording of a whole comparison.

Each scenario, seed and run gets a root ``compare/<scenario>/seed<seed>/<run>`` with
its plant signals, residuals and ``u^r``; under it each detector has its own
statistic grid, trends and summary (``<root>/<detector>/quality/...``) and one event.
The default blueprint has a tab per scenario showing the first seed's mismatch run
(the nominal run for a scenario without mismatch): the signals on top, then the
detectors' 3x3 grids side by side, so they can be read against each other on the
same window. The other seeds and runs are in the recording too.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun as rr
import rerun.blueprint as rrb

from monitor.analysis import DetectionOutcome
from monitor.review.blueprint import plant_signals_grid, quality_grid
from monitor.review.documents import log_event
from monitor.review.quality import log_detection, log_quality_styles
from monitor.review.signals import (
    log_plant_samples,
    log_residuals,
    log_setpoint_driven,
    log_signal_styles,
    time_columns,
)
from monitor.review.sinks import SinkOptions, open_recording
from monitor.review.study import detection_event
from monitor.review.timing import STATIC, At
from monitor.window import Window
from sim.closed_loop import Trajectory
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint

__all__ = ["CompareRecorder", "compare_blueprint", "compare_root"]


def compare_root(scenario: str, seed: int, run: str) -> str:
    """Root of one compared window."""
    return f"compare/{scenario}/seed{seed}/{run}"


def compare_blueprint(
    shown: Sequence[tuple[str, int, str]], detectors: Sequence[str], duration_h: float
) -> rrb.Blueprint:
    """A tab per (scenario, seed, run) in ``shown``: signals, then each detector's grid."""
    tabs = []
    for scenario, seed, run in shown:
        root = compare_root(scenario, seed, run)
        grids = [quality_grid(f"{root}/{d}", title=d) for d in detectors]
        tabs.append(
            rrb.Vertical(
                plant_signals_grid(root, x_range_h=(0.0, duration_h), third=f"{root}/events"),
                rrb.Horizontal(*grids),
                row_shares=[3, 3],
                name=f"{scenario} ({run}, seed {seed})",
            )
        )
    top: rrb.Container = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs, active_tab=0)
    return rrb.Blueprint(top, collapse_panels=True)


class CompareRecorder:
    """The ``on_window`` callback of :func:`monitor.compare.compare_detectors`."""

    def __init__(
        self,
        options: SinkOptions,
        shown: Sequence[tuple[str, int, str]],
        detectors: Sequence[str],
        duration_h: float,
        op: OperatingPoint = PAPER_OPERATING_POINT,
    ) -> None:
        blueprint = compare_blueprint(shown, detectors, duration_h)
        self.rec, self.url = open_recording("mpm-compare", "compare", options, blueprint)
        self.op = op

    def __call__(
        self,
        scenario: str,
        seed: int,
        run: str,
        trajectory: Trajectory,
        window: Window,
        outcomes: dict[str, DetectionOutcome],
    ) -> None:
        from plugins.setpoint_driven import project_on_setpoints

        rec, root = self.rec, compare_root(scenario, seed, run)
        log_signal_styles(rec, root)
        idx = time_columns(trajectory.t_h)
        log_plant_samples(rec, root, idx, trajectory.y, trajectory.u, trajectory.r, self.op)
        log_residuals(rec, root, idx, window.residuals)
        log_setpoint_driven(rec, root, idx, project_on_setpoints(window).ur)
        end = At(t_h=float(trajectory.t_h[-1]))
        for name, outcome in outcomes.items():
            log_quality_styles(rec, f"{root}/{name}")
            log_detection(rec, f"{root}/{name}", outcome, STATIC)
            kind, text = detection_event(outcome)
            log_event(rec, f"{root}/events", kind, text, end)

    def close(self) -> rr.RecordingStream:
        """Flush; returns the stream (keep it while serving)."""
        self.rec.flush(timeout_sec=30.0)
        return self.rec
