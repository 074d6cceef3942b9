"""The JSON lines a child process prints, read on a thread and waited on with a bound.

Every ``mpm`` service prints one JSON object per stdout line (``ready``, ``verdict``,
``applied`` ...). :class:`JsonLines` keeps them all (:attr:`JsonLines.items`), hands
each to an optional callback, and lets a caller wait for one: :meth:`JsonLines.wait`
the first matching line ever, :meth:`JsonLines.next` the first matching one after
the line the previous ``next`` returned (successive events of one kind, in order).
A wait ends with :class:`TimeoutError` after its bound, or as soon as the stream has
ended without a match. Used by :mod:`monitor.demo.children` and by the tests.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from typing import IO, Any

__all__ = ["JsonLines", "Match"]

Match = Callable[[dict[str, Any]], bool] | str
"""A predicate on a line, or an event name (matches lines whose ``event`` is it)."""


def _predicate(match: Match) -> Callable[[dict[str, Any]], bool]:
    if isinstance(match, str):
        return lambda item: item.get("event") == match
    return match


class JsonLines:
    """The JSON-object lines of ``stream``, read by a daemon thread named ``name``.

    ``on_line`` is called on the reader thread with each line (it must not block);
    lines that are not JSON objects are skipped.
    """

    def __init__(
        self,
        stream: IO[str],
        on_line: Callable[[dict[str, Any]], None] | None = None,
        *,
        name: str = "mpm-json-lines",
    ) -> None:
        self.items: list[dict[str, Any]] = []
        self.cond = threading.Condition()
        self.on_line = on_line
        self._cursor = 0
        self.thread = threading.Thread(target=self._read, args=(stream,), name=name, daemon=True)
        self.thread.start()

    def _read(self, stream: IO[str]) -> None:
        try:
            for line in stream:
                try:
                    obj = json.loads(line)
                except ValueError:
                    continue
                if not isinstance(obj, dict):
                    continue
                if self.on_line is not None:
                    self.on_line(obj)
                with self.cond:
                    self.items.append(obj)
                    self.cond.notify_all()
        finally:
            with self.cond:
                self.cond.notify_all()

    def _wait_from(self, start: int, match: Match, timeout: float) -> tuple[int, dict[str, Any]]:
        pred = _predicate(match)
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for index in range(start, len(self.items)):
                    if pred(self.items[index]):
                        return index, self.items[index]
                start = len(self.items)
                left = deadline - time.monotonic()
                if left <= 0 or not self.thread.is_alive():
                    ended = "" if self.thread.is_alive() else " (the stream ended)"
                    raise TimeoutError(
                        f"no matching line within {timeout:g} s{ended}; last lines: "
                        f"{self.items[-5:]}"
                    )
                self.cond.wait(min(left, 0.5))

    def wait(self, match: Match, timeout: float = 30.0) -> dict[str, Any]:
        """The first line ever that matches; :class:`TimeoutError` after ``timeout`` s."""
        return self._wait_from(0, match, timeout)[1]

    def next(self, match: Match, timeout: float = 30.0) -> dict[str, Any]:
        """The first matching line after the one the previous ``next`` returned."""
        index, item = self._wait_from(self._cursor, match, timeout)
        self._cursor = index + 1
        return item

    def matching(self, match: Match | None = None) -> list[dict[str, Any]]:
        """Every line so far that matches (all of them without ``match``)."""
        pred = _predicate(match) if match is not None else (lambda _item: True)
        with self.cond:
            return [i for i in self.items if pred(i)]

    def count(self, match: Match) -> int:
        """How many lines so far match."""
        return len(self.matching(match))
