"""What the daemon does on Zenoh's and its ingest thread: route samples to plants.

The ingest thread (:meth:`Ingest._drain`) takes the samples from the subscriber's
FIFO; it and the Zenoh callback threads only decode samples and write them into a
plant's ring (under the plant's lock), or hand a model message, controller event,
liveliness change or health query to the main loop's queue. Nothing here calls Zenoh
(health queries are answered by the main loop).
"""

from __future__ import annotations

import json
import queue
import threading
from typing import TYPE_CHECKING, Any

import zenoh

from monitor.config import MonitorSettings
from monitor.runtime.membership import Membership
from monitor.runtime.plant import LivePlant
from monitor.wire.payload import PayloadError, decode_event, decode_model
from monitor.wire.transport import keys

__all__ = ["Ingest"]

MAX_PLANTS = 10_000
IGNORED = ("monitor", "alive", "history")
MAX_ROUTES = 100_000


class Ingest:
    """The :class:`~monitor.runtime.daemon.Daemon`'s sample routing and callbacks (a mixin)."""

    if TYPE_CHECKING:
        prefix: str
        membership: Membership | None
        unserved: set[str]
        settings: MonitorSettings
        plants: dict[str, LivePlant]
        plants_lock: threading.Lock
        events: queue.Queue[tuple[Any, ...]]
        unknown_plant_drops: int
        timestamp_every: int
        faults: int
        ingest_faults: int
        _routes: dict[str, tuple[LivePlant, str, str]]
        _n: int
        _draining: bool
        _samples_sub: Any

    def _drain(self) -> None:
        """The ingest thread: take samples from the subscriber's FIFO, write them.

        Measured faster than a Python callback per put (``mpm bench``; the README has
        the figures). It blocks in ``recv`` (the GIL released) and ends when the session
        closes the channel; after :meth:`Daemon.close` it only discards. An error in one
        sample's handling is counted (``ingest_faults``); the thread goes on.
        """
        sub, on = self._samples_sub, self._on_sample
        while True:
            try:
                sample = sub.recv()
            except zenoh.ZError:  # the session closed the channel
                return
            if not self._draining:
                continue
            try:
                on(sample)
            except Exception:
                self.ingest_faults += 1

    def _serves(self, plant_id: str) -> bool:
        return self.membership is None or self.membership.owns(plant_id)

    def _plant(self, plant_id: str) -> LivePlant | None:
        p = self.plants.get(plant_id)
        if p is None:
            if not self._serves(plant_id):
                self.unserved.add(plant_id)
                return None
            with self.plants_lock:
                p = self.plants.get(plant_id)
                if p is None:
                    if len(self.plants) >= MAX_PLANTS:
                        return None
                    p = self.plants[plant_id] = LivePlant(plant_id, self.settings)
        return p

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        route = self._routes.get(key)
        if route is None:
            self._on_other(sample, key)
            return
        plant, signal, name = route
        self._n += 1
        ts = None
        if self._n % self.timestamp_every == 0 and sample.timestamp is not None:
            ts = sample.timestamp.get_time().timestamp()
        plant.ingest(signal, sample.payload.to_bytes(), ts, name)

    def _on_other(self, sample: zenoh.Sample, key: str) -> None:
        """A key not seen yet as a served plant's signal: parse it (and remember signals)."""
        parts = key[len(self.prefix) + 1 :].split("/")
        if len(parts) < 2 or parts[1] in IGNORED:
            return
        plant = self._plant(parts[0])
        if plant is None:
            if self._serves(parts[0]):
                self.unknown_plant_drops += 1
            return
        kind = parts[1:]
        if kind[0] in ("mv", "cv", "sp") and len(kind) == 2:
            if len(self._routes) >= MAX_ROUTES:  # many distinct (hostile) keys: start over
                self._routes.clear()
            self._routes[key] = (plant, f"{kind[0]}/{kind[1]}", kind[1])
            self._on_sample(sample)
        elif kind == ["model"]:
            try:
                plant.add_model(decode_model(sample.payload.to_bytes()))
            except PayloadError as err:
                with plant.lock:
                    plant.early_drops[f"model_{err.reason}"] += 1
                return
            self.events.put(("model", parts[0]))
        elif kind == ["model", "events"]:
            try:
                self.events.put(("controller", parts[0], decode_event(sample.payload.to_bytes())))
            except PayloadError as err:
                with plant.lock:
                    plant.early_drops[f"event_{err.reason}"] += 1
        elif kind != ["model", "approved"]:
            with plant.lock:
                plant.early_drops["unknown_key"] += 1

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parts = str(sample.key_expr)[len(self.prefix) + 1 :].split("/")
        self.events.put(("alive", parts[0], sample.kind == zenoh.SampleKind.PUT))

    def _on_health(self, query: zenoh.Query) -> None:
        self.events.put(("health", "", query))  # answered by the main loop

    def _health(self, plant: LivePlant) -> dict[str, Any]:
        """The plant's health, with the errors the daemon caught outside any plant."""
        return {
            **plant.health(),
            "monitor_faults": {"loop": self.faults, "ingest": self.ingest_faults},
        }

    def _answer_health(self, query: zenoh.Query) -> None:
        with query:  # finalised here, after the replies
            for plant in list(self.plants.values()):
                k = keys(self.prefix, plant.id).health
                if zenoh.KeyExpr(k).intersects(query.key_expr):
                    query.reply(k, json.dumps(self._health(plant)).encode())
