"""The health the daemon publishes per plant, and the faults it caught outside any plant.

Health goes out once a second on ``<prefix>/<plant>/monitor/health`` and answers the
queryable on the same key (``mpm status``); both run on the main loop.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from monitor.runtime.admission import Unadmitted
from monitor.runtime.plant import LivePlant
from monitor.runtime.registry import PlantRegistry
from monitor.store.outbox import Outbox
from monitor.wire.transport import keys

__all__ = ["Faults", "Health"]

HEALTH_PERIOD_S = 1.0


@dataclass
class Faults:
    """Errors caught outside any one plant's processing: the main loop's and ingest's."""

    loop: int = 0
    ingest: int = 0


class Health:
    """Publishes and answers the served plants' health.

    Parameters
    ----------
    session : the daemon's Zenoh session.
    prefix : first chunk of every key.
    registry : the served plants.
    faults : the daemon's fault counters, reported with every plant's health.
    monitor : which monitor this is (id, host, pid, state dir), so ``mpm status`` can
        tell apart several monitors serving plants of one name.
    running : how many analyses of a plant are handed over and not finished yet (a
        watcher knows the monitor has said all it will about the data it has).
    outbox : the store's writes: its state (``ok`` or ``degraded``) is reported too.
    unadmitted : samples dropped under plant ids not taken up, by reason.
    pool : the analysis workers' counters (workers lost, analyses retried and failed).
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        registry: PlantRegistry,
        faults: Faults,
        monitor: dict[str, Any] | None = None,
        running: Callable[[str], int] | None = None,
        *,
        outbox: Outbox | None = None,
        unadmitted: Unadmitted | None = None,
        pool: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.session = session
        self.monitor = dict(monitor or {})
        self.running = running
        self.prefix = prefix
        self.registry = registry
        self.faults = faults
        self.outbox = outbox
        self.unadmitted = unadmitted
        self.pool = pool
        self._last = 0.0

    def of(self, plant: LivePlant) -> dict[str, Any]:
        """The plant's health, with the errors the daemon caught outside any plant."""
        out = {
            **plant.health(),
            "monitor_faults": {"loop": self.faults.loop, "ingest": self.faults.ingest},
            "monitor": self.monitor,
            "analyses_running": self.running(plant.id) if self.running else None,
        }
        if self.outbox is not None:
            out["store"] = self.outbox.health()
        if self.unadmitted is not None:
            out["unadmitted"] = dict(self.unadmitted.counts)
        if self.pool is not None:
            out["analysis_workers"] = self.pool()
        return out

    def due(self, now: float) -> bool:
        """Whether a second has passed since the last publication (``now`` monotonic, s)."""
        if now - self._last > HEALTH_PERIOD_S:
            self._last = now
            return True
        return False

    def publish(self, plant: LivePlant) -> None:
        """Put the plant's health on its health key."""
        self.session.put(keys(self.prefix, plant.id).health, json.dumps(self.of(plant)).encode())

    def answer(self, query: zenoh.Query) -> None:
        """Reply to a health query with every served plant its key expression matches."""
        with query:  # finalised here, after the replies
            for plant in self.registry.served():
                k = keys(self.prefix, plant.id).health
                if zenoh.KeyExpr(k).intersects(query.key_expr):
                    query.reply(k, json.dumps(self.of(plant)).encode())
