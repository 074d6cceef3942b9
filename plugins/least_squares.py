"""Dense least squares for the detector and the updaters: the one module that solves them.

Two entry points over the same column-scaled problem: :func:`ols` / :func:`fit_ols` (a
Householder QR, with the classical covariance and the residual sum of squares, for the
detector's fits and tests) and :func:`lsq` (the normal equations, for the updaters'
Gauss-Newton steps). LAPACK's SVD-based ``lstsq`` is
avoided: with a threaded BLAS on a busy 2-core machine it runs up to a hundred times
slower than either.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

__all__ = ["OLS", "fit_ols", "lsq", "ols"]

FloatArray = NDArray[np.float64]


def _column_norms(X: FloatArray) -> FloatArray:
    return np.sqrt(np.einsum("ij,ij->j", X, X))


@dataclass(frozen=True)
class OLS:
    """A least-squares fit: coefficients, classical covariance, residual sum of squares."""

    coef: FloatArray
    cov: FloatArray
    rss: float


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
    fit = fit_ols(e, X)
    return fit.coef, fit.cov


def fit_ols(e: FloatArray, X: FloatArray | Sequence[FloatArray]) -> OLS:
    """:func:`ols` with the residual sum of squares (from the QR, no residual formed).

    ``X`` may be given as its column blocks (a sequence of (n, p_i) arrays), copied
    once into the factorization's workspace instead of stacked first.
    """
    parts = [X] if isinstance(X, np.ndarray) else list(X)
    n, p = len(e), sum(a.shape[1] for a in parts)
    # One Householder QR of [X e] (LAPACK geqrf, Q never formed) on the column-scaled
    # copy: its R holds R_X, Q'e and the residual's norm; R_X^-1 (trtri) gives the
    # coefficients and the covariance. The copy is made in Fortran order once.
    A = np.empty((n, p + 1), order="F")
    start = 0
    for a in parts:
        A[:, start : start + a.shape[1]] = a
        start += a.shape[1]
    A[:, p] = e
    d = _column_norms(A[:, :p])
    keep = d > 0
    k = int(np.count_nonzero(keep))
    if n <= k:  # fewer samples than columns: the minimum-norm solution
        return _pinv_ols(e, np.hstack(parts))
    coef, cov = np.zeros(p), np.zeros((p, p))
    if not k:
        return OLS(coef, cov, float(e @ e))
    if k < p:  # zero columns (a level a filter annihilates) left out
        A[:, :k] = A[:, :p][:, keep]
        A[:, k] = e
        A = A[:, : k + 1]  # still Fortran-contiguous
    dk = d[keep]
    A[:, :k] /= dk
    qr, _, _, _ = lapack.dgeqrf(A, overwrite_a=1)
    Rinv, info = lapack.dtrtri(qr[:k, :k])  # the upper triangle only is read
    if info != 0:  # exactly collinear columns: as the pseudo-inverse has it
        return _pinv_ols(e, np.hstack(parts))
    Rinv = np.triu(Rinv)
    coef[keep] = (Rinv @ qr[:k, k]) / dk
    rss = float(qr[k, k] ** 2)
    Rinv /= dk[:, None]
    C = (Rinv @ Rinv.T) * (rss / max(n - p, 1))
    if k == p:
        cov = C
    else:
        cov[np.ix_(keep, keep)] = C
    return OLS(coef, cov, rss)


def _pinv_ols(e: FloatArray, X: FloatArray) -> OLS:
    """:func:`fit_ols` by the SVD, for fewer samples than columns or collinear columns."""
    coef = np.asarray(np.linalg.lstsq(X, e, rcond=None)[0], dtype=np.float64)
    resid = e - X @ coef
    rss = float(resid @ resid)
    cov = np.asarray(np.linalg.pinv(X.T @ X) * rss / max(len(e) - X.shape[1], 1))
    return OLS(coef, cov.astype(np.float64), rss)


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
