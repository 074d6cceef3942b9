"""Dense least squares for the detector and the updaters: the one module that solves them.

Two entry points over the same column-scaled problem: :func:`ols` (a Householder QR,
with the classical covariance, for the detector's tests) and :func:`lsq` (the normal
equations, for the updaters' Gauss-Newton steps). LAPACK's SVD-based ``lstsq`` is
avoided: with a threaded BLAS on a busy 2-core machine it runs up to a hundred times
slower than either.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import linalg

__all__ = ["lsq", "ols"]

FloatArray = NDArray[np.float64]


def _column_norms(X: FloatArray) -> FloatArray:
    return np.sqrt(np.einsum("ij,ij->j", X, X))


def ols(e: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least squares ``min |X b - e|`` with the classical covariance ``s^2 (X'X)^+``.

    Parameters
    ----------
    e : (n,) data.
    X : (n, p) columns; a column of zeros (a level a filter annihilates) gets a zero
        coefficient and zero variance, as the pseudo-inverse gives it.

    Returns
    -------
    coef : (p,) coefficients.
    cov : (p, p) ``s^2 (X'X)^+`` with ``s^2 = rss / max(n - p, 1)``.
    """
    n, p = X.shape
    d = _column_norms(X)
    keep = np.flatnonzero(d > 0)
    coef, cov = np.zeros(p), np.zeros((p, p))
    if len(keep):
        # One Householder QR of [X e]: its R holds R_X and Q'e (geqrf, no Q formed).
        k = len(keep)
        R = linalg.qr(np.column_stack([X[:, keep] / d[keep], e]), mode="r", check_finite=False)[0][
            : k + 1, : k + 1
        ]
        b = linalg.solve_triangular(R[:k, :k], R[:k, k], check_finite=False)
        coef[keep] = b / d[keep]
        resid = e - X @ coef
        s2 = float(resid @ resid) / max(n - p, 1)
        Rinv = linalg.solve_triangular(R[:k, :k], np.eye(k), check_finite=False)
        Rinv /= d[keep][:, None]
        cov[np.ix_(keep, keep)] = (Rinv @ Rinv.T) * s2
    return coef, cov


def lsq(X: FloatArray, Y: FloatArray) -> FloatArray:
    """Least squares ``min |X b - Y|`` by the column-scaled normal equations.

    For the small, well-posed problems of the updaters (a few to a dozen columns).
    """
    d = _column_norms(X)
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
