"""Could any detector have localised a true mismatch in this window? A truth-based oracle.

Used by the randomized benchmark (``mpm compare --random``) to tell avoidable misses
from windows that cannot separate the true element's error from its look-alikes.
The oracle knows what no detector does: the exact shape of the true change of the
element's output, ``c(t)`` (plant element minus model element, driven by the
window's own MVs), the true measurement-noise level, the random walks' sizes (their
covariance) and the onsets of the step and ramp disturbances (their sizes it fits).
What it does not know is which elements of the row changed: it must tell ``c`` from
a first-order change of any other element of the same row (its gain, its pole where
the detector estimates one, its delay, or a delay added to an element the model has
without one), which the scenario distribution makes as possible.

Its statistic is the noncentrality ``lambda = c' W c`` after generalised least squares
projects those nuisance columns out of ``c`` (``W`` the inverse noise covariance):
the squared signal-to-noise ratio of the matched-filter test of "this element
changed by exactly ``c``" against all those look-alikes. A one-degree-of-freedom test
at the 0.1% level finds such an error in 19 windows of 20 when ``lambda >=
LOCALISABLE`` (``(3.29 + 1.645)^2 = 24.4``); below it even the oracle often cannot.
A drift of unknown onset is not among the look-alikes (the oracle knows whether there
is one), so a detector that must also guard against drifts can miss some windows the
oracle calls localisable.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

__all__ = ["LOCALISABLE", "localisability", "look_alikes", "noncentrality", "true_changes"]

FloatArray = NDArray[np.float64]

LOCALISABLE = 25.0
"""Noncentrality at which a 1-dof test at 0.1% has 95% power (24.4, rounded up)."""


def noncentrality(
    change: FloatArray,
    nuisance: FloatArray,
    covariance: FloatArray | float,
) -> float:
    """Noncentrality of the GLS test of ``change`` against ``nuisance`` columns.

    Parameters
    ----------
    change : (n,) the true change of the CV's output (CV units).
    nuisance : (n, m) columns of unknown size the change must be told apart from.
    covariance : (n, n) noise covariance (CV units squared), or a white-noise variance.

    Returns
    -------
    float
        ``lambda`` (dimensionless): the squared signal-to-noise ratio of the change
        after the nuisance is projected out; the mean of the squared z statistic of
        the GLS test of the change's amplitude (known noise) is ``1 + lambda``.
    """
    if np.ndim(covariance) == 0:
        scale = 1.0 / np.sqrt(float(covariance))

        def whiten(x: FloatArray) -> FloatArray:
            return x * scale

    else:
        factor = linalg.cholesky(np.asarray(covariance), lower=True)

        def whiten(x: FloatArray) -> FloatArray:
            out: FloatArray = linalg.solve_triangular(factor, x, lower=True)
            return out

    c = whiten(change)
    q, _ = np.linalg.qr(whiten(nuisance))
    rest = c - q @ (q.T @ c)
    return float(rest @ rest)


def true_changes(window: Any, plant: Any, truth: Sequence[str]) -> dict[str, FloatArray]:
    """The change of each true element's output on ``window``'s MVs (CV units).

    ``plant`` is the drawn plant's model matrix: its element output minus the model's,
    both driven from the window's initial state, noise-free.
    """
    from sim.lti import simulate_elements
    from sim.model import element_index

    plant_out = simulate_elements(plant, window.du, window.initial_state)
    out: dict[str, FloatArray] = {}
    for name in truth:
        j, i = element_index(name)
        out[name] = plant_out[:, j, i] - window.element_outputs[:, j, i]
    return out


def localisability(
    window: Any, scenario: Any, changes: Mapping[str, FloatArray]
) -> dict[str, float]:
    """Oracle noncentrality ``lambda`` of each true mismatch in ``window`` (module docstring).

    ``scenario`` is the draw's :class:`sim.scenario.Scenario` (noise levels and
    disturbances), ``changes`` the true elements' output changes (:func:`true_changes`).
    """
    return {
        name: noncentrality(change, *look_alikes(window, scenario, name))
        for name, change in changes.items()
    }


def look_alikes(window: Any, scenario: Any, name: str) -> tuple[FloatArray, FloatArray | float]:
    """What the oracle must tell a change of element ``name`` from, and the noise.

    Returns the nuisance columns (a level, the row's known-onset steps and ramps, the
    first-order changes of the row's other elements; CV units per unit change) and
    the noise covariance of the row (CV units squared: white measurement noise plus
    the row's random walks; a scalar variance when there are none).
    """
    from plugins.sensitivity import DEFAULTS as SENSITIVITY_DEFAULTS
    from plugins.sensitivity import element_sensitivities
    from sim.model import CV_NAMES, element_index

    model = window.model
    j, i = element_index(name)
    t_h = window.t_h
    n = len(t_h)
    cols: list[FloatArray] = [np.ones((n, 1))]
    covariance: FloatArray | float = max(float(scenario.noise_std()[j]) ** 2, 1e-300)
    for dist in scenario.disturbances:
        if CV_NAMES.index(dist.cv) != j:
            continue
        if dist.kind == "random_walk":
            since = np.clip(t_h - dist.at_h, 0.0, None)
            if np.ndim(covariance) == 0:
                covariance = float(covariance) * np.eye(n)
            covariance = covariance + dist.size**2 * np.minimum.outer(since, since)
        else:  # a step or a ramp of unknown size, at its known onset
            cols.append(dist.unit_shape(t_h)[:, None])
    for other in range(len(model.mv_names)):
        if other == i:
            continue
        sibling = f"g{j + 1}{other + 1}"
        pole = model[sibling].a >= SENSITIVITY_DEFAULTS["near_integrator_pole"]
        sens = element_sensitivities(
            model, sibling, window.du, pole=pole, delay=True, zero_delay=True
        )
        cols.extend(c[:, None] for c in sens.values() if np.ptp(c) > 0)
    return np.hstack(cols), covariance
