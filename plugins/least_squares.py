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
from scipy.linalg import lapack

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
    # One Householder QR of [X e] (LAPACK geqrf, Q never formed) on the column-scaled
    # copy: its R holds R_X and Q'e; R_X^-1 (trtri) gives the coefficients and the
    # covariance. The copy is made in Fortran order once, and scaled in place.
    A = np.empty((n, p + 1), order="F")
    A[:, :p] = X
    A[:, p] = e
    d = _column_norms(A[:, :p])
    keep = d > 0
    k = int(np.count_nonzero(keep))
    if n <= k:  # fewer samples than columns: the minimum-norm solution
        return _pinv_ols(e, X)
    coef, cov = np.zeros(p), np.zeros((p, p))
    if not k:
        return coef, cov
    if k < p:  # zero columns (a level a filter annihilates) left out
        A = np.asfortranarray(np.column_stack([A[:, :p][:, keep], e]))
    dk = d[keep]
    A[:, :k] /= dk
    qr, _, _, _ = lapack.dgeqrf(A, overwrite_a=1)
    Rinv, info = lapack.dtrtri(qr[:k, :k])  # the upper triangle only is read
    if info != 0:  # exactly collinear columns: as the pseudo-inverse has it
        return _pinv_ols(e, X)
    Rinv = np.triu(Rinv)
    b = Rinv @ qr[:k, k]
    coef[keep] = b / dk
    resid = e - X @ coef
    s2 = float(resid @ resid) / max(n - p, 1)
    Rinv /= dk[:, None]
    C = (Rinv @ Rinv.T) * s2
    if k == p:
        cov = C
    else:
        cov[np.ix_(keep, keep)] = C
    return coef, cov


def _pinv_ols(e: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`ols` by the SVD, for fewer samples than columns or collinear columns."""
    coef = np.asarray(np.linalg.lstsq(X, e, rcond=None)[0], dtype=np.float64)
    resid = e - X @ coef
    s2 = float(resid @ resid) / max(len(e) - X.shape[1], 1)
    cov = np.asarray(np.linalg.pinv(X.T @ X) * s2, dtype=np.float64)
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
