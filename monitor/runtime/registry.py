"""The plants one daemon serves, shared by its ingest thread and its main loop.

A plant is added when its controller's liveliness token appears (the ingest thread;
see :mod:`.admission`) unless the membership assigns it to another monitor; the main
loop releases plants the membership hands over.
"""

from __future__ import annotations

import threading

from monitor.config import MonitorSettings
from monitor.runtime.membership import Membership
from monitor.runtime.plant import LivePlant

__all__ = ["MAX_PLANTS", "PlantRegistry"]

MAX_PLANTS = 10_000
"""Plants one daemon holds at most (a flood of hostile plant ids stops here)."""


class PlantRegistry:
    """The served plants by id (``plants``), who serves which, and the plants left out.

    Parameters
    ----------
    settings : the monitor settings every new plant is built with.
    membership : the monitors sharing plants, or None (this daemon serves them all).
    """

    def __init__(self, settings: MonitorSettings, membership: Membership | None = None) -> None:
        self.settings = settings
        self.membership = membership
        self.plants: dict[str, LivePlant] = {}
        self.lock = threading.Lock()
        self.unserved: set[str] = set()  # plants seen that another monitor serves

    def serves(self, plant_id: str) -> bool:
        """Whether this daemon serves ``plant_id`` (always, without a membership)."""
        return self.membership is None or self.membership.owns(plant_id)

    def get(self, plant_id: str) -> LivePlant | None:
        """The plant, added on first sight; None if another monitor serves it or the
        registry is full."""
        p = self.plants.get(plant_id)
        if p is None:
            if not self.serves(plant_id):
                self.unserved.add(plant_id)
                return None
            with self.lock:
                p = self.plants.get(plant_id)
                if p is None:
                    if len(self.plants) >= MAX_PLANTS:
                        return None
                    p = self.plants[plant_id] = LivePlant(plant_id, self.settings)
        return p

    def release(self, plant_id: str) -> None:
        """Drop ``plant_id`` (handed over to another monitor), remembering it as unserved."""
        self.unserved.add(plant_id)
        with self.lock:
            self.plants.pop(plant_id, None)

    def served(self) -> list[LivePlant]:
        """A snapshot of the plants (the ingest thread may add one meanwhile)."""
        return list(self.plants.values())
