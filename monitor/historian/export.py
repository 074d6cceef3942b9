"""A historian export read as checked arrays: timestamps, one column per tag, quality.

The file (CSV, or Parquet with the ``parquet`` extra) has a ``timestamp`` column (ISO
8601, naive taken as UTC, or epoch seconds), one numeric column per tag, and for any
tag an optional ``<tag>.quality`` column: ``good``/``uncertain``/``bad`` (any word
starting so, as OPC UA status names do) or an OPC UA status code number. Empty
cells are missing values. A bad or uncertain value is counted and dropped, never
used. A row that repeats an earlier timestamp with the same values (an export's
duplicated block) is counted and dropped; any other step back in time is an error.
Every error is one line naming the file, the row (the header is row 1) and column.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from monitor.errors import ConfigError

__all__ = ["QUALITY_SUFFIX", "TIME_COLUMN", "Export", "read_export"]

TIME_COLUMN = "timestamp"
QUALITY_SUFFIX = ".quality"
FloatArray = NDArray[np.float64]

_GOOD, _UNCERTAIN, _BAD = 0, 1, 2


@dataclass(frozen=True)
class Export:
    """The usable samples of an export, in file order after duplicates are dropped.

    ``values[n, k]`` is tag ``tags[k]`` at ``t_s[n]`` (UTC epoch seconds), NaN where
    the cell was empty or its quality not good; ``counts`` says how many of each.
    """

    path: str
    tags: tuple[str, ...]
    t_s: FloatArray
    values: FloatArray
    counts: dict[str, int] = field(default_factory=dict)


class _Fail:
    def __init__(self, path: str) -> None:
        self.path = path

    def __call__(self, row: int, column: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.path}: row {row}, column {column}: {problem}")


def _timestamp(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        pass
    stamp = datetime.fromisoformat(text.strip())
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=UTC)
    return stamp.timestamp()


def _quality(text: str) -> int:
    word = text.strip().lower()
    if word == "":
        return _GOOD
    for prefix, level in (("good", _GOOD), ("uncertain", _UNCERTAIN), ("bad", _BAD)):
        if word.startswith(prefix):
            return level
    code = int(word, 0)  # an OPC UA StatusCode: the top two bits give the severity
    return {0: _GOOD, 1: _UNCERTAIN}.get((code >> 30) & 3, _BAD)


def _read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    if path.suffix.lower() == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError as err:
            raise ConfigError(
                f"{path}: reading Parquet needs pyarrow (pip install 'mpm-monitor[parquet]')"
            ) from err
        table = pq.read_table(path)
        header = list(table.column_names)
        columns = [["" if v is None else str(v) for v in c.to_pylist()] for c in table.columns]
        return header, [list(r) for r in zip(*columns, strict=True)]
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.reader(handle))
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    except (UnicodeDecodeError, csv.Error) as err:
        raise ConfigError(f"{path}: not a UTF-8 CSV file: {err}") from err
    if not rows:
        raise ConfigError(f"{path}: empty file, expected a header row")
    return rows[0], rows[1:]


def _columns(
    header: list[str], tags: Sequence[str], optional: Sequence[str], fail: _Fail
) -> dict[str, int]:
    where = {name.strip(): k for k, name in enumerate(header)}
    if len(where) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise fail(1, dup, "column appears twice")
    if TIME_COLUMN not in where:
        raise fail(1, TIME_COLUMN, f"missing; the export needs a {TIME_COLUMN!r} column")
    for tag in tags:
        if tag not in where:
            raise fail(1, tag, f"missing; the model needs columns {', '.join(tags)}")
    known = {TIME_COLUMN, *tags, *optional}
    known |= {t + QUALITY_SUFFIX for t in (*tags, *optional)}
    for name in where:
        if name not in known:
            raise fail(1, name, "not a tag of the model (or its set-point or quality)")
    return where


def read_export(path: Path | str, tags: Sequence[str], optional: Sequence[str] = ()) -> Export:
    """Read the export at ``path``; ``tags`` must be columns, ``optional`` may be.

    Raises
    ------
    ConfigError
        One line naming the file, row and column: a missing or unknown column, a cell
        that is not a number or timestamp, a timestamp going backwards.
    """
    p = Path(path)
    fail = _Fail(str(p))
    if not p.is_file():
        raise ConfigError(f"{p}: no such file")
    header, rows = _read_rows(p)
    where = _columns(header, tags, optional, fail)
    names = tuple(t for t in (*tags, *optional) if t in where)
    width = len(header)
    for n, row in enumerate(rows):
        if len(row) != width:
            raise fail(
                n + 2, header[min(len(row), width - 1)], f"{len(row)} cells, header has {width}"
            )
    if not rows:
        raise fail(2, TIME_COLUMN, "no data rows")
    cells = np.array(rows, dtype=object).reshape(len(rows), width)

    t = np.empty(len(rows))
    for n, text in enumerate(cells[:, where[TIME_COLUMN]]):
        try:
            t[n] = _timestamp(text)
        except ValueError:
            raise fail(n + 2, TIME_COLUMN, f"{text!r} is not a timestamp") from None
        if not math.isfinite(t[n]):
            raise fail(n + 2, TIME_COLUMN, f"{text!r} is not a timestamp")

    values = np.empty((len(rows), len(names)))
    quality = np.zeros((len(rows), len(names)), dtype=np.int8)
    for k, name in enumerate(names):
        column = cells[:, where[name]]
        text = np.where(column == "", "nan", column).astype(str)
        try:
            values[:, k] = text.astype(np.float64)
        except ValueError:
            n = next(i for i, s in enumerate(text) if not _is_number(s))
            raise fail(n + 2, name, f"{column[n]!r} is not a number") from None
        bad_inf = np.isinf(values[:, k])
        if bad_inf.any():
            n = int(np.argmax(bad_inf))
            raise fail(n + 2, name, f"{column[n]!r} is not a finite number")
        qname = name + QUALITY_SUFFIX
        if qname in where:
            for n, q in enumerate(cells[:, where[qname]]):
                try:
                    quality[n, k] = _quality(q)
                except ValueError:
                    raise fail(
                        n + 2, qname, f"{q!r} is not good/uncertain/bad or a status code"
                    ) from None

    keep = _drop_duplicates(t, values, quality, fail)
    missing = np.isnan(values[keep])
    counts = {
        "rows": len(rows),
        "duplicates": int(len(rows) - keep.sum()),
        "missing": int(missing.sum()),
        "bad": int(((quality[keep] == _BAD) & ~missing).sum()),
        "uncertain": int(((quality[keep] == _UNCERTAIN) & ~missing).sum()),
    }
    clean = np.where(quality[keep] == _GOOD, values[keep], np.nan)
    return Export(str(p), names, t[keep], clean, counts)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _drop_duplicates(
    t: FloatArray, values: FloatArray, quality: NDArray[np.int8], fail: _Fail
) -> NDArray[np.bool_]:
    """Rows to keep: all but exact repeats of an earlier timestamp; other steps back fail."""
    keep = np.ones(len(t), dtype=bool)
    later_max = np.maximum.accumulate(t)
    suspects = np.flatnonzero(t[1:] <= later_max[:-1]) + 1
    if suspects.size == 0:
        return keep
    _, first = np.unique(t, return_index=True)
    first_of = dict(zip(np.unique(t).tolist(), first.tolist(), strict=True))
    for n in suspects.tolist():
        j = first_of[t[n]]
        same = j < n and np.array_equal(values[n], values[j], equal_nan=True)
        if not (same and np.array_equal(quality[n], quality[j])):
            raise fail(
                n + 2,
                TIME_COLUMN,
                f"timestamp goes backwards (or repeats with other values) at {t[n]:.3f}",
            )
        keep[n] = False
    return keep
