"""Closed-loop LOAD step tests as plant signals under ``<root>/step``.

The step test of a run (noise-free, disturbance-free LOAD set-point step) is logged
with the same entities as the plant's own signals, under ``<root>/step/cv/...`` and
``<root>/step/mv/...``, so the original and the updated model's responses can sit
side by side (the paper's Figs. 9-10). ``offset_h`` shifts it on the plant-time
timeline (the daemon draws a proposal's step tests from the proposal's time on).
"""

from __future__ import annotations

import rerun as rr

from monitor.review.signals import log_plant_samples, log_signal_styles, time_columns
from sim.closed_loop import Trajectory
from sim.operating_point import OperatingPoint

__all__ = ["log_step_test"]


def log_step_test(
    rec: rr.RecordingStream,
    root: str,
    step: Trajectory,
    op: OperatingPoint,
    *,
    offset_h: float = 0.0,
) -> None:
    """The step test ``step`` under ``<root>/step`` (CVs in display units, MVs)."""
    base = f"{root}/step"
    log_signal_styles(rec, base)
    log_plant_samples(rec, base, time_columns(step.t_h + offset_h), step.y_true, step.u, step.r, op)
