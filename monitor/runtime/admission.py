"""Which plant ids the daemon takes up, and what it keeps of the others: counters only.

Anyone on the bus can put samples under any plant id. Before a plant gets memory (its
ring, its queue of early samples, a discovery), its controller must be live (its
liveliness token ``<prefix>/<plant>/alive/controller``, which the main loop turns into
a plant) and its model announcement must be trusted (:func:`announcement_trusted`)
before the plant is built. Samples under any other id are counted per reason in
:class:`Unadmitted` (a fixed number of counters and a short list of recent ids) and
dropped, so a flood of any number of ids costs the time to count it and no memory,
and nothing is left to do once it stops.
"""

from __future__ import annotations

from collections import Counter, deque
from typing import Any

from monitor.wire.payload import ModelMessage

__all__ = ["REASONS", "Unadmitted", "announcement_trusted"]

REASONS = ("no_controller", "not_served", "registry_full")
RECENT_IDS = 16


def announcement_trusted(plant_id: str, model: ModelMessage, payload: bytes | None) -> bool:
    """Whether a model announcement for ``plant_id`` may set the plant's model.

    The one place this is decided, for every announcement: a put on
    ``<prefix>/<plant>/model``, a reply to the model query, and each model version in
    a history reply (``payload`` is then the whole reply's bytes). An announcement
    for another plant is never trusted. The controller's signature over ``payload``
    is checked here once announcements are signed; until then every announcement of
    the right plant is trusted.
    """
    return model.plant in ("", plant_id)


class Unadmitted:
    """Samples dropped because their plant id is not (or not yet) served, by reason.

    ``no_controller``: no live controller token for that id; ``not_served``: another
    monitor of the group serves it; ``registry_full``: the daemon holds its maximum of
    plants. Written by the ingest thread (counter increments), read by the main loop.
    """

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter({r: 0 for r in REASONS})
        self.recent: deque[str] = deque(maxlen=RECENT_IDS)
        self._reported = 0

    def drop(self, plant_id: str, reason: str) -> None:
        self.counts[reason] += 1
        if not self.recent or self.recent[-1] != plant_id:
            self.recent.append(plant_id[:64])

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def report(self) -> dict[str, Any] | None:
        """An ``unadmitted`` event when samples were dropped since the last one."""
        total = self.total
        if total == self._reported:
            return None
        self._reported = total
        return {
            "event": "unadmitted",
            "dropped": dict(self.counts),
            "dropped_total": total,
            "recent_ids": list(self.recent),
        }
