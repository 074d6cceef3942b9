"""Shared statistics of the correlation detectors: lagged correlation and its bound.

The output-error fits of the paper's partialling are in :mod:`plugins.oe_fit`.

Conventions (both correlation detectors use them):

* **Lagged correlation.** ``rho_xy(k) = sum_t (x_t - xbar)(y_{t-k} - ybar) / (N s_x s_y)``
  over the overlap, ``s`` the (1/N) standard deviations: the biased, mean-removed
  estimator of MATLAB's ``crosscorr``. A positive lag ``k`` means ``y`` leads ``x`` by
  ``k`` samples; the detectors put the MV side in ``y`` and the residual in ``x``.
* **Bound** (Bartlett's formula for two independent stationary series, Box and
  Jenkins). Under ``H0`` (``x`` independent of ``y``)
  ``Var rho(k) = (N - |k|) / N^2 * sum_{|m| <= M} w_m r_x(m) r_y(m)``, ``r`` the sample
  autocorrelations, ``w_m = 1 - |m| / (M + 1)`` the Bartlett taper and ``M = N // 2``
  by default. The taper makes the sum a spectral density at frequency zero, so it is
  never negative; ``M = N // 2`` keeps slowly decaying (step-like) autocorrelations in
  the sum. ``1 / Var`` is an effective number of independent pairs ``n_eff``, and the
  bound is the exact critical value of a correlation of ``n_eff`` pairs,
  ``t / sqrt(t^2 + n_eff - 2)`` (Student's ``t`` at the test's level): ``z sqrt(Var)``
  on long windows, but never above 1 on short or smooth ones, where ``z sqrt(Var)``
  can exceed 1 and no correlation could count. With a white ``x`` or ``y`` it is about
  the naive ``z / sqrt(N)``, which autocorrelated pairs exceed far more often than
  the level says (``tests/test_correlation_stats.py``).
* **Partialled columns** (``partialled``): a partial correlation after least squares
  on ``p`` columns has the null distribution of a plain one with ``p`` fewer pairs
  (Fisher), so ``p`` comes off the effective pairs: ``n_eff - 2 - p`` degrees of
  freedom. It matters on short, smooth windows where ``n_eff`` is a few tens.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal, stats

from monitor.plugin_options import number
from monitor.types import Curve, ElementVerdict

__all__ = [
    "Z99", "autocorrelation", "bartlett_bound", "correlation_verdict",
    "insufficient_verdict", "is_negligible", "lag_range", "lagged_correlation", "lowpass",
    "orthonormal_basis", "partial_out", "random_phases",
    "ridge_solve", "surrogate_bound", "unique_fraction", "whitening_filter",
]  # fmt: skip

FloatArray = NDArray[np.float64]

Z99 = 2.5758293035489004
"""Two-sided 99 % quantile of the standard normal."""

NEGLIGIBLE = 1e-9
"""A residual whose rms is below this fraction of its CV's level is numerically zero."""


def _centred(x: FloatArray) -> FloatArray:
    x = np.asarray(x, dtype=np.float64)
    out: FloatArray = x - x.mean()
    return out


def lagged_correlation(x: FloatArray, y: FloatArray, lags: Sequence[int]) -> FloatArray:
    """Sample correlation of ``x(t)`` with ``y(t - k)`` for each ``k`` in ``lags``.

    Parameters
    ----------
    x, y : (N,) signals (any units; means are removed).
    lags : lags ``k`` in samples, ``|k| < N``; ``k > 0``: ``y`` leads ``x``.

    Returns
    -------
    (len(lags),) correlations, dimensionless; 0 where either signal is constant.
    """
    xc, yc = _centred(x), _centred(y)
    n = len(xc)
    denom = float(np.sqrt(np.dot(xc, xc) * np.dot(yc, yc)))
    k = np.asarray(lags, dtype=int)
    if denom == 0.0:
        return np.zeros(len(k))
    full = signal.correlate(xc, yc, mode="full", method="fft")  # index n - 1 + k: lag k
    out: FloatArray = full[n - 1 + k] / denom
    return out


def autocorrelation(x: FloatArray, max_lag: int) -> FloatArray:
    """Biased sample autocorrelation ``r_x(0..max_lag)`` of ``x`` (mean removed)."""
    xc = _centred(x)
    n = len(xc)
    m = min(max_lag, n - 1)
    c0 = float(np.dot(xc, xc))
    if c0 == 0.0:
        out = np.zeros(m + 1)
        out[0] = 1.0
        return out
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    spec = np.fft.rfft(xc, nfft)
    acov = np.fft.irfft(spec * np.conj(spec), nfft)[: m + 1]
    r: FloatArray = acov / c0
    return r


def bartlett_bound(
    x: FloatArray,
    y: FloatArray,
    lags: Sequence[int],
    *,
    max_lag: int | None = None,
    z: float = Z99,
    partialled: int = 0,
) -> FloatArray:
    """(len(lags),) ``H0`` bounds on ``|rho_xy(k)|`` (Bartlett; module docstring), below 1.

    ``x, y`` as in :func:`lagged_correlation`; ``max_lag`` is ``M`` in samples (default
    ``N // 2``); ``z`` the normal quantile of the test (default 99 % two-sided).
    Bartlett's variance gives an effective sample size ``n_eff = 1 / Var``; the bound
    is the exact small-sample critical value of a correlation from ``n_eff`` independent
    pairs, ``t / sqrt(t^2 + n_eff - 2)`` with ``t`` Student's quantile on ``n_eff - 2``
    degrees of freedom: ``z / sqrt(n_eff)`` for long windows, and never above 1 (a
    window of one smooth step, ``n_eff`` near 2, gets a bound near 1, not 3).
    ``partialled``: columns partialled out of both series by least squares, taken off
    the degrees of freedom (module docstring).
    """
    n = len(x)
    m = min(n // 2 if max_lag is None else max_lag, n - 1)
    rx, ry = autocorrelation(x, m), autocorrelation(y, m)
    w = 1.0 - np.arange(m + 1) / (m + 1.0)
    prod = w * rx * ry
    s = float(prod[0] + 2.0 * prod[1:].sum())
    k = np.abs(np.asarray(lags, dtype=np.float64))
    var = np.maximum(s, 1e-300) * (n - k) / n**2
    dof = 1.0 / var - 2.0 - partialled
    level = 2.0 * float(stats.norm.sf(z))
    out = np.ones(len(k))
    ok = dof >= 1.0
    t = stats.t.isf(level / 2.0, dof[ok])
    out[ok] = t / np.sqrt(t**2 + dof[ok])
    result: FloatArray = out
    return result


def whitening_filter(u: FloatArray, order: int) -> FloatArray:
    """``[1, -a_1, ..., -a_p]``: the least-squares AR(``order``) whitening filter of ``u``."""
    uc = u - u.mean()
    n = len(uc)
    lagged = np.zeros((n, order))
    for p in range(1, order + 1):
        lagged[p:, p - 1] = uc[: n - p]
    gram = lagged.T @ lagged
    gram[np.diag_indices_from(gram)] += 1e-10 * max(float(np.trace(gram)), 1e-300)
    a = np.linalg.solve(gram, lagged.T @ uc)
    out: FloatArray = np.concatenate([[1.0], -a])
    return out


def lowpass(x: FloatArray, time_constant_h: float, sample_time_h: float) -> FloatArray:
    """Unit-gain first-order low-pass along axis 0, zero initial state (0: no filter).

    ``x_f[n] = p x_f[n-1] + (1 - p) x[n]`` with ``p = exp(-T / tau)``.
    """
    x = np.asarray(x, dtype=np.float64)
    if time_constant_h <= 0.0:
        return x
    p = float(np.exp(-sample_time_h / time_constant_h))
    out: FloatArray = signal.lfilter([1.0 - p], [1.0, -p], x, axis=0)
    return out


def partial_out(y: FloatArray, regressors: FloatArray | None) -> FloatArray:
    """``y`` minus its least-squares fit on a constant and the columns of ``regressors``.

    Columns are scaled to unit norm and all-zero columns dropped; the normal equations
    carry a ``1e-10`` relative ridge, so exactly collinear columns do no harm.
    """
    y = np.asarray(y, dtype=np.float64)
    if regressors is None or regressors.size == 0:
        return _centred(y)
    z = np.column_stack([np.ones(len(y)), regressors])
    norm = np.linalg.norm(z, axis=0)
    keep = norm > 0.0
    z = z[:, keep] / norm[keep]
    out: FloatArray = y - z @ ridge_solve(z, y)
    return out


def unique_fraction(resid: FloatArray, full: FloatArray) -> float:
    """``var(resid) / var(full)``: the share of a side left after partialling (0 if
    ``full`` is constant)."""
    total = float(np.var(full))
    return float(np.var(resid) / total) if total > 0 else 0.0


def is_negligible(e: FloatArray, level: float) -> bool:
    """Whether residual ``e`` is numerically zero next to a CV of magnitude ``level``."""
    rms = float(np.sqrt(np.mean(np.square(e)))) if len(e) else 0.0
    return rms <= NEGLIGIBLE * max(abs(level), 1e-300)


def correlation_verdict(
    x: FloatArray,
    y: FloatArray,
    lags: Sequence[int],
    threshold: float,
    *,
    bartlett_max_lag: int | None = None,
    details: Mapping[str, Any] | None = None,
    null_bound: float | None = None,
    level: float = 0.99,
    partialled: int = 0,
) -> ElementVerdict:
    """Score, bound and verdict of one element from its residual side ``x`` and MV side ``y``.

    ``score`` is the largest ``|rho_xy(k)|`` over ``lags``, ``bound`` the Bartlett bound
    at ``level`` (two-sided) at that lag, or ``null_bound`` (one value for all lags, a
    bound on the largest correlation, e.g. :func:`surrogate_bound`); "mismatch" when the
    score exceeds both ``threshold`` and ``bound``, "ok" when not and the bound is below
    the threshold (the window could have shown a material correlation), else
    "inconclusive".
    """
    values = lagged_correlation(x, y, lags)
    if null_bound is None:
        z = float(stats.norm.isf((1.0 - level) / 2.0))
        bound = bartlett_bound(x, y, lags, max_lag=bartlett_max_lag, z=z, partialled=partialled)
    else:
        bound = np.full(len(values), min(null_bound, 1.0))
    at = int(np.argmax(np.abs(values)))
    score, b = float(abs(values[at])), float(bound[at])
    flagged = score > threshold and score > b
    curve = Curve(list(lags), values.tolist(), bound.tolist())
    # "ok" only when a correlation at the threshold would have been significant.
    verdict = "mismatch" if flagged else ("ok" if b < threshold else "inconclusive")
    extra = {**dict(details or {}), "significant_immaterial": bool(b < score <= threshold)}
    return ElementVerdict(verdict, score, b, threshold, int(lags[at]), curve, extra)


def insufficient_verdict(threshold: float, reason: str) -> ElementVerdict:
    """The verdict of an element that cannot be judged on this window."""
    return ElementVerdict(
        "insufficient_excitation", None, None, threshold, details={"reason": reason}
    )


def lag_range(value: Any) -> tuple[int, int]:
    """A check for ``[first, last]`` causal lags, ``1 <= first <= last`` (samples)."""
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise TypeError(f"expected [first, last], got {value!r}")
    first, last = (number(1, integer=True)(v) for v in value)
    if not first <= last:
        raise ValueError(f"need 1 <= first <= last (lag 0 is feedback), got {value!r}")
    return first, last


def ridge_solve(phi: FloatArray, y: FloatArray, ridge: float = 1e-10) -> FloatArray:
    """Least squares by the normal equations with a tiny ridge (no tall LAPACK call)."""
    gram = phi.T @ phi
    gram[np.diag_indices_from(gram)] += ridge * max(float(np.trace(gram)), 1e-300)
    out: FloatArray = np.asarray(np.linalg.solve(gram, phi.T @ y), dtype=np.float64)
    return out


def orthonormal_basis(columns: FloatArray | None, n: int) -> FloatArray:
    """(n, q) orthonormal basis of a constant and ``columns`` (rank-revealing QR)."""
    z = np.ones((n, 1)) if columns is None else np.column_stack([np.ones(n), columns])
    norm = np.linalg.norm(z, axis=0)
    z = z[:, norm > 0.0] / norm[norm > 0.0]
    q, r = np.linalg.qr(z)
    d = np.abs(np.diag(r))
    out: FloatArray = q[:, d > 1e-8 * max(float(d.max()), 1e-300)]
    return out


def random_phases(n: int, draws: int, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """``cos`` and ``sin`` of (draws, n // 2 + 1) uniform random phases, for
    :func:`surrogate_bound` (the Nyquist term of an even ``n`` is real)."""
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(draws, n // 2 + 1))
    if n % 2 == 0:
        phases[:, -1] = np.round(phases[:, -1] / np.pi) * np.pi
    return np.cos(phases), np.sin(phases)


def surrogate_bound(
    noise: FloatArray,
    y: FloatArray,
    lags: Sequence[int],
    basis: FloatArray,
    phases: tuple[FloatArray, FloatArray],
    *,
    level: float = 0.999,
) -> float:
    """``level`` quantile of ``max_k |rho|`` between ``y`` and phase-randomised copies of ``noise``.

    Parameters
    ----------
    noise : (N,) the series whose periodogram the copies keep (residual side).
    y : (N,) the MV side, already partialled.
    lags : lags ``k`` in samples (as :func:`lagged_correlation`).
    basis : (N, q) orthonormal columns projected off every copy, as the residual side
        was (:func:`orthonormal_basis`; include the constant).
    phases : ``cos`` and ``sin`` of (draws, N // 2 + 1) independent uniform phases, one
        row per copy (:func:`random_phases`; shareable between calls).
    level : the quantile returned.

    Each copy ``s`` has ``noise``'s periodogram and independent uniform phases (the
    surrogate test of Ebisuzaki 1997 for correlations of serially correlated series).
    Nothing is simulated in the time domain: ``s`` enters only through inner products
    with fixed vectors, which Parseval's relation evaluates on the random phases, and
    ``|s|`` is the same for every copy; frequencies where the fixed vectors have no
    energy (the tail above the last bin holding ``1e-9`` of a column's) are skipped.
    """
    n = len(noise)
    yc = _centred(y)
    k = np.asarray(lags, dtype=int)
    shifted = np.zeros((n, len(k)))
    for c, lag in enumerate(k):  # y(t - k) over the overlap, zero outside
        if lag >= 0:
            shifted[lag:, c] = yc[: n - lag]
        else:
            shifted[:lag, c] = yc[-lag:]
    projected = shifted - basis @ (basis.T @ shifted)  # numerator: s' P y_k
    u, sv, vt = np.linalg.svd(projected, full_matrices=False)
    keep = sv > 1e-4 * max(float(sv[0]), 1e-300) if sv.size else sv > 0
    fixed = np.column_stack([u[:, keep], basis])
    spec = np.fft.rfft(_centred(noise))
    amp = np.abs(spec)
    amp[0] = 0.0
    weight = np.full(len(amp), 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    m = np.fft.rfft(fixed, axis=0) * (weight * amp / n)[:, None]
    power = np.abs(m) ** 2
    big = np.flatnonzero(np.any(power > 1e-9 * power.sum(axis=0).clip(1e-300), axis=1))
    cut = int(big[-1]) + 1 if big.size else 1
    cos, sin = phases
    inner = cos[:, :cut] @ m.real[:cut] + sin[:, :cut] @ m.imag[:cut]  # s' fixed, per copy
    r = int(np.count_nonzero(keep))
    num = inner[:, :r] @ (sv[keep, None] * vt[keep])
    norm2 = float(weight @ amp**2) / n - np.einsum("ij,ij->i", inner[:, r:], inner[:, r:])
    peak = np.max(np.abs(num), axis=1) / np.sqrt(np.maximum(norm2, 1e-300) * float(yc @ yc))
    return float(np.quantile(peak, level))
