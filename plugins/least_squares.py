"""Small dense least squares for the element updaters (a few to a dozen columns)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["lsq"]

FloatArray = NDArray[np.float64]


def lsq(X: FloatArray, Y: FloatArray) -> FloatArray:
    """Least squares ``min |X b - Y|`` by the column-scaled normal equations.

    For the small, well-posed problems here (a few to a dozen columns). LAPACK's
    SVD-based ``lstsq`` is avoided: with a threaded BLAS on a busy 2-core machine it
    runs about a hundred times slower than this.
    """
    d = np.sqrt(np.einsum("ij,ij->j", X, X))
    d[d == 0] = 1.0
    Xs = X / d
    G = Xs.T @ Xs
    rhs = Xs.T @ Y
    try:
        b = np.linalg.solve(G + 1e-13 * np.eye(len(d)), rhs)
    except np.linalg.LinAlgError:
        b = np.linalg.pinv(G) @ rhs
    out: FloatArray = b / (d if b.ndim == 1 else d[:, None])
    return out
