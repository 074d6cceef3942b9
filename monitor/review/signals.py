"""Plant signals as whole columns: CVs with set-points and bounds, MVs with bounds,
residuals ``y - yhat`` and the set-point-driven MV components ``u^r``.

Every function takes arrays of samples and sends them in one ``send_columns`` call
per entity (no per-sample logging), on the ``plant_time`` timeline and, when given,
``wall_time`` and the publisher's sequence number ``seq``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from monitor.review.layout import (
    PLANT_TIME,
    SERIES_COLORS,
    WALL_TIME,
    cv_scale,
    cv_unit,
    mv_unit,
)
from sim.model import CV_NAMES, MV_NAMES
from sim.operating_point import OperatingPoint

__all__ = [
    "log_plant_samples",
    "log_residuals",
    "log_setpoint_driven",
    "log_signal_styles",
    "time_columns",
]

FloatArray = NDArray[np.float64]


def time_columns(
    t_h: FloatArray,
    *,
    seq: NDArray[np.int64] | None = None,
    wall_s: FloatArray | None = None,
) -> list[rr.TimeColumn]:
    """Index columns: plant time (h, logged as a duration), optional wall time and seq.

    Parameters
    ----------
    t_h : (N,) plant time, h.
    seq : (N,) sample sequence numbers, or None.
    wall_s : (N,) arrival time, s since the Unix epoch, or None.
    """
    cols = [rr.TimeColumn(PLANT_TIME, duration=np.asarray(t_h, float) * 3600.0)]
    if wall_s is not None:
        cols.append(rr.TimeColumn(WALL_TIME, timestamp=np.asarray(wall_s, float)))
    if seq is not None:
        cols.append(rr.TimeColumn("seq", sequence=np.asarray(seq, np.int64)))
    return cols


def log_signal_styles(
    rec: rr.RecordingStream,
    root: str,
    cvs: Sequence[str] = CV_NAMES,
    mvs: Sequence[str] = MV_NAMES,
) -> None:
    """Static series names and colours of a plant's signal entities (logged once)."""
    for cv in cvs:
        unit = cv_unit(cv)
        rec.log(
            f"{root}/cv/{cv}",
            rr.SeriesLines(
                names=[f"{cv} ({unit})", "set-point", "low bound", "high bound"],
                colors=list(SERIES_COLORS),
                widths=[1.5, 1.5, 1.0, 1.0],
            ),
            static=True,
        )
    for mv in mvs:
        rec.log(
            f"{root}/mv/{mv}",
            rr.SeriesLines(
                names=[f"{mv} ({mv_unit(mv)})", "low bound", "high bound"],
                colors=[SERIES_COLORS[0], SERIES_COLORS[2], SERIES_COLORS[3]],
                widths=[1.5, 1.0, 1.0],
            ),
            static=True,
        )
    rec.log(
        f"{root}/residual",
        rr.SeriesLines(names=[f"{cv} ({cv_unit(cv)})" for cv in cvs], widths=1.0),
        static=True,
    )
    rec.log(
        f"{root}/setpoint_driven",
        rr.SeriesLines(names=[f"{mv} u^r ({mv_unit(mv)})" for mv in mvs], widths=1.5),
        static=True,
    )


def log_plant_samples(
    rec: rr.RecordingStream,
    root: str,
    indexes: list[rr.TimeColumn],
    y: FloatArray,
    u: FloatArray,
    r: FloatArray,
    op: OperatingPoint,
    cvs: Sequence[str] = CV_NAMES,
    mvs: Sequence[str] = MV_NAMES,
) -> None:
    """CVs with set-points and bounds, MVs with bounds (display units), one batch each.

    Parameters
    ----------
    indexes : from :func:`time_columns`, one entry per sample.
    y, r : (N, n_cv) measured CVs and set-points, model units.
    u : (N, n_mv) MVs, model units.
    op : operating point whose limits are drawn as bounds.
    """
    n = len(y)
    scale = cv_scale(tuple(cvs))
    for i, cv in enumerate(cvs):
        cols = np.empty((n, 4))
        cols[:, 0] = y[:, i] * scale[i]
        cols[:, 1] = r[:, i] * scale[i]
        cols[:, 2] = op.y_min[i] * scale[i]
        cols[:, 3] = op.y_max[i] * scale[i]
        rec.send_columns(
            f"{root}/cv/{cv}", indexes=indexes, columns=rr.Scalars.columns(scalars=cols)
        )
    for j, mv in enumerate(mvs):
        cols = np.empty((n, 3))
        cols[:, 0] = u[:, j]
        cols[:, 1] = op.u_min[j]
        cols[:, 2] = op.u_max[j]
        rec.send_columns(
            f"{root}/mv/{mv}", indexes=indexes, columns=rr.Scalars.columns(scalars=cols)
        )


def log_residuals(
    rec: rr.RecordingStream,
    root: str,
    indexes: list[rr.TimeColumn],
    residuals: FloatArray,
    cvs: Sequence[str] = CV_NAMES,
) -> None:
    """``y - yhat`` (N, n_cv), model units in, display units out."""
    scaled = np.asarray(residuals, float) * cv_scale(tuple(cvs))
    rec.send_columns(
        f"{root}/residual", indexes=indexes, columns=rr.Scalars.columns(scalars=scaled)
    )


def log_setpoint_driven(
    rec: rr.RecordingStream, root: str, indexes: list[rr.TimeColumn], ur: FloatArray
) -> None:
    """``u^r`` (N, n_mv): the set-point-driven MV components, MV units."""
    rec.send_columns(
        f"{root}/setpoint_driven",
        indexes=indexes,
        columns=rr.Scalars.columns(scalars=np.asarray(ur, float)),
    )
