"""Excitation plans: what a planner proposes, and the request it answers.

A :class:`Plan` is a proposal for a test: set-point (or MV-target) steps, or a GBN/PRBS
sequence, per CV or MV, from ``start_h`` for ``duration_h``, with the CV trajectories it
predicts under the model in force, the power it predicts per element left
inconclusive and the margins the CVs keep from their limits. Like a model proposal it
is only a proposal: it runs when an engineer approves it and the controller verifies
the approval's signature (:mod:`monitor.plans.signing`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray
from scipy.stats import norm

from monitor.window import Window
from sim.model import ModelMatrix
from sim.mpc import ControllerSettings
from sim.operating_point import OperatingPoint

__all__ = [
    "PLAN_KINDS",
    "BoundOf",
    "Plan",
    "PlanRequest",
    "PlanStep",
    "Planner",
    "PlannerSpec",
    "bound_for_power",
    "power_from_bound",
]

PLAN_KINDS = ("setpoint_steps", "mv_target_steps", "gbn", "prbs")
"""What a plan moves: set-points or MV targets in steps, or a binary sequence."""

DEFAULT_CRITICAL_Z = 2.94
"""``Phi^-1(1 - 0.01 / 6)``: a two-sided 99% test after Bonferroni over a row's three
elements, the detector's default confidence."""

BoundOf = Callable[[Window], Mapping[str, float | None]]
"""The detector's own reading of a window: per element, the bound it reports (the
score at which it would just call the element significant; ``None`` when it cannot
judge the element)."""

FloatArray = NDArray[np.float64]


def power_from_bound(
    bound: float | None, threshold: float, critical_z: float = DEFAULT_CRITICAL_Z
) -> float:
    """Power to flag a material error (score = ``threshold``) given a detector's bound.

    The bound is the score at which the detector's test is just significant, i.e. the
    critical value ``critical_z`` standard errors; a material error sits
    ``critical_z * threshold / bound`` standard errors away, so its power is about
    ``Phi(critical_z * (threshold / bound - 1))`` (dimensionless, 0..1; 0 when the
    element cannot be judged).
    """
    if bound is None or not math.isfinite(bound) or bound <= 0:
        return 0.0
    return float(norm.cdf(critical_z * (threshold / bound - 1.0)))


def bound_for_power(
    power: float, threshold: float, critical_z: float = DEFAULT_CRITICAL_Z
) -> float:
    """The bound at which :func:`power_from_bound` gives ``power`` (its inverse)."""
    return threshold / (1.0 + float(norm.ppf(power)) / critical_z)


@dataclass(frozen=True)
class PlanStep:
    """One move of a plan: ``variable`` (a CV's set-point or an MV's target) goes to
    ``value`` (absolute, model units) ``at_h`` hours after the plan's start."""

    at_h: float
    variable: str
    value: float

    def as_dict(self) -> dict[str, Any]:
        return {"at_h": self.at_h, "variable": self.variable, "value": self.value}


@dataclass(frozen=True)
class Plan:
    """A proposed excitation test.

    Attributes
    ----------
    plan_id : unique name (plant, model version, elements, start).
    plant : plant id.
    base_version : the model version it was computed against (the controller refuses
        it under another model).
    kind : one of :data:`PLAN_KINDS`.
    start_h, duration_h : plant time of the first move and the test's length, h.
    steps : the moves (for ``gbn``/``prbs`` the switch times of the sequence).
    elements : the inconclusive elements it is meant to settle.
    target_power, threshold : the power sought against a material error of size
        ``threshold`` (the detector's score scale).
    predicted_bound, predicted_power : per element, what the detector is predicted to
        report on the window ending at the plan's end.
    margins : per CV, the distance from its limits the predicted CVs keep (CV units);
        the controller stops the plan when a measured CV comes within half of it.
    predicted_t_h, predicted_y : the predicted noise-free CV trajectory over the plan
        (plant time, h; absolute CVs).
    """

    plan_id: str
    plant: str
    base_version: int
    kind: str
    start_h: float
    duration_h: float
    steps: tuple[PlanStep, ...]
    elements: tuple[str, ...]
    target_power: float
    threshold: float
    predicted_bound: Mapping[str, float | None]
    predicted_power: Mapping[str, float]
    margins: Mapping[str, float]
    cv_names: tuple[str, ...] = ("PSE", "LOAD", "SLEV")
    predicted_t_h: Sequence[float] = field(default=(), repr=False)
    predicted_y: Sequence[Sequence[float]] = field(default=(), repr=False)
    planner: str = ""

    @property
    def end_h(self) -> float:
        return self.start_h + self.duration_h

    def setpoints_at(self, t_h: float, routine: FloatArray) -> FloatArray:
        """The set-points the plan asks for at plant time ``t_h`` (``routine`` elsewhere)."""
        r = np.array(routine, dtype=float)
        if not self.start_h - 1e-9 <= t_h < self.end_h - 1e-9:
            return r
        for s in self.steps:
            if s.variable in self.cv_names and t_h >= self.start_h + s.at_h - 1e-9:
                r[self.cv_names.index(s.variable)] = s.value
        return r

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (what is signed, stored and shown)."""
        return {
            "plan_id": self.plan_id,
            "plant": self.plant,
            "base_version": self.base_version,
            "kind": self.kind,
            "start_h": self.start_h,
            "duration_h": self.duration_h,
            "steps": [s.as_dict() for s in self.steps],
            "elements": list(self.elements),
            "target_power": self.target_power,
            "threshold": self.threshold,
            "predicted_bound": dict(self.predicted_bound),
            "predicted_power": dict(self.predicted_power),
            "margins": dict(self.margins),
            "cv_names": list(self.cv_names),
            "predicted_t_h": [float(t) for t in self.predicted_t_h],
            "predicted_y": [[float(v) for v in row] for row in self.predicted_y],
            "planner": self.planner,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Plan:
        """Inverse of :meth:`as_dict`; ``KeyError``/``TypeError``/``ValueError`` if malformed."""
        kind = str(d["kind"])
        if kind not in PLAN_KINDS:
            raise ValueError(f"plan kind {kind!r}, expected one of {', '.join(PLAN_KINDS)}")
        return cls(
            plan_id=str(d["plan_id"]),
            plant=str(d["plant"]),
            base_version=int(d["base_version"]),
            kind=kind,
            start_h=float(d["start_h"]),
            duration_h=float(d["duration_h"]),
            steps=tuple(
                PlanStep(float(s["at_h"]), str(s["variable"]), float(s["value"]))
                for s in d["steps"]
            ),
            elements=tuple(str(e) for e in d["elements"]),
            target_power=float(d["target_power"]),
            threshold=float(d["threshold"]),
            predicted_bound={
                str(k): None if v is None else float(v) for k, v in d["predicted_bound"].items()
            },
            predicted_power={str(k): float(v) for k, v in d["predicted_power"].items()},
            margins={str(k): float(v) for k, v in d["margins"].items()},
            cv_names=tuple(str(c) for c in d.get("cv_names", ("PSE", "LOAD", "SLEV"))),
            predicted_t_h=tuple(float(t) for t in d.get("predicted_t_h", ())),
            predicted_y=tuple(tuple(float(v) for v in row) for row in d.get("predicted_y", ())),
            planner=str(d.get("planner", "")),
        )


@dataclass(frozen=True)
class PlanRequest:
    """What a planner is called with.

    Attributes
    ----------
    plant : plant id.
    window : the window the elements were left inconclusive on (model in force included).
    inconclusive : the elements to settle.
    limits : the operating point with the CV and MV limits.
    controller : the MPC settings the controller runs (the planner simulates with them).
    bound_of : the detector's own bound per element on a window (:data:`BoundOf`).
    threshold : the detector's materiality threshold (score scale).
    start_h : the earliest plant time the plan may start, h.
    """

    plant: str
    window: Window
    inconclusive: tuple[str, ...]
    limits: OperatingPoint
    controller: ControllerSettings
    bound_of: BoundOf
    threshold: float
    start_h: float

    @property
    def model(self) -> ModelMatrix:
        return self.window.model


@runtime_checkable
class Planner(Protocol):
    """Proposes an excitation test for the elements a window left inconclusive."""

    name: str

    def plan(self, request: PlanRequest) -> Plan | None: ...


@dataclass(frozen=True)
class PlannerSpec:
    name: str
    factory: Callable[[Mapping[str, Any]], Planner]
    description: str = ""
