"""The controller's model: a matrix of first-order-plus-delay elements.

Element ``gij`` maps MV ``j`` to CV ``i`` as ``k / (s + a) * exp(-th s)`` with time in
hours. The paper's milling-circuit model (its eq. 15-17) is :func:`paper_model`; rows
2 and 3 are near-integrators (``a = 1e-6``).

Discretisation is exact (zero-order hold with a fractional delay),
so a delay of 3.996 samples stays 3.996 samples.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor.wire.names import CV_NAMES, ELEMENT_NAMES, MV_NAMES

__all__ = [
    "CV_NAMES",
    "CV_UNITS",
    "ELEMENT_NAMES",
    "MV_NAMES",
    "MV_UNITS",
    "SAMPLE_TIME_H",
    "DiscreteElement",
    "Element",
    "ModelMatrix",
    "element_index",
    "paper_model",
]

SAMPLE_TIME_H = 10.0 / 3600.0
"""Sample time T of the paper: 10 s, in hours."""
_ELEMENT_NAME = re.compile(r"g[1-9][1-9]")

CV_UNITS: Mapping[str, str] = {"PSE": "fraction", "LOAD": "fraction", "SLEV": "m3"}
MV_UNITS: Mapping[str, str] = {"CFF": "m3/h", "MFS": "t/h", "SFW": "m3/h"}


def element_index(name: str) -> tuple[int, int]:
    """Return the zero-based (CV row, MV column) of an element name such as ``"g21"``.

    Raises
    ------
    ValueError
        If ``name`` is not one of :data:`ELEMENT_NAMES`.
    """
    if not _ELEMENT_NAME.fullmatch(name):
        raise ValueError(f"unknown element {name!r}; expected g<CV><MV> such as g11 or g23")
    return int(name[1]) - 1, int(name[2]) - 1


@dataclass(frozen=True)
class DiscreteElement:
    """Exact ZOH discretisation of one element at sample time T.

    ``y[n+1] = p y[n] + b1 u[n-d] + b2 u[n-d-1]`` with ``d = floor(th / T)``.
    """

    p: float
    b1: float
    b2: float
    d: int


@dataclass(frozen=True)
class Element:
    """One first-order-plus-delay transfer function ``k / (s + a) * exp(-th s)``.

    Parameters
    ----------
    k : float
        Gain numerator, CV unit per (MV unit * h).
    a : float
        Pole magnitude, 1/h (stable for ``a > 0``; ``1e-6`` approximates an integrator).
    th : float
        Dead time, h.
    """

    k: float
    a: float
    th: float = 0.0

    def __post_init__(self) -> None:
        for name in ("k", "a", "th"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"element parameter {name} must be finite, got {value!r}")
        if self.a < 0:
            raise ValueError(f"element pole a must be >= 0 (stable), got {self.a}")
        if self.th < 0:
            raise ValueError(f"element delay th must be >= 0, got {self.th}")

    @property
    def static_gain(self) -> float:
        """Steady-state gain k/a, CV unit per MV unit."""
        return self.k / self.a if self.a > 0 else math.inf

    def discretise(self, T: float = SAMPLE_TIME_H) -> DiscreteElement:
        """Exact zero-order-hold discretisation with a fractional delay.

        With ``d = floor(th/T)`` and ``tau = th - d T``::

            p  = exp(-a T)
            b1 = (k/a) (1 - exp(-a (T - tau)))
            b2 = (k/a) exp(-a (T - tau)) (1 - exp(-a tau))

        ``expm1`` keeps full precision when ``a T`` is tiny (3e-9 on the
        near-integrators); ``a = 0`` gives the exact integrator limit.
        """
        d = math.floor(self.th / T + 1e-12)
        tau = max(self.th - d * T, 0.0)
        p = math.exp(-self.a * T)
        if self.a == 0.0:
            b1 = self.k * (T - tau)
            b2 = self.k * tau
        else:
            b1 = -(self.k / self.a) * math.expm1(-self.a * (T - tau))
            b2 = -(self.k / self.a) * math.exp(-self.a * (T - tau)) * math.expm1(-self.a * tau)
        return DiscreteElement(p=p, b1=b1, b2=b2, d=d)

    def as_dict(self) -> dict[str, float]:
        """The parameters as a JSON-ready mapping."""
        return {"k": self.k, "a": self.a, "th": self.th}


@dataclass(frozen=True)
class ModelMatrix:
    """A CV-by-MV matrix of :class:`Element` with names and units.

    This is the object the controller is designed from, the plant simulates and the
    monitor compares against. It is immutable: :meth:`with_element` returns a copy.
    """

    elements: tuple[tuple[Element, ...], ...]
    cv_names: tuple[str, ...] = CV_NAMES
    mv_names: tuple[str, ...] = MV_NAMES
    cv_units: Mapping[str, str] = field(default_factory=lambda: dict(CV_UNITS))
    mv_units: Mapping[str, str] = field(default_factory=lambda: dict(MV_UNITS))
    sample_time_h: float = SAMPLE_TIME_H
    version: int = 1

    def __post_init__(self) -> None:
        if len(self.elements) != len(self.cv_names) or any(
            len(row) != len(self.mv_names) for row in self.elements
        ):
            raise ValueError("elements must be a len(cv_names) x len(mv_names) matrix")

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.cv_names), len(self.mv_names)

    def __getitem__(self, name: str) -> Element:
        i, j = self._index(name)
        return self.elements[i][j]

    def _index(self, name: str) -> tuple[int, int]:
        i, j = element_index(name)
        n_cv, n_mv = self.shape
        if i >= n_cv or j >= n_mv:
            raise ValueError(f"unknown element {name!r} of a {n_cv}x{n_mv} model")
        return i, j

    def items(self) -> Iterator[tuple[str, Element]]:
        """Iterate ``(name, element)`` row by row."""
        for i, row in enumerate(self.elements):
            for j, element in enumerate(row):
                yield f"g{i + 1}{j + 1}", element

    def with_element(self, name: str, element: Element) -> ModelMatrix:
        """A copy with element ``name`` replaced and the version bumped."""
        return self.with_elements({name: element})

    def with_elements(self, updates: Mapping[str, Element]) -> ModelMatrix:
        """A copy with several elements replaced (one version bump)."""
        if not updates:
            return self
        rows = [list(row) for row in self.elements]
        for name, element in updates.items():
            i, j = self._index(name)
            rows[i][j] = element
        return replace(self, elements=tuple(tuple(r) for r in rows), version=self.version + 1)

    def parameter_array(self, which: str) -> NDArray[np.float64]:
        """The CV-by-MV array of parameter ``which`` (``"k"``, ``"a"`` or ``"th"``)."""
        return np.array([[getattr(e, which) for e in row] for row in self.elements], dtype=float)

    def discretised(self) -> list[list[DiscreteElement]]:
        """Every element discretised at this model's sample time."""
        return [[e.discretise(self.sample_time_h) for e in row] for row in self.elements]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready description (model units, time in hours)."""
        return {
            "version": self.version,
            "sample_time_h": self.sample_time_h,
            "cv": list(self.cv_names),
            "mv": list(self.mv_names),
            "cv_units": dict(self.cv_units),
            "mv_units": dict(self.mv_units),
            "elements": {name: e.as_dict() for name, e in self.items()},
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelMatrix:
        """Inverse of :meth:`as_dict`."""
        cvs = tuple(data.get("cv", CV_NAMES))
        mvs = tuple(data.get("mv", MV_NAMES))
        elements = data["elements"]
        rows = tuple(
            tuple(
                Element(**{p: float(v) for p, v in elements[f"g{i + 1}{j + 1}"].items()})
                for j in range(len(mvs))
            )
            for i in range(len(cvs))
        )
        return cls(
            elements=rows,
            cv_names=cvs,
            mv_names=mvs,
            cv_units=dict(data.get("cv_units", CV_UNITS)),
            mv_units=dict(data.get("mv_units", MV_UNITS)),
            sample_time_h=float(data.get("sample_time_h", SAMPLE_TIME_H)),
            version=int(data.get("version", 1)),
        )


def paper_model() -> ModelMatrix:
    """The linearised milling-circuit model of the paper (eq. 15-17), time in hours."""
    k1 = (-2.4e-4, -5.99e-4, 1.45e-3)
    a1 = (0.5882, 1.353, 2.216)
    th1 = (0.0111, 0.0639, 0.0111)
    k2 = (7.15e-4, 7.22e-3, -1.39e-3)
    k3 = (-0.60, 0.0097, 0.774)
    near_integrator = 1e-6
    rows = (
        tuple(Element(k, a, th) for k, a, th in zip(k1, a1, th1, strict=True)),
        tuple(Element(k, near_integrator) for k in k2),
        tuple(Element(k, near_integrator) for k in k3),
    )
    return ModelMatrix(elements=rows)
