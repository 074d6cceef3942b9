"""Entity paths, timelines, display units and colours of a review recording.

Everything a plant contributes lives under one root (``plants/<id>`` in the daemon,
``runs/<run>`` in a study), so a blueprint for one plant is a function of its root:

=================================  ==========================================================
``<root>/cv/<CV>``                 CV, set-point, lower and upper bound (PSE, LOAD in %)
``<root>/mv/<MV>``                 MV, lower and upper bound
``<root>/residual``                ``y - yhat`` of the three CVs (PSE, LOAD in %)
``<root>/setpoint_driven``         ``u^r`` of the three MVs (deviation, MV units)
``<root>/quality/<gij>/...``       statistic (bars), significance bound and threshold (bands)
``<root>/quality_trend/<gij>``     score, bound, threshold at each analysis
``<root>/excitation/<MV>``         set-point-driven rms and the minimum the check asks
``<root>/analysis``                the latest analysis as a markdown table
``<root>/events``                  detection, proposal, approval, rejection, redesign
``<root>/documents/in_force``      the model the controller uses
``<root>/documents/proposal``      the latest proposal and its status
``<root>/step/<CV>``               closed-loop LOAD step test of that run's model
=================================  ==========================================================

Timelines: ``plant_time`` (a duration, the plant's own clock; the viewer shows it in
hours and minutes) and, in the daemon, ``wall_time`` (a timestamp).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.model import CV_NAMES, ELEMENT_NAMES, MV_NAMES

__all__ = [
    "BOUND_COLOR",
    "CV_NAMES",
    "ELEMENT_NAMES",
    "FLAGGED_COLOR",
    "MV_NAMES",
    "OK_COLOR",
    "PLANT_TIME",
    "THRESHOLD_COLOR",
    "WALL_TIME",
    "cv_scale",
    "cv_unit",
    "element_label",
    "mv_unit",
    "plant_root",
    "run_root",
]

PLANT_TIME = "plant_time"
"""Duration timeline: plant time (logged in seconds, shown as h:m)."""
WALL_TIME = "wall_time"
"""Timestamp timeline of the daemon: when a sample or result arrived."""

_CV_UNITS = {"PSE": "%", "LOAD": "%", "SLEV": "m3"}
_CV_SCALE = {"PSE": 100.0, "LOAD": 100.0, "SLEV": 1.0}
_MV_UNITS = {"CFF": "m3/h", "MFS": "t/h", "SFW": "m3/h"}

OK_COLOR = (70, 130, 200)
FLAGGED_COLOR = (220, 60, 50)
BOUND_COLOR = (150, 150, 150, 90)
THRESHOLD_COLOR = (230, 170, 40, 60)
SERIES_COLORS = ((240, 240, 240), (90, 200, 120), (200, 90, 90), (200, 90, 90))


def plant_root(plant_id: str) -> str:
    """Root of a plant's entities in the daemon's recording."""
    if not plant_id or "/" in plant_id:
        raise ValueError(f"plant id must be a non-empty name without '/', got {plant_id!r}")
    return f"plants/{plant_id}"


def run_root(run: str) -> str:
    """Root of one run's entities in a study's recording."""
    return f"runs/{run}"


def cv_scale(names: tuple[str, ...] = CV_NAMES) -> NDArray[np.float64]:
    """Factor from model units to display units per CV (fractions to % for PSE, LOAD)."""
    return np.array([_CV_SCALE.get(n, 1.0) for n in names])


def cv_unit(name: str) -> str:
    """Display unit of a CV."""
    return _CV_UNITS.get(name, "")


def mv_unit(name: str) -> str:
    """Display unit of an MV."""
    return _MV_UNITS.get(name, "")


def element_label(
    element: str, cvs: tuple[str, ...] = CV_NAMES, mvs: tuple[str, ...] = MV_NAMES
) -> str:
    """``"g21 LOAD / CFF"``: the element with the CV and MV it links."""
    i, j = int(element[1]) - 1, int(element[2]) - 1
    return f"{element} {cvs[i]} / {mvs[j]}"
