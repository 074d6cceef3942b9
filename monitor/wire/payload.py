"""Versioned payloads of the live service, encoded as JSON and validated on decode.

Every message carries ``schema`` (:data:`SCHEMA_VERSION`). Decoding is strict (typed
``msgspec`` structs, unknown fields rejected) and a bad payload raises
:class:`PayloadError` with a ``reason`` from :data:`REASONS`, so a consumer can count
what it drops by reason. Stream-state checks (duplicate, late, out of order, unknown
key) are the consumer's: a single payload cannot tell. The types live in
:mod:`monitor.wire.schema` and the checks in :mod:`monitor.wire.checks`; this
module re-exports both, so consumers import from here only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any, TypeVar

import msgspec

from monitor.wire.checks import (
    check_approved,
    check_event,
    check_finite,
    check_history,
    check_model,
)
from monitor.wire.schema import (
    MAX_HISTORY_BYTES,
    MAX_MESSAGE_BYTES,
    MAX_SAMPLE_BYTES,
    MAX_SEQ,
    MAX_T_H,
    PLAUSIBLE_RANGES,
    REASONS,
    SCHEMA_VERSION,
    SIGNALS,
    ApprovedModel,
    ControllerEvent,
    ElementParams,
    HistoryReply,
    ModelMessage,
    OperatingPointMessage,
    PayloadError,
    Sample,
)

__all__ = [
    "MAX_HISTORY_BYTES",
    "MAX_MESSAGE_BYTES",
    "MAX_SAMPLE_BYTES",
    "MAX_SEQ",
    "MAX_T_H",
    "PLAUSIBLE_RANGES",
    "REASONS",
    "SCHEMA_VERSION",
    "SIGNALS",
    "ApprovedModel",
    "ControllerEvent",
    "ElementParams",
    "HistoryReply",
    "ModelMessage",
    "OperatingPointMessage",
    "PayloadError",
    "Sample",
    "decode_approved",
    "decode_event",
    "decode_history",
    "decode_model",
    "decode_sample",
    "encode_approved",
    "encode_event",
    "encode_history",
    "encode_model",
    "encode_sample",
]

# -- encoding ------------------------------------------------------------------------------

_ENCODER = msgspec.json.Encoder()
_SAMPLE_DECODER = msgspec.json.Decoder(Sample)
_MODEL_DECODER = msgspec.json.Decoder(ModelMessage)
_APPROVED_DECODER = msgspec.json.Decoder(ApprovedModel)
_EVENT_DECODER = msgspec.json.Decoder(ControllerEvent)
_HISTORY_DECODER = msgspec.json.Decoder(HistoryReply)
_isfinite = math.isfinite
_M = TypeVar("_M")


def encode_sample(seq: int, t_h: float, value: float) -> bytes:
    """JSON bytes of one sample; refuses what a consumer would refuse."""
    check_finite("value", float(value))
    check_finite("t_h", float(t_h))
    return _ENCODER.encode(Sample(SCHEMA_VERSION, int(seq), float(t_h), float(value)))


def _checked(check: Callable[[_M], None], msg: _M) -> bytes:
    check(msg)
    return _ENCODER.encode(msg)


def encode_model(msg: ModelMessage) -> bytes:
    """JSON bytes of a model message (checked like :func:`decode_model` checks it)."""
    return _checked(check_model, msg)


def encode_approved(msg: ApprovedModel) -> bytes:
    """JSON bytes of an approved model (structure checked; semantics are the controller's)."""
    return _checked(check_approved, msg)


def encode_event(msg: ControllerEvent) -> bytes:
    """JSON bytes of a controller event."""
    return _checked(check_event, msg)


def encode_history(msg: HistoryReply) -> bytes:
    """JSON bytes of a history reply."""
    return _checked(check_history, msg)


# -- decoding ------------------------------------------------------------------------------


def _non_finite_constant(name: str) -> float:
    raise _NonFinite(name)


class _NonFinite(Exception):
    pass


def _failure_reason(payload: bytes, error: Exception) -> PayloadError:
    """Classify a payload the strict decoder refused: bad schema, non-finite or malformed.

    Only runs on the error path, so the strict decoder stays the fast path. Plain JSON
    has no NaN or infinity; stdlib ``json`` reads the ``NaN``/``Infinity`` extensions
    and overflowing literals such as ``1e999``, which deserve ``non_finite``.
    """
    try:
        data = json.loads(payload, parse_constant=_non_finite_constant)
    except _NonFinite as exc:
        return PayloadError("non_finite", f"non-finite number {exc}")
    except (ValueError, UnicodeDecodeError, RecursionError):  # deep nesting is hostile
        return PayloadError("malformed", str(error))
    if isinstance(data, dict):
        schema = data.get("schema")
        if isinstance(schema, int) and not isinstance(schema, bool) and schema != SCHEMA_VERSION:
            return PayloadError("schema", f"schema version {schema!r}, expected {SCHEMA_VERSION}")
        if _has_inf(data):
            return PayloadError("non_finite", "a number overflows to infinity")
    return PayloadError("malformed", str(error))


def _has_inf(data: Any) -> bool:
    """Whether a parsed JSON value holds an infinite float (iterative: any depth)."""
    stack = [data]
    while stack:
        item = stack.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return True
        if isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return False


_T = TypeVar("_T")


def _decode(decoder: msgspec.json.Decoder[_T], payload: bytes, limit: int) -> _T:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise PayloadError("malformed", f"payload is {type(payload).__name__}, not bytes")
    if len(payload) > limit:
        raise PayloadError("oversized", f"{len(payload)} bytes > {limit}")
    try:
        msg = decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise _failure_reason(bytes(payload), err) from None
    if getattr(msg, "schema", None) != SCHEMA_VERSION:
        raise PayloadError(
            "schema", f"schema version {getattr(msg, 'schema', None)!r}, expected {SCHEMA_VERSION}"
        )
    return msg


def _checked_decode(
    decoder: msgspec.json.Decoder[_T], payload: bytes, limit: int, check: Callable[[_T], None]
) -> _T:
    msg = _decode(decoder, payload, limit)
    check(msg)
    return msg


def decode_sample(payload: bytes, signal: str | None = None) -> Sample:
    """Decode and validate one sample.

    Parameters
    ----------
    payload : the bytes of one put.
    signal : the signal name (``"CFF"``, ``"LOAD"``, ...); when it is in
        :data:`PLAUSIBLE_RANGES` the value is range-checked too.

    Raises
    ------
    PayloadError
        ``oversized`` (checked before parsing), ``malformed``, ``schema``,
        ``non_finite`` or ``out_of_range``.
    """
    # The common case in one pass (the per-put hot path); anything it does not accept
    # goes through the checks below, which name the reason.
    if type(payload) is bytes and len(payload) <= MAX_SAMPLE_BYTES:
        try:
            s = _SAMPLE_DECODER.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            s = None
        if (
            s is not None
            and s.schema == SCHEMA_VERSION
            and 0 <= s.seq <= MAX_SEQ
            and 0.0 <= s.t_h <= MAX_T_H
            and _isfinite(s.value)
        ):
            rng = PLAUSIBLE_RANGES.get(signal) if signal is not None else None
            if rng is None or rng[0] <= s.value <= rng[1]:
                return s
    sample = _decode(_SAMPLE_DECODER, payload, MAX_SAMPLE_BYTES)
    check_finite("value", sample.value)
    check_finite("t_h", sample.t_h)
    if not 0 <= sample.seq <= MAX_SEQ:
        raise PayloadError("out_of_range", f"seq {sample.seq} outside [0, {MAX_SEQ}]")
    if not 0.0 <= sample.t_h <= MAX_T_H:
        raise PayloadError("out_of_range", f"t_h {sample.t_h} outside [0, {MAX_T_H}]")
    if signal is not None and signal in PLAUSIBLE_RANGES:
        lo, hi = PLAUSIBLE_RANGES[signal]
        if not lo <= sample.value <= hi:
            raise PayloadError(
                "out_of_range", f"{signal} value {sample.value} outside [{lo}, {hi}]"
            )
    return sample


def decode_model(payload: bytes) -> ModelMessage:
    """Decode and validate a model message (all elements, finite, stable, delays >= 0)."""
    return _checked_decode(_MODEL_DECODER, payload, MAX_MESSAGE_BYTES, check_model)


def decode_approved(payload: bytes) -> ApprovedModel:
    """Decode and validate the structure of an approved model (nine finite elements).

    Whether the controller can use it (gain signs, poles, delays, base version) is
    decided by the controller against the model in force.
    """
    return _checked_decode(_APPROVED_DECODER, payload, MAX_MESSAGE_BYTES, check_approved)


def decode_event(payload: bytes) -> ControllerEvent:
    """Decode and validate a controller event."""
    return _checked_decode(_EVENT_DECODER, payload, MAX_MESSAGE_BYTES, check_event)


def decode_history(payload: bytes) -> HistoryReply:
    """Decode and validate a history reply (array lengths match the range)."""
    return _checked_decode(_HISTORY_DECODER, payload, MAX_HISTORY_BYTES, check_history)
