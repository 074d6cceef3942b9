"""Versioned payloads of the live service, encoded as JSON and validated on decode.

Every message carries ``schema`` (:data:`SCHEMA_VERSION`). Decoding is strict (typed
``msgspec`` structs, unknown fields rejected) and a bad payload raises
:class:`PayloadError` with a ``reason`` from :data:`REASONS`, so a consumer can count
what it drops by reason. Stream-state checks (duplicate, late, out of order, unknown
key) are the consumer's: a single payload cannot tell.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal, TypeVar

import msgspec
import numpy as np

from sim.model import CV_NAMES, CV_UNITS, ELEMENT_NAMES, MV_NAMES, MV_UNITS, Element, ModelMatrix
from sim.operating_point import OperatingPoint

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
    "approved_from_matrix",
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
    "model_message_from_matrix",
]

SCHEMA_VERSION = 1
"""Version of every payload below; a consumer refuses any other with reason ``schema``."""

MAX_SAMPLE_BYTES = 256
"""Largest accepted sample payload (a real one is about 70 bytes); checked before parsing."""
MAX_MESSAGE_BYTES = 64 * 1024
"""Largest accepted model, approval or event payload."""
MAX_HISTORY_BYTES = 64 * 1024 * 1024
"""Largest accepted history reply (24 h of nine signals is about 3 MB)."""
MAX_SEQ = 2**53
"""Largest sequence number (exactly representable as a float; 2.8 million years at 10 s)."""
MAX_T_H = 1.0e6
"""Largest plausible plant time, h (114 years)."""

REASONS = ("malformed", "schema", "oversized", "non_finite", "out_of_range")
"""Why :func:`decode_sample` and friends refuse a payload."""

PLAUSIBLE_RANGES: Mapping[str, tuple[float, float]] = {
    # Fractions of the milling circuit (model units) cannot leave [0, 1].
    "PSE": (0.0, 1.0),
    "LOAD": (0.0, 1.0),
    # Sump volume, m3, and flows, m3/h or t/h: non-negative and far below these caps.
    "SLEV": (0.0, 1000.0),
    "CFF": (0.0, 10000.0),
    "MFS": (0.0, 10000.0),
    "SFW": (0.0, 10000.0),
}
"""Physically plausible range of each signal (model units); outside it is ``out_of_range``."""


class PayloadError(ValueError):
    """A payload that cannot be accepted.

    Attributes
    ----------
    reason : one of :data:`REASONS`.
    detail : what was wrong, for logs.
    """

    def __init__(self, reason: str, detail: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown payload error reason {reason!r}")
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class Sample(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One signal sample: ``seq`` is the sample index ``n``, ``t_h == n * T`` (h)."""

    schema: int
    seq: int
    t_h: float
    value: float


class ElementParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One element ``k / (s + a) exp(-th s)``, time in hours."""

    k: float
    a: float
    th: float


def _element(p: ElementParams) -> Element:
    return Element(k=p.k, a=p.a, th=p.th)


class OperatingPointMessage(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Nominal MVs ``u0`` and CVs ``y0`` by name (model units)."""

    u0: dict[str, float]
    y0: dict[str, float]


class ModelMessage(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The controller's active model, as published on ``<prefix>/<plant>/model``.

    ``version`` 1 is the model the controller started with; ``active_from_seq`` is the
    first sample computed with this model. ``limits`` holds ``[lo, hi]`` per CV (soft)
    and per MV (hard).
    """

    schema: int
    plant: str
    version: int
    active_from_seq: int
    sample_time_h: float
    cvs: list[str]
    mvs: list[str]
    elements: dict[str, ElementParams]
    operating_point: OperatingPointMessage
    limits: dict[str, tuple[float, float]]
    units: dict[str, str] = msgspec.field(default_factory=dict)
    proposal_id: str | None = None
    approver: str | None = None

    def to_matrix(self) -> ModelMatrix:
        """The :class:`~sim.model.ModelMatrix` this message describes (with its version)."""
        rows = tuple(
            tuple(_element(self.elements[f"g{i + 1}{j + 1}"]) for j in range(len(self.mvs)))
            for i in range(len(self.cvs))
        )
        cv_units = {cv: self.units.get(cv, CV_UNITS.get(cv, "")) for cv in self.cvs}
        mv_units = {mv: self.units.get(mv, MV_UNITS.get(mv, "")) for mv in self.mvs}
        return ModelMatrix(
            elements=rows,
            cv_names=tuple(self.cvs),
            mv_names=tuple(self.mvs),
            cv_units=cv_units,
            mv_units=mv_units,
            sample_time_h=self.sample_time_h,
            version=self.version,
        )

    def to_operating_point(self) -> OperatingPoint:
        """The operating point and limits as the controller uses them."""

        def arr(values: Sequence[float]) -> np.ndarray:
            return np.array(values, dtype=float)

        op = self.operating_point
        return OperatingPoint(
            u0=arr([op.u0[m] for m in self.mvs]),
            u_min=arr([self.limits[m][0] for m in self.mvs]),
            u_max=arr([self.limits[m][1] for m in self.mvs]),
            y0=arr([op.y0[c] for c in self.cvs]),
            y_min=arr([self.limits[c][0] for c in self.cvs]),
            y_max=arr([self.limits[c][1] for c in self.cvs]),
        )


class ApprovedModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """An engineer-approved model for the controller, put on ``.../model/approved``.

    ``base_version`` is the controller model version the proposal was computed against;
    ``elements`` holds all nine elements of the new model.
    """

    schema: int
    plant: str
    proposal_id: str
    approver: str
    base_version: int
    elements: dict[str, ElementParams]
    note: str = ""

    def to_matrix(self, base: ModelMatrix) -> ModelMatrix:
        """``base`` with every element replaced by this approval's (version bumped once)."""
        return base.with_elements({n: _element(p) for n, p in self.elements.items()})


class ControllerEvent(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the controller did with an approval, put on ``.../model/events``.

    ``version`` is the new version when ``kind == "applied"`` and the version still in
    force when ``"refused"``; ``seq`` and ``t_h`` are the sample boundary it happened at.
    """

    schema: int
    plant: str
    kind: Literal["applied", "refused"]
    proposal_id: str | None
    version: int
    reason: str
    t_h: float
    seq: int = 0


class HistoryReply(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The reply of the ``.../history`` queryable: samples ``seq_from <= n < seq_to``.

    Each array in ``mv``, ``cv``, ``sp`` has ``seq_to - seq_from`` values; sample ``n``
    is at ``t_h = n * sample_time_h``. ``model_versions`` lists every model in force
    over the range (and the one in force at ``seq_from``), oldest first.
    """

    schema: int
    plant: str
    seq_from: int
    seq_to: int
    sample_time_h: float
    mv: dict[str, list[float]]
    cv: dict[str, list[float]]
    sp: dict[str, list[float]]
    model_versions: list[ModelMessage]


# -- encoding ------------------------------------------------------------------------------

_ENCODER = msgspec.json.Encoder()
_SAMPLE_DECODER = msgspec.json.Decoder(Sample)
_MODEL_DECODER = msgspec.json.Decoder(ModelMessage)
_APPROVED_DECODER = msgspec.json.Decoder(ApprovedModel)
_EVENT_DECODER = msgspec.json.Decoder(ControllerEvent)
_HISTORY_DECODER = msgspec.json.Decoder(HistoryReply)


def _finite(what: str, value: float) -> None:
    if not math.isfinite(value):
        raise PayloadError("non_finite", f"{what} is {value!r}")


def encode_sample(seq: int, t_h: float, value: float) -> bytes:
    """JSON bytes of one sample; refuses what a consumer would refuse."""
    _finite("value", float(value))
    _finite("t_h", float(t_h))
    return _ENCODER.encode(Sample(SCHEMA_VERSION, int(seq), float(t_h), float(value)))


def encode_model(msg: ModelMessage) -> bytes:
    """JSON bytes of a model message (checked like :func:`decode_model` checks it)."""
    _check_model(msg)
    return _ENCODER.encode(msg)


def encode_approved(msg: ApprovedModel) -> bytes:
    """JSON bytes of an approved model (structure checked; semantics are the controller's)."""
    _check_approved(msg)
    return _ENCODER.encode(msg)


def encode_event(msg: ControllerEvent) -> bytes:
    """JSON bytes of a controller event."""
    _check_event(msg)
    return _ENCODER.encode(msg)


def encode_history(msg: HistoryReply) -> bytes:
    """JSON bytes of a history reply."""
    _check_history(msg)
    return _ENCODER.encode(msg)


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
    except (ValueError, UnicodeDecodeError):
        return PayloadError("malformed", str(error))
    if isinstance(data, dict):
        schema = data.get("schema")
        if isinstance(schema, int) and not isinstance(schema, bool) and schema != SCHEMA_VERSION:
            return PayloadError("schema", f"schema version {schema!r}, expected {SCHEMA_VERSION}")
        if _has_inf(data):
            return PayloadError("non_finite", "a number overflows to infinity")
    return PayloadError("malformed", str(error))


def _has_inf(data: Any) -> bool:
    if isinstance(data, float):
        return not math.isfinite(data)
    if isinstance(data, dict):
        return any(_has_inf(v) for v in data.values())
    if isinstance(data, list):
        return any(_has_inf(v) for v in data)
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
    sample = _decode(_SAMPLE_DECODER, payload, MAX_SAMPLE_BYTES)
    _finite("value", sample.value)
    _finite("t_h", sample.t_h)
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
    msg = _decode(_MODEL_DECODER, payload, MAX_MESSAGE_BYTES)
    _check_model(msg)
    return msg


def decode_approved(payload: bytes) -> ApprovedModel:
    """Decode and validate the structure of an approved model (nine finite elements).

    Whether the controller can use it (gain signs, poles, delays, base version) is
    decided by the controller against the model in force.
    """
    msg = _decode(_APPROVED_DECODER, payload, MAX_MESSAGE_BYTES)
    _check_approved(msg)
    return msg


def decode_event(payload: bytes) -> ControllerEvent:
    """Decode and validate a controller event."""
    msg = _decode(_EVENT_DECODER, payload, MAX_MESSAGE_BYTES)
    _check_event(msg)
    return msg


def decode_history(payload: bytes) -> HistoryReply:
    """Decode and validate a history reply (array lengths match the range)."""
    msg = _decode(_HISTORY_DECODER, payload, MAX_HISTORY_BYTES)
    _check_history(msg)
    return msg


# -- validation ----------------------------------------------------------------------------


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
            _finite(f"{name}.{p}", getattr(e, p))


def _element_names(cvs: Sequence[str], mvs: Sequence[str]) -> list[str]:
    return [f"g{i + 1}{j + 1}" for i in range(len(cvs)) for j in range(len(mvs))]


def _check_seq(what: str, value: int) -> None:
    if not 0 <= value <= MAX_SEQ:
        raise PayloadError("out_of_range", f"{what} {value} outside [0, {MAX_SEQ}]")


def _check_model(msg: ModelMessage) -> None:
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
    _finite("sample_time_h", msg.sample_time_h)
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
            _finite(f"operating_point.{group}.{n}", v)
    if set(msg.limits) != set(msg.cvs) | set(msg.mvs):
        raise PayloadError("malformed", "limits must name every CV and MV")
    for n, (lo, hi) in msg.limits.items():
        _finite(f"limits.{n}[0]", lo)
        _finite(f"limits.{n}[1]", hi)
        if lo > hi:
            raise PayloadError("out_of_range", f"limits.{n}: {lo} > {hi}")


def _check_approved(msg: ApprovedModel) -> None:
    _check_schema(msg.schema)
    if not msg.plant:
        raise PayloadError("malformed", "plant is empty")
    if msg.base_version < 1:
        raise PayloadError("out_of_range", f"base_version {msg.base_version} < 1")
    _check_elements(msg.elements, ELEMENT_NAMES)


def _check_event(msg: ControllerEvent) -> None:
    _check_schema(msg.schema)
    _finite("t_h", msg.t_h)
    _check_seq("seq", msg.seq)


def _check_history(msg: HistoryReply) -> None:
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
        _check_model(model)


# -- construction --------------------------------------------------------------------------


def model_message_from_matrix(
    model: ModelMatrix,
    operating_point: OperatingPoint,
    *,
    plant: str,
    active_from_seq: int = 0,
    proposal_id: str | None = None,
    approver: str | None = None,
) -> ModelMessage:
    """The message describing ``model`` (its ``version``) around ``operating_point``."""
    cvs, mvs = list(model.cv_names), list(model.mv_names)
    op = operating_point
    limits: dict[str, tuple[float, float]] = {}
    for i, cv in enumerate(cvs):
        limits[cv] = (float(op.y_min[i]), float(op.y_max[i]))
    for j, mv in enumerate(mvs):
        limits[mv] = (float(op.u_min[j]), float(op.u_max[j]))
    msg = ModelMessage(
        schema=SCHEMA_VERSION,
        plant=plant,
        version=model.version,
        active_from_seq=active_from_seq,
        sample_time_h=model.sample_time_h,
        cvs=cvs,
        mvs=mvs,
        elements={
            f"g{i + 1}{j + 1}": ElementParams(e.k, e.a, e.th)
            for i, row in enumerate(model.elements)
            for j, e in enumerate(row)
        },
        operating_point=OperatingPointMessage(
            u0={mv: float(op.u0[j]) for j, mv in enumerate(mvs)},
            y0={cv: float(op.y0[i]) for i, cv in enumerate(cvs)},
        ),
        limits=limits,
        units={**dict(model.cv_units), **dict(model.mv_units)},
        proposal_id=proposal_id,
        approver=approver,
    )
    _check_model(msg)
    return msg


def approved_from_matrix(
    model: ModelMatrix,
    *,
    plant: str,
    proposal_id: str,
    approver: str,
    base_version: int,
    note: str = "",
) -> ApprovedModel:
    """An approval carrying every element of ``model`` (what the gate publishes)."""
    return ApprovedModel(
        schema=SCHEMA_VERSION,
        plant=plant,
        proposal_id=proposal_id,
        approver=approver,
        base_version=base_version,
        elements={name: ElementParams(e.k, e.a, e.th) for name, e in model.items()},
        note=note,
    )


# Keep the fixed signal names importable next to the payloads that use them.
SIGNALS: Mapping[str, tuple[str, ...]] = {"mv": MV_NAMES, "cv": CV_NAMES, "sp": CV_NAMES}
