"""Which of a linear plant's mismatched elements are material to the controller.

The measure and threshold of :mod:`sim.circuit_truth`, applied to the drawn plant's
elements: an element is *material* when putting its plant value alone into the
controller's model, used as the plant of the study's noise-free closed-loop LOAD step
test (45% to 50% at 1 h, 5 h), raises the test's tracking cost
``sum_n sum_i wy_i (y_i - r_i)^2`` (the MPC's own CV weights) by more than
:data:`~sim.circuit_truth.DEGRADATION_THRESHOLD` (20%) over the same test with
plant = model, or makes it diverge. Nothing here imports the detectors.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable

from sim.circuit_truth import DEGRADATION_THRESHOLD, STEP_TEST_H, tracking_cost
from sim.closed_loop import step_test
from sim.model import ModelMatrix
from sim.mpc import ControllerSettings
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint

__all__ = ["DEGRADATION_THRESHOLD", "degradation", "is_material"]


_NOMINAL: dict[tuple[str, ControllerSettings], float] = {}


def _nominal_cost(model: ModelMatrix, settings: ControllerSettings, op: OperatingPoint) -> float:
    """The step test's cost with plant = model (kept per model: every draw shares it)."""
    key = (json.dumps([model.as_dict(), repr(op)], sort_keys=True), settings)
    if key not in _NOMINAL:
        run = step_test(model, model, settings, op, duration_h=STEP_TEST_H)
        _NOMINAL[key] = tracking_cost(run, settings)
    return _NOMINAL[key]


def degradation(
    plant: ModelMatrix,
    model: ModelMatrix,
    elements: Iterable[str],
    settings: ControllerSettings | None = None,
    op: OperatingPoint = PAPER_OPERATING_POINT,
) -> dict[str, float]:
    """Relative rise of the LOAD step test's tracking cost with each element alone wrong.

    Parameters
    ----------
    plant : the true plant's model matrix.
    model : the controller's model matrix.
    elements : names of the elements to score (each put alone from ``plant`` into ``model``).
    settings : controller settings (default: the packaged ones).

    Returns
    -------
    dict
        ``cost / nominal cost - 1`` per element (dimensionless; ``inf`` if it diverges).
    """
    settings = settings or ControllerSettings()
    base = _nominal_cost(model, settings, op)
    out = {}
    for name in elements:
        alone = model.with_element(name, plant[name])
        try:
            cost = tracking_cost(
                step_test(alone, model, settings, op, duration_h=STEP_TEST_H), settings
            )
        except (ArithmeticError, ValueError):
            cost = math.inf
        out[name] = cost / base - 1.0 if math.isfinite(cost) else math.inf
    return out


def is_material(rise: float) -> bool:
    """Whether a tracking-cost rise (:func:`degradation`) makes the element material."""
    return rise > DEGRADATION_THRESHOLD
