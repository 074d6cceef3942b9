"""The typed objects plugins contribute and return.

Plugins register *specs* (name plus factory) at start-up through the hooks in
:mod:`monitor.hookspecs`; the host builds the objects once from configuration and
the analysis loop calls them directly. Results are plain dataclasses that turn into
the report's JSON with ``as_dict``.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from monitor.window import Window
from sim.model_file import element_names

_ELEMENT = re.compile(r"g[1-9][1-9]")

__all__ = [
    "VERDICTS",
    "Curve",
    "DetectionResult",
    "Detector",
    "DetectorSpec",
    "ElementEstimate",
    "ElementVerdict",
    "ExcitationCheck",
    "ExcitationCheckSpec",
    "ExcitationResult",
    "MVExcitation",
    "UpdateResult",
    "Updater",
    "UpdaterSpec",
]

VERDICTS = ("mismatch", "ok", "inconclusive", "insufficient_excitation")
"""``mismatch``: material and significant; ``ok``: the window could have shown a
material mismatch and did not; ``inconclusive``: the MVs moved but the window cannot
judge the element (its bound is above the threshold, or another element explains the
data as well); ``insufficient_excitation``: the element's MV failed the excitation
check."""
Options = Mapping[str, Any]


@dataclass(frozen=True)
class MVExcitation:
    """Whether one MV is informative enough over the window, and the figures why."""

    ok: bool
    figures: Mapping[str, float | None]
    reason: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, **dict(self.figures), "reason": self.reason}


@dataclass(frozen=True)
class ExcitationResult:
    """Excitation of every MV; ``ok`` only when all are informative."""

    check: str
    per_mv: Mapping[str, MVExcitation]

    @property
    def ok(self) -> bool:
        return all(m.ok for m in self.per_mv.values())

    def mv_ok(self, mv: str) -> bool:
        return self.per_mv[mv].ok

    def as_dict(self) -> dict[str, Any]:
        return {
            "check": self.check,
            "ok": self.ok,
            "per_mv": {k: v.as_dict() for k, v in self.per_mv.items()},
        }


@dataclass(frozen=True)
class Curve:
    """A detector's statistic against lag (samples), with its bound at each lag."""

    lags: Sequence[int]
    values: Sequence[float]
    bound: Sequence[float]

    def as_dict(self) -> dict[str, Any]:
        return {
            "lags": [int(v) for v in self.lags],
            "values": [float(v) for v in self.values],
            "bound": [float(v) for v in self.bound],
        }


@dataclass(frozen=True)
class ElementVerdict:
    """One element's verdict. ``score`` above both ``threshold`` and ``bound`` flags it."""

    verdict: str
    score: float | None
    bound: float | None
    threshold: float | None
    lag_at_max: int | None = None
    curve: Curve | None = None
    details: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {self.verdict!r}")

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "verdict": self.verdict,
            "score": _num(self.score),
            "bound": _num(self.bound),
            "threshold": _num(self.threshold),
            "lag_at_max": self.lag_at_max,
        }
        if self.curve is not None:
            out["curve"] = self.curve.as_dict()
        out.update(self.details)
        return out


@dataclass(frozen=True)
class DetectionResult:
    """A detector's verdicts on every element of the model (all nine on the mill).

    The elements must fill a CV-by-MV rectangle ``g11 .. g{n_cv}{n_mv}``; every list
    is in model order (row by row).
    """

    detector: str
    excitation: ExcitationResult
    elements: Mapping[str, ElementVerdict]
    score_meaning: str = ""
    figures: Mapping[str, Any] = field(default_factory=dict)
    estimates: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = self.names
        missing = set(names) - set(self.elements)
        if missing:
            raise ValueError(f"detection result lacks elements {sorted(missing)}")
        if set(self.elements) - set(names):
            raise ValueError(f"detection result has elements other than g11..{names[-1]}")

    @property
    def names(self) -> tuple[str, ...]:
        """The element names in model order: the rectangle the keys span (at least 1x1).

        The analysis checks this against the window's model (:mod:`monitor.analysis`).
        """
        index = [(int(n[1]), int(n[2])) for n in self.elements if _ELEMENT.fullmatch(n)]
        n_cv = max((i for i, _ in index), default=1)
        n_mv = max((j for _, j in index), default=1)
        return element_names(n_cv, n_mv)

    @property
    def flagged(self) -> list[str]:
        return [n for n in self.names if self.elements[n].verdict == "mismatch"]

    @property
    def inconclusive(self) -> list[str]:
        return [n for n in self.names if self.elements[n].verdict == "inconclusive"]

    @property
    def immaterial(self) -> list[str]:
        """Elements whose shift is significant but below the materiality threshold."""
        return [
            n
            for n in self.names
            if self.elements[n].verdict != "mismatch"
            and self.elements[n].details.get("significant_immaterial")
        ]

    def as_dict(self) -> dict[str, Any]:
        return {
            "detector": self.detector,
            "score_meaning": self.score_meaning,
            "excitation": self.excitation.as_dict(),
            "flagged": self.flagged,
            "inconclusive": self.inconclusive,
            "immaterial": self.immaterial,
            "elements": {n: self.elements[n].as_dict() for n in self.names},
            "figures": dict(self.figures),
            "estimates": {k: dict(v) for k, v in self.estimates.items()},
        }


@dataclass(frozen=True)
class ElementEstimate:
    """Re-identified parameters of one element with standard errors (model units)."""

    k: float
    a: float
    th: float
    se: Mapping[str, float | None]
    before: Mapping[str, float]
    held: Sequence[str] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "k": self.k,
            "a": self.a,
            "th": self.th,
            "se": {p: _num(self.se.get(p)) for p in ("k", "a", "th")},
            "before": dict(self.before),
            "held": list(self.held),
        }


@dataclass(frozen=True)
class UpdateResult:
    """An updater's proposal for the flagged elements."""

    updater: str
    elements: Mapping[str, ElementEstimate]
    objective_before: float
    objective_after: float
    validation: Mapping[str, Any]
    details: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "updater": self.updater,
            "elements": {n: e.as_dict() for n, e in self.elements.items()},
            "objective_before": float(self.objective_before),
            "objective_after": float(self.objective_after),
            "validation": dict(self.validation),
            **dict(self.details),
        }


@runtime_checkable
class ExcitationCheck(Protocol):
    """Decides per MV whether a window carries enough set-point-driven information."""

    name: str

    def check(self, window: Window) -> ExcitationResult: ...


@runtime_checkable
class Detector(Protocol):
    """Locates mismatched elements in a window. Gets the window and model, never truth."""

    name: str

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult: ...


@runtime_checkable
class Updater(Protocol):
    """Re-identifies the flagged elements from a window."""

    name: str

    def update(
        self,
        window: Window,
        flagged: Sequence[str],
        hints: Mapping[str, Mapping[str, float]] | None = None,
    ) -> UpdateResult: ...


@dataclass(frozen=True)
class ExcitationCheckSpec:
    name: str
    factory: Callable[[Options], ExcitationCheck]
    description: str = ""


@dataclass(frozen=True)
class DetectorSpec:
    name: str
    factory: Callable[[Options], Detector]
    description: str = ""


@dataclass(frozen=True)
class UpdaterSpec:
    name: str
    factory: Callable[[Options], Updater]
    description: str = ""


def _num(value: float | None) -> float | None:
    if value is None:
        return None
    v = float(value)
    return v if v == v and abs(v) != float("inf") else None
