"""Writing a batched row put into a plant's ring, cell by cell as per-signal puts would.

:func:`offer_rows` applies :class:`~monitor.runtime.streams.PlantStreams`' hygiene to
a whole block at once (vectorised): a block whose first row's time is not its seq's
slot is ``out_of_order`` and one starting beyond ``max_ahead`` is ``future`` (counted
once, as one payload); then every sent (non-NaN) cell is accepted into an open cell,
or counted ``late`` (its row sealed and not held), ``duplicate`` (held with the same
value) or ``conflict`` (held with another value: the first stays, as for one value).
Rows of a block too long for the ring count as ``late`` except the newest ring-full.
The caller holds the plant's lock.
"""

from __future__ import annotations

import numpy as np

from monitor.runtime.streams import PlantStreams
from monitor.wire.rows import RowBlock, decode_rows, plausible_bounds
from monitor.wire.schema import PayloadError

__all__ = ["offer_row_put", "offer_rows"]


def offer_row_put(streams: PlantStreams, payload: bytes, *, count_old: bool = True) -> int:
    """Decode a row put against the plant's columns and offer it; values accepted.

    A refused put counts once under its reason; ``count_old=False`` (the replay after
    a backfill) skips the rows the backfill already sealed, uncounted.
    """
    try:
        block = decode_rows(payload, plausible_bounds(streams.signals))
    except PayloadError as err:
        streams.drop(err.reason)
        return 0
    if not count_old and block.first_seq <= streams.sealed:
        skip = streams.sealed + 1 - block.first_seq
        if skip >= block.values.shape[0]:
            return 0
        block = RowBlock(block.first_seq + skip, block.t_h + skip * streams.T, block.values[skip:])
    return offer_rows(streams, block)


def offer_rows(streams: PlantStreams, block: RowBlock) -> int:
    """Offer ``block`` (columns already checked against the plant's); values accepted."""
    s = streams
    values = block.values
    n = values.shape[0]
    first = block.first_seq
    if abs(block.t_h - first * s.T) > 0.5 * s.T:
        s.drop("out_of_order")
        return 0
    if first > s.head + s.max_ahead:
        s.drop("future")
        return 0
    last = first + n - 1
    sent = ~np.isnan(values)
    keep = max(0, n - s.capacity)  # rows the ring could not hold after this write
    if keep:
        s.drops["late"] += int(sent[:keep].sum())
        values, sent, first = values[keep:], sent[keep:], first + keep
    if last > s.head:
        s._advance_head(last)
    seqs = np.arange(first, last + 1, dtype=np.int64)
    slots = seqs % s.capacity
    held_values = s.values[slots]
    in_ring = (s.slot_seq[slots] == seqs)[:, None]
    held = in_ring & ~np.isnan(held_values)
    open_row = (seqs > s.sealed)[:, None]
    writable = in_ring & open_row  # a slot holding another seq is not this row's
    take = sent & ~held & writable
    again = sent & held
    late = sent & ~held & ~writable
    if late.any():
        s.drops["late"] += int(late.sum())
    if again.any():
        same = again & (held_values == values)
        if same.any():
            s.drops["duplicate"] += int(same.sum())
        for k, j in np.argwhere(again & ~same):
            s._again(int(seqs[k]), s.signals[j], float(held_values[k, j]), float(values[k, j]))
    accepted = int(take.sum())
    if accepted:
        s.values[slots] = np.where(take, values, held_values)
        s.accepted += accepted
    return accepted
