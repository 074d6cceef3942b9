"""Samples at irregular times put onto the model's grid: last good value held.

Grid points are multiples of the sample time ``T`` in UTC epoch seconds. The value of
a tag at grid time ``t`` is its last good value stamped no later than ``t + T/2``: a
value logged a little late (timestamp jitter below half a sample) still counts for
its own grid point. A value older than ``max_hold_s`` is not held: the grid point is
a gap for that tag. Analysis runs on the longest stretch of grid points without gaps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from monitor.historian.export import Export

__all__ = ["Grid", "longest_complete_run", "resample"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Grid:
    """Tag values on the grid; NaN where a tag has no value young enough to hold.

    ``held[n, k]`` is True where the grid value is an older sample carried forward
    (the tag had no new good value for that grid point).
    """

    t_s: FloatArray
    values: FloatArray
    held: NDArray[np.bool_]
    tags: tuple[str, ...]
    sample_time_s: float


def resample(export: Export, sample_time_s: float, *, max_hold_s: float | None = None) -> Grid:
    """Put ``export`` on a grid of ``sample_time_s`` (default hold: three samples)."""
    T = float(sample_time_s)
    hold = 3.0 * T if max_hold_s is None else float(max_hold_s)
    tol = T / 2.0
    first = math.ceil((export.t_s[0] - tol) / T)
    last = math.floor((export.t_s[-1] + tol) / T)
    grid = T * np.arange(first, last + 1, dtype=np.float64)
    n_tags = len(export.tags)
    values = np.full((len(grid), n_tags), np.nan)
    held = np.zeros((len(grid), n_tags), dtype=bool)
    for k in range(n_tags):
        good = np.isfinite(export.values[:, k])
        t_good, v_good = export.t_s[good], export.values[good, k]
        if t_good.size == 0:
            continue
        idx = np.searchsorted(t_good, grid + tol, side="right") - 1
        ok = idx >= 0
        age = np.where(ok, grid - t_good[np.maximum(idx, 0)], np.inf)
        fresh = ok & (age <= hold)
        values[fresh, k] = v_good[idx[fresh]]
        # Held: the sample used also served the previous grid point.
        repeat = np.zeros(len(grid), dtype=bool)
        repeat[1:] = idx[1:] == idx[:-1]
        held[:, k] = fresh & repeat
    return Grid(grid, values, held, export.tags, T)


def longest_complete_run(grid: Grid, columns: list[int]) -> tuple[int, int]:
    """``(start, stop)`` of the longest stretch where every column has a value."""
    complete = np.all(np.isfinite(grid.values[:, columns]), axis=1)
    if not complete.any():
        return 0, 0
    edges = np.diff(np.concatenate([[0], complete.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    best = int(np.argmax(stops - starts))
    return int(starts[best]), int(stops[best])
