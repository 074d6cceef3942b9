"""The disturbance model of one CV row's regression: random walk, AR(2), level, drift.

Used by :mod:`plugins.row_regression`. The noise is white measurement noise plus a
random-walk disturbance (the ARIMA(0,1,1) a drifting plant gives), with an AR
correction on top; the deterministic part is a level and, when the data want it, a
straight-line drift. Each model is a monic, minimum-phase whitening filter, so the
Gaussian likelihoods of whitened regressions compare directly across models.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import fft, linalg, signal

from plugins.least_squares import fit_ols, ols

__all__ = [
    "THETA_GRID",
    "CachedFilter",
    "ShiftedCorrelator",
    "best_column",
    "best_shifted_column",
    "compose",
    "fit_ar",
    "fit_drift",
    "late_ramps",
    "loglik",
    "noise_filter",
    "nuisance_columns",
    "ols",
    "onset_drift_columns",
]

FloatArray = NDArray[np.float64]
Filter = Callable[[FloatArray], FloatArray]

THETA_GRID = (0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995, 1.0)
"""MA coefficients tried for the drift model; 1.0 is "no drift"."""


def loglik(rss: float, n: int) -> float:
    """Concentrated Gaussian log-likelihood of a fit with residual sum of squares ``rss``."""
    return -0.5 * n * float(np.log(max(rss, 1e-300) / n))


def _drift_filter(theta: float) -> Filter:
    """Innovations filter ``(1 - q^-1) / (1 - theta q^-1)`` of ARIMA(0,1,1) noise."""
    if theta >= 1.0:
        return lambda x: x[1:]  # no drift: the data as they are (first sample dropped)

    def whiten(x: FloatArray) -> FloatArray:
        z = np.ascontiguousarray((x - x[0]).T)  # filter along the contiguous axis
        out: FloatArray = signal.lfilter([1.0, -1.0], [1.0, -theta], z)[..., 1:].T
        return out

    return whiten


def fit_drift(e: FloatArray, X: FloatArray) -> tuple[float, Filter]:
    """Drift model of ``e`` given regressors ``X``: ``theta`` by concentrated likelihood."""
    best_theta, best_ll = 1.0, -np.inf
    data = np.column_stack([e, X])  # filtered together: one pass per theta
    for theta in THETA_GRID:
        f = _drift_filter(theta)
        filtered = f(data)
        ew, Xw = filtered[:, 0], filtered[:, 1:]
        ll = loglik(fit_ols(ew, Xw).rss, len(ew))
        if ll > best_ll:
            best_theta, best_ll = theta, ll
    return best_theta, _drift_filter(best_theta)


def _ar_filter(resid: FloatArray, order: int) -> tuple[FloatArray, Filter]:
    """AR(order) Yule-Walker fit of ``resid`` (statsmodels) and its whitening filter."""
    from statsmodels.regression.linear_model import yule_walker

    if order <= 0:
        return np.zeros(0), lambda x: x
    phi = yule_walker(resid, order=order, method="mle", result_object=True).rho
    roots = np.roots(np.concatenate([[1.0], -np.asarray(phi, dtype=float)]))
    big = np.abs(roots) > 0.999
    roots[big] = roots[big] / np.abs(roots[big]) * 0.999
    a = np.real(np.poly(roots))

    def whiten(x: FloatArray) -> FloatArray:
        n = len(x)  # the FIR filter a(q) on whole samples: lfilter(a, [1], x)[order:]
        out: FloatArray = a[0] * x[order:]
        for lag in range(1, order + 1):
            out = out + a[lag] * x[order - lag : n - lag]
        return out

    return -a[1:], whiten


def fit_ar(
    e: FloatArray, X: FloatArray, order: int, iterations: int = 8
) -> tuple[FloatArray, Filter]:
    """Iterated Cochrane-Orcutt AR(order) noise model of the regression of ``e`` on ``X``."""
    coef, _ = ols(e, X)
    phi, whiten = _ar_filter(e - X @ coef, order)
    for _ in range(iterations):
        coef, _ = ols(whiten(e), whiten(X))
        new_phi, new_whiten = _ar_filter(e - X @ coef, order)
        settled = bool(np.allclose(new_phi, phi, atol=1e-4))
        phi, whiten = new_phi, new_whiten
        if settled:
            break
    return phi, whiten


def nuisance_columns(n: int, trend: bool) -> FloatArray:
    """The deterministic part of the disturbance model: a level and, if wanted, a drift.

    The drift column is a straight line over the window (a ramp disturbance); after
    the random-walk filter it is a constant, so ramps and random walks with drift
    are both covered.
    """
    cols = [np.ones(n)]
    if trend:
        cols.append(np.arange(n, dtype=np.float64) / max(n - 1, 1))
    return np.column_stack(cols)


class CachedFilter:
    """A whitening filter that filters each of a fixed set of arrays once.

    The row's design columns (each block's sensitivities, the nuisance columns, the
    residual) are whitened by every fit under a noise model; this filters them once
    and passes anything else (columns rebuilt at shifted parameters) through.
    """

    def __init__(self, whiten: Filter, arrays: list[FloatArray]) -> None:
        self._whiten = whiten
        self._arrays = {id(a): a for a in arrays}
        self._done: dict[int, FloatArray] = {}

    def keep(self, *arrays: FloatArray) -> None:
        """Add ``arrays`` to the set filtered once."""
        self._arrays.update((id(a), a) for a in arrays)

    def __call__(self, x: FloatArray) -> FloatArray:
        key = id(x)
        if self._arrays.get(key) is not x:
            return self._whiten(x)
        if key not in self._done:
            self._done[key] = self._whiten(x)
        return self._done[key]


def noise_filter(theta: float, ar: FloatArray) -> Filter:
    """The whitening filter of a row's noise model in one pass: the AR part ``a(q) = 1 -
    ar_1 q^-1 - ...`` after the random walk's ``(1 - q^-1) / (1 - theta q^-1)``, the
    first ``1 + len(ar)`` samples dropped (as ``compose(ar_filter, drift_filter)``:
    the same numbers up to rounding, one ``lfilter`` instead of a filter and a sum of
    shifted copies)."""
    a = np.concatenate([[1.0], -np.asarray(ar, dtype=np.float64)])
    skip = len(a)
    if theta >= 1.0:  # no drift: the FIR part alone, after the first sample

        def fir(x: FloatArray) -> FloatArray:
            n = len(x)  # lfilter(a, [1], x)[skip:] as a sum of shifted copies
            out: FloatArray = a[0] * x[skip:]
            for lag in range(1, skip):
                out = out + a[lag] * x[skip - lag : n - lag]
            return out

        return fir
    b = np.convolve([1.0, -1.0], a)

    def whiten(x: FloatArray) -> FloatArray:
        z = np.ascontiguousarray((x - x[0]).T)  # filter along the contiguous axis
        out: FloatArray = signal.lfilter(b, [1.0, -theta], z)[..., skip:].T
        return out

    return whiten


def compose(outer: Filter, inner: Filter) -> Filter:
    """The filter ``outer(inner(x))``."""

    def whiten(x: FloatArray) -> FloatArray:
        return outer(inner(x))

    return whiten


ONSET_GRID = tuple(float(f) for f in np.arange(0.02, 0.95, 0.005))
"""Onset times tried for a drift that starts inside the window (fractions of it)."""


def onset_drift_columns(e: FloatArray, whiten: Filter | None = None) -> tuple[FloatArray, float]:
    """A level and a ramp that starts inside the window, its onset fitted to ``e``.

    A disturbance that begins to drift mid-window (a ramp from some time on) is
    neither a level nor a straight line over the whole window. Its onset (a fraction
    of the window, from :data:`ONSET_GRID`) is the least-squares one for ``e`` alone,
    all onsets at once after projecting out the level: an onset fitted together with
    the elements' columns would suit the models with elements and handicap the model
    without them, which then lost to chance element shifts under a late ramp. With
    ``whiten`` (a noise model's filter) the onset is the generalised least-squares
    one, the maximum-likelihood onset under that noise model: the model without
    elements is then judged at its best under the likelihood the choice between
    models compares (a raw-data onset suits white noise only). Returns the two
    columns and the onset.
    """
    n = len(e)
    ramps = late_ramps(n, ONSET_GRID)
    f = whiten or (lambda x: x)
    best = best_column(f(e), f(ramps), f(np.ones((n, 1))))
    return np.column_stack([np.ones(n), ramps[:, best]]), ONSET_GRID[best]


@lru_cache(maxsize=16)
def late_ramps(n: int, onsets: tuple[float, ...]) -> FloatArray:
    """(n, len(onsets)) ramps of unit slope per window, each from one of ``onsets``
    (fractions of the window) on, zero before (read-only: shared by every row of
    every window of ``n`` samples)."""
    t = np.arange(n, dtype=np.float64) / max(n - 1, 1)
    ramps = np.maximum(t[:, None] - np.asarray(onsets)[None, :], 0.0)
    ramps.flags.writeable = False
    return ramps


def best_column(y: FloatArray, candidates: FloatArray, basis: FloatArray) -> int:
    """Index of the column of ``candidates`` that, added to ``basis``, fits ``y`` best.

    Least squares for every candidate at once: after projecting ``basis`` out of
    ``y`` and of each candidate, the candidate explaining most of the rest wins.
    Pass whitened arrays for the generalised least-squares choice.
    """
    q, _ = np.linalg.qr(basis)
    rest = y - q @ (q.T @ y)
    # The candidates' parts outside the basis, from products with q alone (no
    # (n, candidates) projection formed): their dots with the rest and their norms.
    proj = q.T @ candidates
    along = candidates.T @ rest - proj.T @ (q.T @ rest)
    left = np.einsum("ij,ij->j", candidates, candidates) - np.einsum("ij,ij->j", proj, proj)
    gain = along**2 / np.maximum(left, 1e-300)
    return int(np.argmax(gain))


def best_shifted_column(
    y: FloatArray, first: FloatArray, shifts: NDArray[np.int_], basis: FloatArray
) -> int:
    """:func:`best_column` for candidates that are ``first`` delayed by ``shifts``
    samples (zero-filled): what a time-invariant whitening filter makes of steps at
    successive onsets, given ``first``, the filtered step at the earliest onset.

    The same choice as :func:`best_column` on the (n, len(shifts)) matrix, from
    correlations computed by FFT: ``O(n log n)`` per basis column instead of ``O(n)``
    per candidate, so every sample can be tried as a step's onset.
    """
    c = ShiftedCorrelator(first, shifts)
    return c.best(c.dots(y[:, None])[:, 0], y, basis, c.dots(basis))


class ShiftedCorrelator:
    """Correlations of arrays with ``first`` delayed by each of ``shifts`` samples.

    The spectrum of ``first`` is computed once, so a search that tries many bases
    (every hypothesis given a step) pays one FFT per new column; :meth:`best` is
    :func:`best_shifted_column` from correlations already computed.
    """

    def __init__(self, first: FloatArray, shifts: NDArray[np.int_]) -> None:
        m = len(first)
        self._m, self._shifts = m, shifts
        self._size = fft.next_fast_len(2 * m - 1, real=True)
        self._kernel = fft.rfft(first[::-1], self._size)
        self._norms = np.cumsum(first**2)[m - 1 - shifts]
        self._first0 = float(first[0])

    def dots(self, a: FloatArray) -> FloatArray:
        """``a`` (m, k) against each delayed ``first``: (len(shifts), k)."""
        spectrum = fft.rfft(a, self._size, axis=0) * self._kernel[:, None]
        full = fft.irfft(spectrum, self._size, axis=0)  # full[m-1+d] = a[d:] @ first
        out: FloatArray = full[self._m - 1 + self._shifts]
        return out

    def best(self, along_y: FloatArray, y: FloatArray, basis: FloatArray, D: FloatArray) -> int:
        """Index of the best shift given ``y``'s correlations ``along_y`` and ``D``, the
        correlations of ``basis``'s columns.

        A column the whitening annihilated (a level under a random-walk filter) leaves
        the first sample's direction in the span Householder QR gives the basis; it is
        projected out here too (the unit vector at sample 0, correlations known).
        """
        zero = ~np.any(basis, axis=0)
        if np.count_nonzero(zero) > 1 or (np.any(zero) and not zero[0]):
            q, _ = np.linalg.qr(basis)  # a span not of this form: correlate q itself
            Dq = self.dots(q)
        else:
            if zero[0]:
                basis, D = basis.copy(), D.copy()
                basis[0, 0], D[:, 0] = 1.0, np.where(self._shifts == 0, self._first0, 0.0)
            q, r = np.linalg.qr(basis)
            Dq = linalg.solve_triangular(r, D.T, trans="T").T  # the correlations of q
        qy = q.T @ y
        along = along_y - Dq @ qy
        left = self._norms - np.sum(Dq**2, axis=1)
        usable = left > 1e-9 * np.maximum(self._norms, 1e-300)  # not (nearly) in the basis
        gain = np.where(usable, along**2 / np.where(usable, left, 1.0), 0.0)
        return int(np.argmax(gain))
