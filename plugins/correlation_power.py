""" "ok" only with power, for correlation tests that refit their partialling.

An element is "ok" only when the window could have shown a material mismatch of it.
For ``cross_correlation`` and the ``"oe"`` partialling of ``partial_correlation`` this
is checked by running the detector's own test again with a material gain error of the
element added to the residual: :func:`material_error` is that error's effect on the
residual (CV units), :func:`powered` keeps the "ok" only if the test then flags the
element, and otherwise makes it "inconclusive" with the reason. The ``"model"``
partialling has a closed form for the same question (:func:`plugins.model_partialling.with_power`).

Material: :mod:`plugins.materiality`, as in ``sensitivity`` and the randomized benchmark.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from monitor.types import ElementVerdict
from monitor.window import Window
from plugins.materiality import material_gain_error, rms

__all__ = ["material_error", "powered"]

FloatArray = NDArray[np.float64]


def material_error(window: Window, j: int, i: int) -> FloatArray:
    """(N,) residual change of a material gain error of element ``(j, i)``, CV units.

    Parameters
    ----------
    window : the analysis window; its ``element_outputs[:, j, i]`` is the element's
        open-loop contribution to CV ``j`` for the measured MV ``i`` (CV units).
    j, i : CV and MV index of the element.
    """
    x = window.element_outputs[:, j, i]
    out: FloatArray = material_gain_error(rms(x), rms(window.yhat[:, j] - window.yhat[0, j])) * x
    return out


def powered(verdict: ElementVerdict, with_error: ElementVerdict) -> ElementVerdict:
    """``verdict``, except that an "ok" whose test would not flag ``with_error`` (the
    same test with a material gain error added) becomes "inconclusive"."""
    if verdict.verdict != "ok":
        return verdict
    details = {**dict(verdict.details), "material_score": with_error.score}
    if with_error.verdict == "mismatch":
        return replace(verdict, details=details)
    score = with_error.score if with_error.score is not None else float("nan")
    reason = f"a material gain error would not have been flagged (score {score:.2f})"
    return replace(verdict, verdict="inconclusive", details={**details, "reason": reason})
