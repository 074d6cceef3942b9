"""The payload types of the live service, schema version 1.

Typed ``msgspec`` structs (unknown fields refused), the limits a decoder enforces and
the fixed vocabulary of reasons a payload is refused for. Encoding, decoding and the
checks are in :mod:`monitor.wire.payload`, the module to import from. The conversion to
and from the simulator's model objects is :mod:`sim.model_messages`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import msgspec

from monitor.wire.names import CV_NAMES, MV_NAMES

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


class OperatingPointMessage(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Nominal MVs ``u0`` and CVs ``y0`` by name (model units)."""

    u0: dict[str, float]
    y0: dict[str, float]


class ModelMessage(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The controller's active model, as published on ``<prefix>/<plant>/model``.

    ``version`` 1 is the model the controller started with; ``active_from_seq`` is the
    first sample computed with this model. ``limits`` holds ``[lo, hi]`` per CV (soft)
    and per MV (hard). ``run_id`` names the controller's run (random, kept across its
    restarts): a proposal made against it is refused by any other run, and the
    monitor keeps each run's analyses and proposals apart.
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
    run_id: str | None = None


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


SIGNALS: Mapping[str, tuple[str, ...]] = {"mv": MV_NAMES, "cv": CV_NAMES, "sp": CV_NAMES}
"""Signal names per kind of key (``mv``, ``cv``, ``sp``)."""
