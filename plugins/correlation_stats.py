"""Shared statistics of the correlation detectors: lagged correlation, its bound, OE fits.

Conventions (pinned; both correlation detectors use them):

* **Lagged correlation.** ``rho_xy(k) = sum_t (x_t - xbar)(y_{t-k} - ybar) / (N s_x s_y)``
  over the overlap, ``s`` the (1/N) standard deviations: the biased, mean-removed
  estimator of MATLAB's ``crosscorr``. A positive lag ``k`` means ``y`` leads ``x`` by
  ``k`` samples; the detectors put the MV side in ``y`` and the residual in ``x``.
* **99 % bound** (Bartlett's formula for two independent stationary series, Box and
  Jenkins): under ``H0`` (``x`` independent of ``y``)
  ``Var rho(k) = (N - |k|) / N^2 * sum_{|m| <= M} w_m r_x(m) r_y(m)``, ``r`` the sample
  autocorrelations, ``w_m = 1 - |m| / (M + 1)`` the Bartlett taper and ``M = N // 2``
  by default. ``1 / Var`` is an effective number of independent pairs ``n_eff``, and
  the bound is the exact critical value of a correlation of ``n_eff`` pairs,
  ``t / sqrt(t^2 + n_eff - 2)`` (Student's ``t`` at 99 %): ``2.576 sqrt(Var)`` on long
  windows, never above 1 on short or smooth ones (the plain ``2.576 sqrt(Var)``
  reached 1.3 on one set-point step, so a 0.99 correlation could never count); with a
  white ``x`` or ``y`` it is about the naive ``2.576 / sqrt(N)``. The taper makes the
  sum a spectral density at frequency zero, so it is never negative. ``M = N // 2``
  keeps slowly decaying (step-like) autocorrelations in the sum; on independent AR(1)
  pairs (``phi`` up to 0.98, ``N = 1800``) the bound is exceeded at about the nominal
  1 % rate, where the naive bound is exceeded 37 % (``phi = 0.9``) to 70 %
  (``phi = 0.98``) of the time.
* **OE fits.** ``y(t) = sum_l B_l(q) / F_l(q) u_l(t - nk) + e(t)`` with ``B_l = b_1 +
  ... + b_nb q^(1-nb)`` and ``F_l = 1 + f_1 q^-1 + ... + f_nf q^-nf``: MATLAB's ``oe``
  with one ``B/F`` per input (separate denominators, as the paper's Table A.1 lists one
  model per input), zero initial conditions. Fitted on the simulation error
  (``scipy.signal.lfilter``) by projected Levenberg-Marquardt with an analytic
  Jacobian, at most ``max_nfev`` trial steps, on the small normal equations
  (``scipy.optimize.least_squares`` spends tens of ms per call in multithreaded LAPACK
  on a loaded 2-core host). Stability is a constraint, not a penalty: each ``F_l`` is
  parametrised by its reflection coefficients, bounded to ``|kappa| <= 0.9999``, which
  is exactly the set of stable ``F``. The start is an ARX least-squares fit of the same
  orders (common denominator, poles reflected into the unit circle).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal, stats

from monitor.plugin_options import choice, number, read_options
from monitor.types import Curve, ElementVerdict

__all__ = [
    "Z99", "OEFit", "autocorrelation", "bartlett_bound", "choice", "correlation_verdict", "fit_oe",
    "insufficient_verdict", "is_negligible", "lag_range", "lagged_correlation", "lowpass",
    "number", "partial_out", "poly_from_reflection", "read_options", "reflection_from_poly",
    "whitening_filter",
]  # fmt: skip

FloatArray = NDArray[np.float64]

Z99 = 2.5758293035489004
"""Two-sided 99 % quantile of the standard normal."""

KAPPA_MAX = 0.9999
"""Bound on the reflection coefficients of an OE denominator (pole radius < 1)."""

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
) -> FloatArray:
    """(len(lags),) ``H0`` bounds on ``|rho_xy(k)|`` (Bartlett; module docstring), below 1.

    ``x, y`` as in :func:`lagged_correlation`; ``max_lag`` is ``M`` in samples (default
    ``N // 2``); ``z`` the normal quantile of the test (default 99 % two-sided).
    Bartlett's variance gives an effective sample size ``n_eff = 1 / Var``; the bound
    is the exact small-sample critical value of a correlation from ``n_eff`` independent
    pairs, ``t / sqrt(t^2 + n_eff - 2)`` with ``t`` Student's quantile on ``n_eff - 2``
    degrees of freedom: ``z / sqrt(n_eff)`` for long windows, and never above 1 (a
    window of one smooth step, ``n_eff`` near 2, gets a bound near 1, not 3).
    """
    n = len(x)
    m = min(n // 2 if max_lag is None else max_lag, n - 1)
    rx, ry = autocorrelation(x, m), autocorrelation(y, m)
    w = 1.0 - np.arange(m + 1) / (m + 1.0)
    prod = w * rx * ry
    s = float(prod[0] + 2.0 * prod[1:].sum())
    k = np.abs(np.asarray(lags, dtype=np.float64))
    var = np.maximum(s, 1e-300) * (n - k) / n**2
    dof = 1.0 / var - 2.0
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
    out: FloatArray = y - z @ _ridge_solve(z, y)
    return out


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
) -> ElementVerdict:
    """Score, bound and verdict of one element from its residual side ``x`` and MV side ``y``.

    ``score`` is the largest ``|rho_xy(k)|`` over ``lags``, ``bound`` the 99 % bound at
    that lag; "mismatch" when the score exceeds both ``threshold`` and ``bound``, "ok"
    when not and the bound is below the threshold (the window could have shown a
    material correlation), else "inconclusive".
    """
    values = lagged_correlation(x, y, lags)
    bound = bartlett_bound(x, y, lags, max_lag=bartlett_max_lag)
    at = int(np.argmax(np.abs(values)))
    score, b = float(abs(values[at])), float(bound[at])
    flagged = score > threshold and score > b
    curve = Curve(list(lags), values.tolist(), bound.tolist())
    # "ok" only when a correlation at the threshold would have been significant.
    verdict = "mismatch" if flagged else ("ok" if b < threshold else "inconclusive")
    return ElementVerdict(verdict, score, b, threshold, int(lags[at]), curve, dict(details or {}))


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


# Output-error models ------------------------------------------------------------------


def poly_from_reflection(kappa: FloatArray) -> FloatArray:
    """``[1, f_1, ..., f_n]`` from reflection coefficients (Levinson step-up)."""
    a = np.ones(1)
    for kap in np.asarray(kappa, dtype=np.float64):
        ext = np.concatenate([a, [0.0]])
        a = ext + kap * ext[::-1]
    return a


def reflection_from_poly(f: FloatArray) -> FloatArray:
    """Reflection coefficients of monic ``f`` (step-down); clipped to the stable set.

    An unstable ``f`` is first made stable by reflecting its poles into the unit circle.
    """
    f = np.asarray(f, dtype=np.float64)
    roots = np.roots(f)
    if roots.size and np.max(np.abs(roots)) >= KAPPA_MAX:
        big = np.abs(roots) >= KAPPA_MAX
        roots[big] = KAPPA_MAX**2 / np.conj(roots[big])
        f = np.real(np.poly(roots)).astype(np.float64)
    a = f.copy()
    n = len(a) - 1
    kappa = np.zeros(n)
    for p in range(n, 0, -1):
        kap = float(np.clip(a[p], -KAPPA_MAX, KAPPA_MAX))
        kappa[p - 1] = kap
        a = (a[:p] - kap * a[p::-1][:p]) / (1.0 - kap * kap)
    return kappa


def _delay(u: FloatArray, d: int) -> FloatArray:
    if d <= 0:
        return u
    out = np.zeros_like(u)
    out[d:] = u[:-d]
    return out


@dataclass(frozen=True)
class OEFit:
    """A fitted MISO OE model: per input ``B`` and monic ``F`` (signals' units), the
    simulated output ``yhat`` (units of ``y``), MATLAB's NRMSE ``fit_percent``
    (``100 (1 - |y - yhat| / |y - mean(y)|)``, %), trial steps ``nfev`` and the largest
    pole radius ``max_pole``."""

    b: tuple[FloatArray, ...]
    f: tuple[FloatArray, ...]
    yhat: FloatArray
    fit_percent: float
    nfev: int
    max_pole: float


def _arx_start(
    y: FloatArray, us: Sequence[FloatArray], nb: int, nf: int
) -> tuple[list[FloatArray], FloatArray]:
    """ARX least squares with a common ``A``: start values for the ``B_l`` and ``F``."""
    cols = [-_delay(y, p) for p in range(1, nf + 1)]
    for u in us:
        cols += [_delay(u, p) for p in range(nb)]
    phi = np.column_stack(cols)
    scale = np.linalg.norm(phi, axis=0)
    scale[scale == 0] = 1.0
    theta: FloatArray = _ridge_solve(phi / scale, y) / scale
    f = np.concatenate([[1.0], theta[:nf]])
    bs = [theta[nf + i * nb : nf + (i + 1) * nb] for i in range(len(us))]
    return bs, f


def _ridge_solve(phi: FloatArray, y: FloatArray, ridge: float = 1e-10) -> FloatArray:
    """Least squares by the normal equations with a tiny ridge (no tall LAPACK call)."""
    gram = phi.T @ phi
    gram[np.diag_indices_from(gram)] += ridge * max(float(np.trace(gram)), 1e-300)
    out: FloatArray = np.asarray(np.linalg.solve(gram, phi.T @ y), dtype=np.float64)
    return out


def fit_oe(
    y: FloatArray,
    inputs: Sequence[FloatArray],
    *,
    nb: int = 3,
    nf: int = 3,
    nk: int = 1,
    max_nfev: int = 40,
) -> OEFit:
    """Fit the MISO OE model of the module docstring to ``y`` (see there).

    Parameters
    ----------
    y : (N,) output (any units).
    inputs : the (N,) inputs ``u_l`` (any units); each gets its own ``B_l / F_l``.
    nb, nf : orders of ``B`` and ``F``.
    nk : input delay, samples (the same for every input).
    max_nfev : bound on model evaluations of the least-squares iteration.
    """
    y = np.asarray(y, dtype=np.float64)
    n, n_in = len(y), len(inputs)
    if n_in == 0:
        return OEFit((), (), np.zeros(n), 0.0, 0, 0.0)
    sy = float(np.std(y)) or 1.0
    su = [float(np.std(u)) or 1.0 for u in inputs]
    yn = y / sy
    ud = [_delay(np.asarray(u, dtype=np.float64) / s, nk) for u, s in zip(inputs, su, strict=True)]
    b0, f0 = _arx_start(yn, ud, nb, nf)
    k0 = reflection_from_poly(f0)
    npl = nb + nf
    x0 = np.concatenate([np.concatenate([b, k0]) for b in b0])
    lo = np.tile(np.concatenate([np.full(nb, -np.inf), np.full(nf, -KAPPA_MAX)]), n_in)
    hi = -lo
    x0 = np.clip(x0, lo, hi)

    jac = np.zeros((n, n_in * npl))

    def model(x: FloatArray, with_jac: bool) -> tuple[FloatArray, FloatArray | None]:
        yh = -yn
        for i in range(n_in):
            b, kap = x[i * npl : i * npl + nb], x[i * npl + nb : (i + 1) * npl]
            f = poly_from_reflection(kap)
            if not with_jac:
                yh = yh + signal.lfilter(b, f, ud[i])
                continue
            w = signal.lfilter([1.0], f, ud[i])
            c0 = i * npl
            for p in range(nb):
                jac[p:, c0 + p] = w[: n - p]
            yl = jac[:, c0 : c0 + nb] @ b
            yh = yh + yl
            g = signal.lfilter([1.0], f, yl)
            dyd_f = np.zeros((n, nf))
            for p in range(1, nf + 1):
                dyd_f[p:, p - 1] = -g[: n - p]
            jac[:, c0 + nb : c0 + npl] = dyd_f @ _dpoly_dreflection(kap, f)
        return yh, (jac.copy() if with_jac else None)

    x, nfev = _levenberg_marquardt(model, x0, lo, hi, max_nfev)
    yhat = (model(x, False)[0] + yn) * sy
    bs = tuple(x[i * npl : i * npl + nb] * sy / su[i] for i in range(n_in))
    fs = tuple(poly_from_reflection(x[i * npl + nb : (i + 1) * npl]) for i in range(n_in))
    poles = [float(np.max(np.abs(np.roots(f)))) if len(f) > 1 else 0.0 for f in fs]
    dev = float(np.linalg.norm(y - y.mean()))
    fit = 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / dev) if dev > 0 else 0.0
    return OEFit(bs, fs, yhat, fit, nfev, max(poles))


def _dpoly_dreflection(kappa: FloatArray, f: FloatArray, h: float = 1e-7) -> FloatArray:
    """(nf, nf) Jacobian of ``f_1..f_nf`` with respect to the reflection coefficients."""
    out = np.empty((len(kappa), len(kappa)))
    for p in range(len(kappa)):
        kp = kappa.copy()
        kp[p] += h
        out[:, p] = (poly_from_reflection(kp)[1:] - f[1:]) / h
    return out


def _levenberg_marquardt(
    model: Callable[[FloatArray, bool], tuple[FloatArray, FloatArray | None]],
    x0: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    max_nfev: int,
    ftol: float = 1e-6,
) -> tuple[FloatArray, int]:
    """Projected Levenberg-Marquardt (Marquardt scaling), at most ``max_nfev`` evaluations.

    Stops when an accepted step lowers the cost by less than ``ftol`` relative.
    """
    x = x0.copy()
    r, jac = model(x, True)
    assert jac is not None
    cost = float(r @ r)
    lam, nfev = 1e-3, 1
    while nfev < max_nfev and lam < 1e10:
        hess, grad = jac.T @ jac, jac.T @ r
        d = np.maximum(np.diag(hess), 1e-12 * max(1.0, float(np.max(np.diag(hess)))))
        step = np.linalg.solve(hess + lam * np.diag(d), -grad)
        xn = np.clip(x + step, lo, hi)
        rn = model(xn, False)[0]
        nfev += 1
        cn = float(rn @ rn)
        if cn >= cost:
            lam *= 4.0
            continue
        small = cost - cn <= ftol * cost
        x, cost = xn, cn
        r, jn = model(x, True)
        assert jn is not None
        jac = jn
        lam = max(lam / 3.0, 1e-9)
        if small:
            break
    return x, nfev
