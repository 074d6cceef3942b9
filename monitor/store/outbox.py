"""The daemon's writes to the store, kept in memory while the store cannot take them.

A write that fails because of the file (disk full, a file-size limit, a read-only
file, an I/O error: :class:`~monitor.store.opening.StoreIOError`) must not lose the
finding it carries, nor stop the analyses. :class:`Outbox` queues every write in
order; while the store fails, the queue is kept (the store is *degraded*), retried
every ``retry_s`` seconds, and written in the same order once the store takes it
again. Later writes wait behind an earlier failed one, so the store never holds a
verdict without the proposal it names. Writes with the same ``key`` (a plant's
resume position) replace each other: only the newest matters.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from monitor.store.database import Store
from monitor.store.opening import StoreIOError

__all__ = ["Outbox"]

MAX_QUEUED_VERDICTS = 10_000  # older queued verdicts give way (counted); proposals never do


@dataclass
class _Write:
    label: str
    run: Callable[[Store], Any]
    done: Callable[[Any], None] | None
    key: str | None


class Outbox:
    """Ordered, retried writes to ``store`` (see the module docstring)."""

    def __init__(self, store: Store, *, retry_s: float = 1.0) -> None:
        self.store = store
        self.retry_s = retry_s
        self.queue: deque[_Write] = deque()
        self.error = ""
        self.since: float | None = None  # wall time the store became degraded
        self.failures = 0  # failed attempts
        self.written_late = 0  # writes that succeeded only on a retry
        self.verdicts_dropped = 0
        self._next_try = 0.0

    @property
    def degraded(self) -> bool:
        return bool(self.queue)

    def write(
        self,
        label: str,
        run: Callable[[Store], Any],
        done: Callable[[Any], None] | None = None,
        *,
        key: str | None = None,
    ) -> bool:
        """Run ``run(store)`` now if nothing waits, else queue it; whether it was written.

        ``done(result)`` is called once it is written (now or on a later retry).
        """
        if key is not None:
            for i, w in enumerate(self.queue):
                if w.key == key:
                    del self.queue[i]
                    break
        self.queue.append(_Write(label, run, done, key))
        if label == "verdict":
            self._cap_verdicts()
        return self.flush(force=len(self.queue) == 1) and not self.queue

    def flush(self, *, force: bool = False) -> bool:
        """Write what is queued, oldest first, until one fails; whether all was written.

        Without ``force`` nothing is tried before ``retry_s`` after the last failure.
        """
        if not self.queue:
            return True
        now = time.monotonic()
        if not force and now < self._next_try:
            return False
        late = self.since is not None
        while self.queue:
            w = self.queue[0]
            try:
                result = w.run(self.store)
            except StoreIOError as err:
                self.failures += 1
                self.error = str(err)
                if self.since is None:
                    self.since = time.time()
                self._next_try = now + self.retry_s
                return False
            self.queue.popleft()
            if late:
                self.written_late += 1
            if w.done is not None:
                w.done(result)
        self.since = None
        return True

    def _cap_verdicts(self) -> None:
        verdicts = [w for w in self.queue if w.label == "verdict"]
        for w in verdicts[: max(len(verdicts) - MAX_QUEUED_VERDICTS, 0)]:
            self.queue.remove(w)
            self.verdicts_dropped += 1

    def health(self) -> dict[str, Any]:
        """What health and ``mpm status`` show of the store."""
        return {
            "state": "degraded" if self.queue else "ok",
            "path": str(self.store.path),
            "queued": len(self.queue),
            "queued_proposals": sum(w.label == "proposal" for w in self.queue),
            "error": self.error if self.queue else "",
            "degraded_since": self.since,
            "failed_writes": self.failures,
            "written_late": self.written_late,
            "verdicts_dropped": self.verdicts_dropped,
        }
