"""Validation of decoded payloads: what a well-typed message may still get wrong.

Each check raises :class:`~monitor.wire.schema.PayloadError` with a reason from the
fixed vocabulary. :mod:`monitor.wire.payload` runs them on encode and decode.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence

from monitor.wire.schema import (
    MAX_SEQ,
    SCHEMA_VERSION,
    ApprovedModel,
    ControllerEvent,
    ElementParams,
    HistoryReply,
    ModelMessage,
    PayloadError,
)

__all__ = ["check_approved", "check_event", "check_finite", "check_history", "check_model"]


_ELEMENT = re.compile(r"g[1-9][1-9]")


def check_finite(what: str, value: float) -> None:
    """Refuse a NaN or infinite ``value`` (reason ``non_finite``)."""
    if not math.isfinite(value):
        raise PayloadError("non_finite", f"{what} is {value!r}")


def _check_schema(schema: int) -> None:
    if schema != SCHEMA_VERSION:
        raise PayloadError("schema", f"schema version {schema!r}, expected {SCHEMA_VERSION}")


def _check_elements(elements: Mapping[str, ElementParams], names: Sequence[str]) -> None:
    missing = [n for n in names if n not in elements]
    extra = [n for n in elements if n not in names]
    if missing or extra:
        raise PayloadError(
            "malformed", f"elements: missing {missing or 'none'}, unknown {extra or 'none'}"
        )
    for name, e in elements.items():
        for p in ("k", "a", "th"):
            check_finite(f"{name}.{p}", getattr(e, p))


def _element_names(cvs: Sequence[str], mvs: Sequence[str]) -> list[str]:
    return [f"g{i + 1}{j + 1}" for i in range(len(cvs)) for j in range(len(mvs))]


def _check_seq(what: str, value: int) -> None:
    if not 0 <= value <= MAX_SEQ:
        raise PayloadError("out_of_range", f"{what} {value} outside [0, {MAX_SEQ}]")


def check_model(msg: ModelMessage) -> None:
    _check_schema(msg.schema)
    if not msg.plant:
        raise PayloadError("malformed", "plant is empty")
    if (
        not msg.cvs
        or not msg.mvs
        or len(set(msg.cvs) | set(msg.mvs)) != len(msg.cvs) + len(msg.mvs)
    ):
        raise PayloadError("malformed", "cvs and mvs must be non-empty and distinct")
    if msg.version < 1:
        raise PayloadError("out_of_range", f"version {msg.version} < 1")
    _check_seq("active_from_seq", msg.active_from_seq)
    check_finite("sample_time_h", msg.sample_time_h)
    if msg.sample_time_h <= 0:
        raise PayloadError("out_of_range", f"sample_time_h {msg.sample_time_h} <= 0")
    _check_elements(msg.elements, _element_names(msg.cvs, msg.mvs))
    for name, e in msg.elements.items():
        if e.a < 0 or e.th < 0:
            raise PayloadError("out_of_range", f"{name}: a and th must be >= 0, got {e}")
    op = msg.operating_point
    for group, names in (("u0", msg.mvs), ("y0", msg.cvs)):
        values = getattr(op, group)
        if set(values) != set(names):
            raise PayloadError("malformed", f"operating_point.{group} must name {list(names)}")
        for n, v in values.items():
            check_finite(f"operating_point.{group}.{n}", v)
    if set(msg.limits) != set(msg.cvs) | set(msg.mvs):
        raise PayloadError("malformed", "limits must name every CV and MV")
    for n, (lo, hi) in msg.limits.items():
        check_finite(f"limits.{n}[0]", lo)
        check_finite(f"limits.{n}[1]", hi)
        if lo > hi:
            raise PayloadError("out_of_range", f"limits.{n}: {lo} > {hi}")


def check_approved(msg: ApprovedModel) -> None:
    _check_schema(msg.schema)
    if not msg.plant:
        raise PayloadError("malformed", "plant is empty")
    if msg.base_version < 1:
        raise PayloadError("out_of_range", f"base_version {msg.base_version} < 1")
    # An approval carries every element of its model: the rectangle its names span.
    index = [(int(n[1]), int(n[2])) for n in msg.elements if _ELEMENT.fullmatch(n)]
    n_cv, n_mv = (max(i for i, _ in index), max(j for _, j in index)) if index else (3, 3)
    _check_elements(
        msg.elements, [f"g{i}{j}" for i in range(1, n_cv + 1) for j in range(1, n_mv + 1)]
    )


def check_event(msg: ControllerEvent) -> None:
    _check_schema(msg.schema)
    check_finite("t_h", msg.t_h)
    _check_seq("seq", msg.seq)


def check_history(msg: HistoryReply) -> None:
    _check_schema(msg.schema)
    _check_seq("seq_from", msg.seq_from)
    _check_seq("seq_to", msg.seq_to)
    if msg.seq_to < msg.seq_from:
        raise PayloadError("out_of_range", f"seq_to {msg.seq_to} < seq_from {msg.seq_from}")
    n = msg.seq_to - msg.seq_from
    for group in ("mv", "cv", "sp"):
        for name, values in getattr(msg, group).items():
            if len(values) != n:
                raise PayloadError(
                    "malformed", f"{group}.{name} has {len(values)} values, expected {n}"
                )
            if not all(math.isfinite(v) for v in values):
                raise PayloadError("non_finite", f"{group}.{name} holds a non-finite value")
    for model in msg.model_versions:
        check_model(model)
