"""What the daemon does on Zenoh's and its ingest thread: route samples to plants.

The ingest thread (:meth:`Ingest.drain`) takes the samples from the subscriber's
FIFO, a batch of what is waiting at a time; it and the Zenoh callback threads only
decode samples and write them into a plant's ring (under the plant's lock, taken once
per run of one plant's samples: :mod:`.batch`), or hand a model message, controller
event, liveliness change or health query to the main loop's queue. Row puts on a
plant's batched row key (:mod:`monitor.wire.rows`) go one by one, each a block of
values. Nothing here calls Zenoh (health queries are answered by the main loop).

Admission: a plant id is taken into the registry when its controller's liveliness
token appears, never on a sample; samples and messages under any other id are counted
by reason in :attr:`Ingest.unadmitted` and dropped (:mod:`.admission`).
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import zenoh

from monitor.runtime.admission import Unadmitted
from monitor.runtime.announcements import trusted_event, trusted_model
from monitor.runtime.batch import BATCH, ROWS, Route, route_for, write_batch
from monitor.runtime.health import Faults
from monitor.runtime.plant import LivePlant
from monitor.runtime.registry import MAX_PLANTS, PlantRegistry
from monitor.wire.payload import PayloadError
from monitor.wire.signing import SignatureRejected, Trust

__all__ = ["Ingest"]

IGNORED = ("monitor", "alive", "history")
MAX_ROUTES = 100_000
FIFO_DEPTH = 1024  # samples; a full FIFO blocks Zenoh (reliable, blocking: no loss)


class Ingest:
    """Routes every put under ``<prefix>/<plants>/**`` to its plant or to the main loop.

    Parameters
    ----------
    prefix : first chunk of every key.
    registry : the served plants (a plant is added on its first key).
    events : the main loop's queue (model messages, controller events, liveliness,
        health queries).
    faults : where an error in one sample's handling is counted (``faults.ingest``).
    trust : the controller keys whose signed model announcements and events are believed
        (an unsigned or forged one is counted as ``model_untrusted`` / ``event_untrusted``
        and reported through ``events``; default: those of this user's key directory).

    Attributes
    ----------
    fifo : samples through a FIFO drained by :meth:`drain` (else a Zenoh callback).
    timestamp_every : the Zenoh timestamp of every n-th sample is read (lag).
    unadmitted : samples dropped because their plant id is not taken up, by reason.
    """

    def __init__(
        self,
        prefix: str,
        registry: PlantRegistry,
        events: queue.Queue[tuple[Any, ...]],
        faults: Faults,
        trust: Trust | None = None,
    ) -> None:
        if trust is None:
            from monitor.operations.keys import trust_for
            from monitor.wire.transport import ZenohSettings

            trust = trust_for(ZenohSettings(prefix=prefix))
        self.trust = trust
        self.prefix = prefix
        self.registry = registry
        self.events = events
        self.faults = faults
        self.fifo = True
        self.timestamp_every = 32
        self.unadmitted = Unadmitted()
        # key -> route of the signals seen: the per-sample path skips parsing the key
        # (cleared when plants are released to another monitor)
        self._routes: dict[str, Route] = {}
        self._row_routes: dict[str, Route] = {}  # the batched row keys, taken one by one
        self._n = 0
        self._draining = True
        self._samples_sub: Any = None
        self._drainer: threading.Thread | None = None

    @property
    def unknown_plant_drops(self) -> int:
        """Samples dropped under plant ids not taken up (every reason)."""
        return self.unadmitted.total

    def start(self, session: zenoh.Session, plants: str) -> list[Any]:
        """Declare the samples subscriber (and its thread), the controllers' liveliness
        subscriber and the health queryable for ``plants``; what to undeclare at close."""
        p = self.prefix
        if self.fifo:
            self._samples_sub = session.declare_subscriber(
                f"{p}/{plants}/**", zenoh.handlers.FifoChannel(FIFO_DEPTH)
            )
            self._drainer = threading.Thread(target=self.drain, name="mpm-ingest", daemon=True)
            self._drainer.start()
            first: list[Any] = []
        else:
            first = [session.declare_subscriber(f"{p}/{plants}/**", self.on_sample)]
        return [
            *first,
            session.liveliness().declare_subscriber(
                f"{p}/{plants}/alive/controller", self.on_alive, history=True
            ),
            session.declare_queryable(f"{p}/{plants}/monitor/health", self.on_health),
        ]

    def stop(self) -> None:
        """From now on discard samples; the FIFO subscriber goes with the session
        (undeclaring it while the thread waits in ``recv`` is refused)."""
        self._draining = False

    def join(self, deadline: float) -> bool:
        """Wait until ``deadline`` (``time.monotonic()``) for the ingest thread (it ends
        when the session closes its channel); whether it did."""
        if self._drainer is None:
            return True
        self._drainer.join(max(deadline - time.monotonic(), 0.0))
        return not self._drainer.is_alive()

    def forget_routes(self) -> None:
        """Forget the routed keys (after plants were released to another monitor)."""
        self._routes.clear()
        self._row_routes.clear()

    def drain(self) -> None:
        """The ingest thread: take the samples waiting in the subscriber's FIFO, write them.

        It blocks in ``recv`` (the GIL released) for the first sample, takes what else
        is waiting (up to :data:`~monitor.runtime.batch.BATCH`) and hands the batch to
        :meth:`on_batch`; it ends when the session closes the channel, and after
        :meth:`stop` it only discards. An error in a batch's handling is counted
        (``faults.ingest``); the thread goes on.
        """
        sub = self._samples_sub
        recv, try_recv = sub.recv, sub.try_recv
        batched = type(self).on_sample is Ingest.on_sample  # else: a subclass's hook
        while True:
            try:
                batch = [recv()]
                while len(batch) < BATCH:
                    more = try_recv()
                    if more is None:
                        break
                    batch.append(more)
            except zenoh.ZError:  # the session closed the channel
                return
            if not self._draining:
                continue
            try:
                if batched:
                    self.on_batch(batch)
                else:
                    for sample in batch:
                        self.on_sample(sample)
            except Exception:
                self.faults.ingest += 1

    def on_batch(self, batch: list[zenoh.Sample]) -> None:
        """Route a batch: signal samples of known keys go to :func:`write_batch` together,
        row puts and every other key one by one, in arrival order within each group."""
        keys = [str(sample.key_expr) for sample in batch]
        found = list(map(self._routes.get, keys))
        if None not in found:  # the common case: every sample a known signal's
            write_batch(found, [sample.payload.to_bytes() for sample in batch])  # type: ignore[arg-type]
            self._stamp(batch, keys, found)
            return
        routes: list[Route] = []
        payloads: list[bytes] = []
        for sample, key, route in zip(batch, keys, found, strict=True):
            if route is None:
                if payloads:
                    write_batch(routes, payloads)
                    routes, payloads = [], []
                self._one(sample, key, route)
            else:
                routes.append(route)
                payloads.append(sample.payload.to_bytes())
        if payloads:
            write_batch(routes, payloads)
        self._stamp(batch, keys, found)

    def _stamp(self, batch: list[zenoh.Sample], keys: list[str], found: list[Route | None]) -> None:
        """Every :attr:`timestamp_every`-th sample's Zenoh timestamp to its plant (row
        puts are stamped each, in :meth:`_one`)."""
        every = self.timestamp_every
        n0, self._n = self._n, self._n + len(batch)
        for i in range(every - 1 - n0 % every, len(batch), every):
            route = found[i] or self._routes.get(keys[i])
            stamp = batch[i].timestamp
            if route is not None and stamp is not None:
                route.plant.stamp(stamp.get_time().timestamp())

    def on_sample(self, sample: zenoh.Sample) -> None:
        """One sample (the Zenoh callback when :attr:`fifo` is off)."""
        key = str(sample.key_expr)
        route = self._routes.get(key)
        self._n += 1
        if route is not None and self._n % self.timestamp_every == 0:
            stamp = sample.timestamp
            if stamp is not None:
                route.plant.stamp(stamp.get_time().timestamp())
        self._one(sample, key, route)

    def _one(self, sample: zenoh.Sample, key: str, route: Route | None) -> None:
        if route is None:
            route = self._row_routes.get(key)
        if route is None:
            self._on_other(sample, key)
            return
        if route.signal == ROWS and sample.timestamp is not None:  # few puts: each stamped
            route.plant.stamp(sample.timestamp.get_time().timestamp())
        route.plant.ingest(route.signal, sample.payload.to_bytes(), None, route.name)

    def _on_other(self, sample: zenoh.Sample, key: str) -> None:
        """A key not seen yet as a served plant's signal: parse it (and remember signals)."""
        parts = key[len(self.prefix) + 1 :].split("/")
        if len(parts) < 2 or parts[1] in IGNORED:
            return
        plant = self.registry.plants.get(parts[0])
        if plant is None:  # not taken up: counted, no memory spent on it
            if not self.registry.serves(parts[0]):
                reason = "not_served"
            elif len(self.registry.plants) >= MAX_PLANTS:
                reason = "registry_full"
            else:
                reason = "no_controller"
            self.unadmitted.drop(parts[0], reason)
            return
        kind = parts[1:]
        if (kind[0] in ("mv", "cv", "sp") and len(kind) == 2) or kind == [ROWS]:
            table = self._row_routes if kind == [ROWS] else self._routes
            if len(table) >= MAX_ROUTES:  # many distinct (hostile) keys: start over
                table.clear()
            route = table[key] = route_for(plant, kind[0], kind[-1])
            self._one(sample, key, route)
        elif kind == ["model"]:
            try:
                plant.add_model(trusted_model(sample.payload.to_bytes(), self.trust, parts[0]))
            except SignatureRejected as err:
                self._untrusted(plant, "model", err)
                return
            except PayloadError as err:
                with plant.lock:
                    plant.early_drops[f"model_{err.reason}"] += 1
                return
            self.events.put(("model", parts[0]))
        elif kind == ["model", "events"]:
            try:
                event = trusted_event(sample.payload.to_bytes(), self.trust, parts[0])
                self.events.put(("controller", parts[0], event))
            except SignatureRejected as err:
                self._untrusted(plant, "event", err)
            except PayloadError as err:
                with plant.lock:
                    plant.early_drops[f"event_{err.reason}"] += 1
        elif kind != ["model", "approved"]:
            with plant.lock:
                plant.early_drops["unknown_key"] += 1

    def _untrusted(self, plant: LivePlant, what: str, err: SignatureRejected) -> None:
        """A controller message whose signature does not hold: counted, reported."""
        with plant.lock:
            plant.early_drops[f"{what}_untrusted"] += 1
        self.events.put(("untrusted", plant.id, what, str(err)))

    def on_alive(self, sample: zenoh.Sample) -> None:
        """A controller's token appeared (the plant is taken up) or went away."""
        parts = str(sample.key_expr)[len(self.prefix) + 1 :].split("/")
        alive = sample.kind == zenoh.SampleKind.PUT
        if alive:
            self.registry.get(parts[0])  # added unless another monitor serves it, or full
        self.events.put(("alive", parts[0], alive))

    def on_health(self, query: zenoh.Query) -> None:
        self.events.put(("health", "", query))  # answered by the main loop
