"""Closed-loop performance figures the study reports (README "Report format")."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.closed_loop import Trajectory
from sim.model import CV_NAMES, MV_NAMES
from sim.operating_point import OperatingPoint

__all__ = ["bounds_summary", "load_settling_h", "mv_excursion"]

LOAD = CV_NAMES.index("LOAD")


def load_settling_h(
    trajectory: Trajectory, *, step_at_h: float = 1.0, target: float = 0.50, band: float = 0.001
) -> float | None:
    """Time from the LOAD set-point step until LOAD stays within ``band`` of ``target``, h.

    Settled at the first sample ``t`` after which ``|LOAD(t') - target| <= band`` for
    all later samples, judged on the noise-free output; ``None`` when the last sample
    is still outside the band (read it as "longer than the test").
    """
    outside = np.abs(trajectory.y_true[:, LOAD] - target) > band
    if outside[-1]:
        return None
    idx = np.nonzero(outside)[0]
    first_inside = 0 if len(idx) == 0 else int(idx[-1]) + 1
    return float(max(trajectory.t_h[first_inside] - step_at_h, 0.0))


def mv_excursion(trajectory: Trajectory) -> dict[str, float]:
    """``max |MV(t) - MV(0)|`` per MV over the trajectory, MV units."""
    exc = np.max(np.abs(trajectory.u - trajectory.u[0]), axis=0)
    return {name: float(v) for name, v in zip(MV_NAMES, exc, strict=True)}


def bounds_summary(trajectory: Trajectory, op: OperatingPoint) -> dict[str, Any]:
    """Whether MVs kept their hard bounds; CV bound violations (noise-free) and slack."""
    mv_ok = bool(
        np.all(trajectory.u >= op.u_min - 1e-9) and np.all(trajectory.u <= op.u_max + 1e-9)
    )
    over = np.maximum(trajectory.y_true - op.y_max, 0.0).max(axis=0)
    under = np.maximum(op.y_min - trajectory.y_true, 0.0).max(axis=0)
    violation = np.maximum(over, under)
    return {
        "mv_within_bounds": mv_ok,
        "cv_within_bounds": bool(np.all(violation <= 0.0)),
        "cv_violation_max": {cv: float(v) for cv, v in zip(CV_NAMES, violation, strict=True)},
        "slack_max": {
            cv: float(v) for cv, v in zip(CV_NAMES, trajectory.slack.max(axis=0), strict=True)
        },
        "qp_active_fraction": float(np.mean(trajectory.used_solver)),
    }
