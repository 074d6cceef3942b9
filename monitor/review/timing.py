"""Where a single-row log lands: static, or at a plant time (and wall time)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import rerun as rr

from monitor.review.layout import PLANT_TIME, WALL_TIME

__all__ = ["At", "at"]


@dataclass(frozen=True)
class At:
    """A plant time (h) and optional wall time (s since the epoch); ``None`` = static.

    A study logs each run's single analysis as static data (it holds for the whole
    run, and a viewer opened at the start shows it); the daemon logs at the plant
    time the analysis ran.
    """

    t_h: float | None = None
    wall_s: float | None = None

    @property
    def static(self) -> bool:
        return self.t_h is None


STATIC = At()


@contextmanager
def at(rec: rr.RecordingStream, when: At) -> Iterator[bool]:
    """Set this thread's times for ``rec`` to ``when``; yields whether to log static."""
    if when.static:
        yield True
        return
    assert when.t_h is not None
    rec.set_time(PLANT_TIME, duration=when.t_h * 3600.0)
    if when.wall_s is not None:
        rec.set_time(WALL_TIME, timestamp=when.wall_s)
    try:
        yield False
    finally:
        rec.reset_time()
