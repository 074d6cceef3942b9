"""The batched row payload: whole rows of one plant in one put on ``<prefix>/<plant>/rows``.

A per-signal put carries one value; a row put carries every signal of one or more
consecutive samples, so a publisher that backfills, replays or serves many plants
pays Zenoh's and Python's cost per put once for hundreds of values. Layout (little
endian, :data:`HEADER` then the values):

====== ======= ==================================================================
offset type    field
====== ======= ==================================================================
0      4 bytes ``b"MPMR"`` (magic)
4      uint16  schema (:data:`~monitor.wire.schema.SCHEMA_VERSION`)
6      uint16  columns ``c`` per row (1 .. :data:`MAX_COLUMNS`)
8      int64   ``first_seq``: the seq of the first row; row ``k`` is ``first_seq + k``
16     float64 ``t_h`` of the first row, h (``first_seq * T``)
24     float64 ``n x c`` values, row-major; columns in the plant's order: its MVs,
               its CVs, then the CVs' set-points, as its model message names them
====== ======= ==================================================================

A NaN value means "not sent" (the cell stays open for a per-signal put); an infinite
one refuses the whole put. The put is validated as one payload, like a per-signal
sample: a refused put counts once, under the same reasons (:data:`REASONS`).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from monitor.wire.schema import (
    MAX_SEQ,
    MAX_T_H,
    PLAUSIBLE_RANGES,
    SCHEMA_VERSION,
    PayloadError,
)

__all__ = ["HEADER", "MAGIC", "MAX_COLUMNS", "MAX_ROWS_BYTES", "ROW_KEY", "RowBlock"]
__all__ += ["decode_rows", "encode_rows", "plausible_bounds"]

ROW_KEY = "rows"
"""The last chunk of a plant's batched row key, ``<prefix>/<plant>/rows``."""
MAGIC = b"MPMR"
HEADER = struct.Struct("<4sHHqd")
"""Magic, schema, columns, first seq, first row's ``t_h`` (24 bytes)."""
MAX_COLUMNS = 1024
MAX_ROWS_BYTES = 1 << 20
"""Largest accepted row put (about 14,500 rows of the mill's nine signals)."""
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RowBlock:
    """Decoded rows: ``values[k]`` is the row of seq ``first_seq + k`` (NaN: not sent)."""

    first_seq: int
    t_h: float
    values: FloatArray


def encode_rows(
    first_seq: int, t_h: float, values: FloatArray | Sequence[Sequence[float]]
) -> bytes:
    """The bytes of one row put; refuses what :func:`decode_rows` would refuse.

    Parameters
    ----------
    first_seq : seq of the first row.
    t_h : plant time of the first row, h.
    values : ``(n, c)`` rows, columns in the plant's order (NaN: not sent).
    """
    block = np.ascontiguousarray(values, dtype="<f8")
    if block.ndim != 2 or block.shape[0] == 0 or not 1 <= block.shape[1] <= MAX_COLUMNS:
        raise PayloadError(
            "malformed", f"rows must be (n >= 1, 1..{MAX_COLUMNS}), got {block.shape}"
        )
    out = HEADER.pack(MAGIC, SCHEMA_VERSION, block.shape[1], int(first_seq), float(t_h))
    out += block.tobytes()
    _check_header(int(first_seq), float(t_h), block.shape[0])
    if len(out) > MAX_ROWS_BYTES:
        raise PayloadError("oversized", f"{len(out)} bytes > {MAX_ROWS_BYTES}")
    if np.isinf(block).any():
        raise PayloadError("non_finite", "a value is infinite")
    return out


def _check_header(first_seq: int, t_h: float, n: int) -> None:
    if not 0 <= first_seq <= MAX_SEQ - n:
        raise PayloadError("out_of_range", f"seqs {first_seq}+{n} outside [0, {MAX_SEQ}]")
    if not 0.0 <= t_h <= MAX_T_H:  # NaN and infinities fail too
        reason = "out_of_range" if t_h == t_h and abs(t_h) != float("inf") else "non_finite"
        raise PayloadError(reason, f"t_h {t_h} outside [0, {MAX_T_H}]")


def plausible_bounds(signals: Sequence[str]) -> tuple[FloatArray, FloatArray]:
    """Lower and upper bounds per column of ``signals`` (``kind/name``), for
    :func:`decode_rows` (a signal without a plausible range: any finite value)."""
    big = np.finfo(np.float64).max
    ranges = [PLAUSIBLE_RANGES.get(s.partition("/")[2], (-big, big)) for s in signals]
    return np.array([r[0] for r in ranges]), np.array([r[1] for r in ranges])


def decode_rows(payload: bytes, bounds: tuple[FloatArray, FloatArray] | None = None) -> RowBlock:
    """Decode and validate one row put.

    Parameters
    ----------
    payload : the bytes of one put.
    bounds : lower and upper bound per column (:func:`plausible_bounds`); with them
        the columns must number as many and every sent value must lie within.

    Raises
    ------
    PayloadError
        ``oversized`` (checked before reading), ``malformed`` (magic, length, columns),
        ``schema``, ``non_finite`` (an infinite value or ``t_h``) or ``out_of_range``.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise PayloadError("malformed", f"payload is {type(payload).__name__}, not bytes")
    size = len(payload)
    if size > MAX_ROWS_BYTES:
        raise PayloadError("oversized", f"{size} bytes > {MAX_ROWS_BYTES}")
    if size < HEADER.size:
        raise PayloadError("malformed", f"{size} bytes, shorter than the {HEADER.size}-byte header")
    magic, schema, columns, first_seq, t_h = HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise PayloadError("malformed", f"magic {magic!r}, expected {MAGIC!r}")
    if schema != SCHEMA_VERSION:
        raise PayloadError("schema", f"schema version {schema}, expected {SCHEMA_VERSION}")
    body = size - HEADER.size
    if not 1 <= columns <= MAX_COLUMNS or body == 0 or body % (8 * columns):
        raise PayloadError("malformed", f"{body} value bytes do not make rows of {columns} columns")
    n = body // (8 * columns)
    _check_header(first_seq, t_h, n)
    values = np.frombuffer(payload, dtype="<f8", offset=HEADER.size).reshape(n, columns)
    if bounds is not None:
        lo, hi = bounds
        if columns != lo.shape[0]:
            raise PayloadError("malformed", f"{columns} columns, the plant has {lo.shape[0]}")
        # NaN (not sent) passes both tests; an infinity fails one of them
        outside = (values < lo) | (values > hi)
        if outside.any():
            if np.isinf(values).any():
                raise PayloadError("non_finite", "a value is infinite")
            k, j = np.argwhere(outside)[0]
            raise PayloadError(
                "out_of_range", f"row {first_seq + k} column {j}: {values[k, j]} outside bounds"
            )
    elif np.isinf(values).any():
        raise PayloadError("non_finite", "a value is infinite")
    return RowBlock(int(first_seq), float(t_h), values)
