"""The updaters' prefilter: a residual and its Jacobian through the inverse noise model.

Shared by :mod:`plugins.row_fit` (which whitens with it) and :mod:`plugins.noise_model`
(which chooses the filter), so that neither imports the other's module.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import signal

__all__ = ["apply_prefilter"]

FloatArray = NDArray[np.float64]


def apply_prefilter(
    prefilter: tuple[FloatArray, FloatArray], z: FloatArray, drop: int
) -> FloatArray:
    """``z`` (N, ...) through the filter ``b(q)/a(q)`` (the inverse noise model) along
    axis 0; the first ``drop`` samples go. Backs :meth:`plugins.row_fit.RowFit.whiten`.
    """
    b, a = prefilter
    if len(b) == 1 and len(a) == 1:
        return z[drop:] * b[0]
    zt = np.ascontiguousarray(z.T)  # filter along the contiguous axis
    # The FIR part through lfilter's compiled recursion (a denominator of length two;
    # with one, scipy convolves each column in a Python loop).
    out = signal.lfilter(b, [1.0, 0.0], zt)[..., drop:]
    if len(a) > 1:
        out = signal.lfilter([1.0], a, out)
    return np.asarray(out.T, dtype=np.float64)
