"""When an element's error is material: its effect on the prediction the controller uses.

An error is material when it changes the element's contribution to its CV's
open-loop prediction by more than :data:`MATERIALITY` times the larger of that
contribution's rms and :data:`MOVEMENT_FRACTION` times the rms of the CV's predicted
movement, so a large relative error of a negligible contribution (an element whose
MV barely moves) is not material. The ``partial_correlation`` and
``cross_correlation`` power rules ("ok" only if a material error would have shown)
use it, and the ``sensitivity`` detector's defaults (``threshold``,
``movement_fraction``) are these constants.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "MATERIALITY",
    "MOVEMENT_FRACTION",
    "material_gain_error",
    "materiality_scale",
    "measured_against",
    "rms",
]

FloatArray = NDArray[np.float64]

MATERIALITY = 0.1
"""Relative change of the element's contribution (over the scale) that is material."""
MOVEMENT_FRACTION = 0.1
"""Share of the CV's predicted rms movement that floors the scale."""


def rms(x: FloatArray) -> float:
    """Root mean square of ``x`` over all its entries (``x``'s units)."""
    return float(np.sqrt(np.mean(np.square(x))))


def measured_against(contribution_rms: float, reference: float) -> float:
    """The scale an element's output change is measured against (CV units): the larger
    of its contribution's rms and ``reference``, the floor set by the CV's movement."""
    return max(contribution_rms, reference, 1e-300)


def materiality_scale(contribution_rms: float, movement_rms: float) -> float:
    """What an element's output change is measured against (CV units).

    Parameters
    ----------
    contribution_rms : rms of the element's contribution to its CV's prediction (CV units).
    movement_rms : rms of the CV's predicted movement over the window (CV units).
    """
    return measured_against(contribution_rms, MOVEMENT_FRACTION * movement_rms)


def material_gain_error(contribution_rms: float, movement_rms: float) -> float:
    """The relative gain error (``k_true / k - 1``, dimensionless) that is just material.

    Arguments as :func:`materiality_scale`; a gain error scales the contribution, so
    it is :data:`MATERIALITY` times the scale over the contribution's rms.
    """
    scale = materiality_scale(contribution_rms, movement_rms)
    return MATERIALITY * scale / max(contribution_rms, 1e-300)
