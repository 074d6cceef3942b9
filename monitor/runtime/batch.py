"""The per-value hot path of ingest: a batch of routed samples decoded and written at once.

The ingest thread takes every sample waiting in the subscriber's FIFO (up to
:data:`BATCH`) and hands the signal samples of known keys here with their routes
(:class:`Route`, built once per key). :func:`write_batch`:

* decodes all payloads with one ``msgspec`` call (``decode_lines``) when the batch
  is shaped so that line ``i`` is payload ``i`` and nothing else (checked on the
  joined bytes in C: one ``{`` and one ``}`` per payload, no other newline), else
  one by one;
* takes each plant's lock once per run of consecutive samples of that plant, not
  once per value;
* writes a sample that is plainly acceptable (right schema, seq inside the open,
  already claimed part of the ring, time on its slot, value in its plausible range,
  cell still empty) with a few comparisons and one memoryview store; every other
  sample takes the full path (:meth:`LivePlant._offer`: the strict decoder names
  the reason, :meth:`PlantStreams.offer` the stream rule), so what is counted and
  dropped is exactly what the one-by-one path counts and drops.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import msgspec

from monitor.runtime.plant import LivePlant
from monitor.wire.rows import ROW_KEY
from monitor.wire.schema import MAX_SAMPLE_BYTES, MAX_T_H, PLAUSIBLE_RANGES, SCHEMA_VERSION, Sample

__all__ = ["BATCH", "ROWS", "Route", "route_for", "write_batch"]

BATCH = 256
"""Samples taken from the FIFO at most per batch."""
ROWS = ROW_KEY
"""The signal of a plant's batched row key (:mod:`monitor.wire.rows`)."""
_NAN = float("nan")
_BIG = 1.7976931348623157e308  # the largest float: a bound that only NaN and inf fail
_DECODER = msgspec.json.Decoder(Sample)


class Route(NamedTuple):
    """Where a key's samples go: the plant, ``kind/name``, the name, plausible bounds."""

    plant: LivePlant
    signal: str
    name: str
    lo: float
    hi: float


def route_for(plant: LivePlant, kind: str, name: str) -> Route:
    """The route of ``<plant>/<kind>/<name>`` (``kind`` ``rows``: the row key)."""
    if kind == ROWS:
        return Route(plant, ROWS, "", -_BIG, _BIG)
    lo, hi = PLAUSIBLE_RANGES.get(name, (-_BIG, _BIG))
    return Route(plant, f"{kind}/{name}", name, lo, hi)


def _decoded(payloads: list[bytes]) -> list[Any]:
    """Sample per payload (``None``: not decodable as one), one C call when possible."""
    n = len(payloads)
    joined = b"\n".join(payloads)
    if (
        max(map(len, payloads)) <= MAX_SAMPLE_BYTES
        and joined.count(b"{") == n
        and joined.count(b"}") == n
        and joined.count(b"\n") == n - 1
        and joined.count(b"}\n{") == n - 1
        and joined[:1] == b"{"
        and joined[-1:] == b"}"
    ):
        try:
            out: list[Any] = _DECODER.decode_lines(joined)
            if len(out) == n:
                return out
        except (msgspec.DecodeError, msgspec.ValidationError):
            pass
    return [_one(p) for p in payloads]


def _one(payload: bytes) -> Sample | None:
    if len(payload) > MAX_SAMPLE_BYTES:
        return None
    try:
        return _DECODER.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None


def write_batch(routes: list[Route], payloads: list[bytes]) -> None:
    """Decode ``payloads`` (per-signal samples, in arrival order) and write them (module doc)."""
    samples = _decoded(payloads)
    plant: LivePlant | None = None
    streams: Any = None
    now = time.time()
    accepted = 0
    try:
        for (owner, signal, name, lo, hi), s, payload in zip(
            routes, samples, payloads, strict=True
        ):
            if owner is not plant:
                if plant is not None:
                    _done(plant, streams, accepted)
                plant, accepted = owner, 0
                plant.lock.acquire()
                plant.last_sample_wall = now
                streams = plant.streams if not plant.backfilling else None
                if streams is not None:
                    column, cells, rows, seqs = (
                        streams.column,
                        streams._cells,
                        streams.values,
                        streams._seqs,
                    )
                    cap, width, T, half = (
                        streams.capacity,
                        streams._width,
                        streams.T,
                        0.5 * streams.T,
                    )
                    head, sealed, step = streams.head, streams.sealed, min(streams.max_ahead, 1)
            if streams is None:
                _keep(plant, signal, payload)
                continue
            if s is not None and s.schema == SCHEMA_VERSION:
                seq, t, v = s.seq, s.t_h, s.value
                col = column.get(signal)
                if (
                    col is not None
                    and sealed < seq <= head + step
                    and lo <= v <= hi
                    and 0.0 <= t <= MAX_T_H
                    and -half <= t - seq * T <= half
                ):
                    slot = seq % cap
                    if seq > head:  # the next row: claimed as PlantStreams._advance_head would
                        rows[slot] = _NAN
                        seqs[slot] = seq
                        head = streams.head = seq
                    cell = slot * width + col
                    old = cells[cell]
                    if old != old:  # NaN: the cell is open
                        cells[cell] = v
                        accepted += 1
                        continue
            # the full path reads the accepted count (a resuming stream) and may restart the grid
            streams.accepted += accepted
            accepted = 0
            plant._offer(signal, name, payload, count_old=True)
            head, sealed = streams.head, streams.sealed
    finally:
        if plant is not None:
            _done(plant, streams, accepted)


def _done(plant: LivePlant, streams: Any, accepted: int) -> None:
    if streams is not None:
        streams.accepted += accepted
    plant.lock.release()


def _keep(plant: LivePlant, signal: str, payload: bytes) -> None:
    """A sample for a plant not built or backfilling: kept for its replay (lock held)."""
    if len(plant.pending) == plant.pending.maxlen:
        plant.early_drops["not_ready"] += 1
    plant.pending.append((signal, payload))
