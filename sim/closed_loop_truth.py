"""Which of a linear plant's mismatched elements are material to the controller.

A variant of :mod:`sim.circuit_truth`'s measure, generalised from its one LOAD step test
to a set-point step on each CV, since the linear benchmark moves every CV's set-point:
an element is *material* when putting its plant value alone into the controller's model,
used as the plant of a noise-free closed-loop set-point step (:data:`STEP_TESTS`, at
1 h, 5 h long), raises that test's tracking cost ``sum_n sum_i wy_i (y_i - r_i)^2`` (the
MPC's own CV weights) by more than :data:`~sim.circuit_truth.DEGRADATION_THRESHOLD`
(20%) over the same test with plant = model, in at least one of the tests, or makes it
diverge. The LOAD test is the study's and the circuit truth's. Nothing here imports
the detectors.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable

from sim.circuit_truth import DEGRADATION_THRESHOLD, STEP_TEST_H, tracking_cost
from sim.closed_loop import step_test
from sim.model import CV_NAMES, ModelMatrix
from sim.mpc import ControllerSettings
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint

__all__ = ["DEGRADATION_THRESHOLD", "STEP_TESTS", "degradation", "is_material", "step_rises"]

STEP_TESTS = {"PSE": 0.84, "LOAD": 0.50, "SLEV": 35.0}
"""New set-point of each CV's step test (from 0.80, 0.45, 30 m3: the largest moves the
randomized benchmark draws)."""

_NOMINAL: dict[tuple[str, ControllerSettings], float] = {}


def _cost(
    plant: ModelMatrix, model: ModelMatrix, settings: ControllerSettings, op: OperatingPoint,
    cv: str,
) -> float:  # fmt: skip
    try:
        run = step_test(
            plant, model, settings, op, cv=CV_NAMES.index(cv), new_setpoint=STEP_TESTS[cv],
            duration_h=STEP_TEST_H,
        )  # fmt: skip
        return tracking_cost(run, settings)
    except (ArithmeticError, ValueError):
        return math.inf


def _nominal_cost(
    model: ModelMatrix, settings: ControllerSettings, op: OperatingPoint, cv: str
) -> float:
    """The test's cost with plant = model (kept per model: every draw shares it)."""
    key = (json.dumps([model.as_dict(), repr(op), cv], sort_keys=True), settings)
    if key not in _NOMINAL:
        _NOMINAL[key] = _cost(model, model, settings, op, cv)
    return _NOMINAL[key]


def step_rises(
    plant: ModelMatrix,
    model: ModelMatrix,
    elements: Iterable[str],
    settings: ControllerSettings | None = None,
    op: OperatingPoint = PAPER_OPERATING_POINT,
) -> dict[str, dict[str, float]]:
    """Relative rise of each step test's tracking cost with each element alone wrong.

    Parameters
    ----------
    plant : the true plant's model matrix.
    model : the controller's model matrix.
    elements : names of the elements to score (each put alone from ``plant`` into ``model``).
    settings : controller settings (default: the packaged ones).

    Returns
    -------
    dict
        Per element, per stepped CV: ``cost / nominal cost - 1`` (dimensionless; ``inf``
        if the loop diverges).
    """
    settings = settings or ControllerSettings()
    out: dict[str, dict[str, float]] = {}
    for name in elements:
        alone = model.with_element(name, plant[name])
        out[name] = {}
        for cv in STEP_TESTS:
            cost = _cost(alone, model, settings, op, cv)
            base = _nominal_cost(model, settings, op, cv)
            out[name][cv] = cost / base - 1.0 if math.isfinite(cost) else math.inf
    return out


def degradation(
    plant: ModelMatrix,
    model: ModelMatrix,
    elements: Iterable[str],
    settings: ControllerSettings | None = None,
    op: OperatingPoint = PAPER_OPERATING_POINT,
) -> dict[str, float]:
    """The largest rise over the step tests per element (:func:`step_rises`)."""
    rises = step_rises(plant, model, elements, settings, op)
    return {name: max(r.values()) for name, r in rises.items()}


def is_material(rise: float) -> bool:
    """Whether a tracking-cost rise (:func:`degradation`) makes the element material."""
    return rise > DEGRADATION_THRESHOLD
