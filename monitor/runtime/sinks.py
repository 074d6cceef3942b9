"""Where the daemon reports what it sees: the hook point for logging and views.

The daemon calls every registered :class:`Sink` from its main loop (never from a
Zenoh callback) with the sealed sample rows of a plant, each analysis it publishes,
and each event (plant discovered, publisher lost/back, skip reasons, proposals,
approvals, model versions). :class:`JsonLinesSink` writes events and analyses as
JSON lines (the daemon's stdout); a Rerun logger can implement the same three
methods and be passed to :class:`~monitor.runtime.daemon.Daemon`.
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Sequence
from typing import Any, Protocol, TextIO

import numpy as np
from numpy.typing import NDArray

__all__ = ["JsonLinesSink", "Sink"]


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
