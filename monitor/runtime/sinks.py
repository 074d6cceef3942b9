"""Where the daemon reports what it sees: the hook point for logging and views.

The daemon calls every registered :class:`Sink` from its main loop (never from a
Zenoh callback) with the sealed sample rows of a plant, each analysis it publishes,
and each event (plant discovered, publisher lost/back, skip reasons, proposals,
approvals, model versions). :class:`JsonLinesSink` writes events and analyses as
JSON lines (the daemon's stdout); a Rerun logger can implement the same three
methods and be passed to :class:`~monitor.runtime.daemon.Daemon`. :class:`Reporter`
is what the daemon's parts report through: every sink, and the bus where an event
has a key.
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, TextIO

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    import zenoh

    from monitor.analysis import DetectionOutcome, UpdateOutcome
    from monitor.window import Window

__all__ = ["JsonLinesSink", "Reporter", "Sink"]


class Sink(Protocol):
    """Receives what the daemon sees; implementations must not block for long."""

    def samples(
        self, plant: str, first_seq: int, rows: NDArray[np.float64], signals: Sequence[str]
    ) -> None: ...

    def analysis(self, plant: str, verdict: dict[str, Any]) -> None: ...

    def event(self, plant: str, event: dict[str, Any]) -> None: ...


class JsonLinesSink:
    """One JSON object per line: ``{"event": kind, "plant": id, ...}`` (flushed)."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stdout
        self.lock = threading.Lock()

    def write(self, obj: dict[str, Any]) -> None:
        with self.lock:
            self.stream.write(json.dumps(obj, default=str) + "\n")
            self.stream.flush()

    def samples(
        self, plant: str, first_seq: int, rows: NDArray[np.float64], signals: Sequence[str]
    ) -> None:
        return None

    def analysis(self, plant: str, verdict: dict[str, Any]) -> None:
        self.write({"event": "verdict", "plant": plant, **verdict})

    def event(self, plant: str, event: dict[str, Any]) -> None:
        self.write({"plant": plant, **event})


class Reporter:
    """The sinks and the bus, as the daemon's parts report to them (from the main loop).

    Parameters
    ----------
    session : the daemon's Zenoh session (events with a key are also put there).
    sinks : the registered sinks, called in order.
    """

    def __init__(self, session: zenoh.Session, sinks: Sequence[Sink] = ()) -> None:
        self.session = session
        self.sinks = list(sinks)

    def event(self, plant: str, event: dict[str, Any], key: str | None = None) -> None:
        """Hand ``event`` to every sink and, when ``key`` is given, put it on the bus."""
        for sink in self.sinks:
            sink.event(plant, event)
        if key is not None:
            self.session.put(key, json.dumps({"schema": 1, "plant": plant, **event}).encode())

    def samples(
        self, plant: str, first_seq: int, rows: NDArray[np.float64], signals: Sequence[str]
    ) -> None:
        """Hand sealed rows to every sink."""
        for sink in self.sinks:
            sink.samples(plant, first_seq, rows, signals)

    def analysis(
        self,
        plant: str,
        verdict: dict[str, Any],
        window: Window,
        detection: DetectionOutcome,
        update: UpdateOutcome | None,
    ) -> None:
        """Hand a verdict to every sink, and what is behind it to those that show it."""
        for sink in self.sinks:
            sink.analysis(plant, verdict)
            detail = getattr(sink, "analysis_detail", None)  # the Rerun sink's richer view
            if detail is not None:
                detail(plant, verdict, window, detection, update)
