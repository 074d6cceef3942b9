"""The true mismatch of a circuit scenario, and which of it is material.

On the linear plant the truth is the scenario's perturbed elements. On the circuit
it is the difference between the circuit's local linear model after the change
(identified noise-free by the step tests of :mod:`sim.identify` at its new rest
point) and the controller's model. An element is *material* when putting its true
value alone into the controller's model, used as the plant of the study's closed-loop
LOAD step test (noise-free, 45% to 50% at 1 h), raises the test's tracking cost
``sum_n sum_i wy_i (y_i - r_i)^2`` (the MPC's own CV weights) by more than
:data:`DEGRADATION_THRESHOLD` over the same test with plant = model, or makes it
diverge. Nothing here imports the detectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from sim.closed_loop import Trajectory, step_test
from sim.model import ELEMENT_NAMES, ModelMatrix
from sim.mpc import ControllerSettings
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint

if TYPE_CHECKING:
    from sim.plant_spec import PlantSpec
    from sim.scenario import Scenario

__all__ = [
    "DEGRADATION_THRESHOLD",
    "CircuitTruth",
    "circuit_truth",
    "scenario_truth",
    "tracking_cost",
]

DEGRADATION_THRESHOLD = 0.2
"""Relative rise of the step test's tracking cost that makes an element material."""
STEP_TEST_H = 5.0
"""Length of the materiality step tests, h (the nominal test settles in 0.2 h)."""


def tracking_cost(trajectory: Trajectory, settings: ControllerSettings) -> float:
    """``sum_n sum_i wy_i (y_i - r_i)^2`` of a noise-free trajectory (inf if it blew up)."""
    err = trajectory.y_true - trajectory.r
    if not np.all(np.isfinite(err)):
        return math.inf
    return float(np.sum(np.asarray(settings.wy) * err**2))


@dataclass(frozen=True)
class CircuitTruth:
    """The local model after the change and each element's closed-loop degradation."""

    local_model: ModelMatrix
    degradation: dict[str, float]

    @property
    def material(self) -> tuple[str, ...]:
        """Elements whose degradation exceeds :data:`DEGRADATION_THRESHOLD`, model order."""
        return tuple(n for n in ELEMENT_NAMES if self.degradation[n] > DEGRADATION_THRESHOLD)


def circuit_truth(
    local_model: ModelMatrix,
    controller_model: ModelMatrix,
    settings: ControllerSettings,
    op: OperatingPoint = PAPER_OPERATING_POINT,
) -> CircuitTruth:
    """Score each element of ``local_model`` against ``controller_model``."""
    base = tracking_cost(
        step_test(controller_model, controller_model, settings, op, duration_h=STEP_TEST_H),
        settings,
    )
    degradation = {}
    for name in ELEMENT_NAMES:
        plant = controller_model.with_element(name, local_model[name])
        try:
            run = step_test(plant, controller_model, settings, op, duration_h=STEP_TEST_H)
            cost = tracking_cost(run, settings)
        except (ArithmeticError, ValueError):
            cost = math.inf
        degradation[name] = cost / base - 1.0 if math.isfinite(cost) else math.inf
    return CircuitTruth(local_model=local_model, degradation=degradation)


@lru_cache(maxsize=32)
def _truth_of(spec: PlantSpec, duration_h: float, settings: ControllerSettings) -> CircuitTruth:
    from sim.model import paper_model
    from sim.plant_spec import controller_model, truth_model

    model = controller_model(spec, paper_model())
    return circuit_truth(truth_model(spec, duration_h), model, settings)


def scenario_truth(scenario: Scenario, settings: ControllerSettings | None = None) -> CircuitTruth:
    """The truth of a circuit scenario at the end of its run (default: the packaged
    controller settings)."""
    return _truth_of(scenario.plant, scenario.duration_h, settings or ControllerSettings())
