"""Output-error models for the paper's partialling (``partial_correlation``, ``"oe"``).

``y(t) = sum_l B_l(q) / F_l(q) u_l(t - nk) + e(t)`` with ``B_l = b_1 +
... + b_nb q^(1-nb)`` and ``F_l = 1 + f_1 q^-1 + ... + f_nf q^-nf``: MATLAB's ``oe``
with one ``B/F`` per input (separate denominators, as the paper's Table A.1 lists one
model per input), zero initial conditions. Fitted on the simulation error
(``scipy.signal.lfilter``) by projected Levenberg-Marquardt with an analytic
Jacobian, at most ``max_nfev`` trial steps, on the small normal equations (a few
parameters: cheaper per call than ``scipy.optimize.least_squares``). Stability is a
constraint, not a penalty: each ``F_l`` is parametrised by its reflection
coefficients, bounded to ``|kappa| <= KAPPA_MAX``, which is exactly the set of stable
``F``. The start is an ARX least-squares fit of the same
orders (common denominator, poles reflected into the unit circle).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from plugins.correlation_stats import ridge_solve

__all__ = ["KAPPA_MAX", "OEFit", "fit_oe", "poly_from_reflection", "reflection_from_poly"]

FloatArray = NDArray[np.float64]

KAPPA_MAX = 0.9999
"""Bound on the reflection coefficients of an OE denominator (pole radius < 1)."""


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
    theta: FloatArray = ridge_solve(phi / scale, y) / scale
    f = np.concatenate([[1.0], theta[:nf]])
    bs = [theta[nf + i * nb : nf + (i + 1) * nb] for i in range(len(us))]
    return bs, f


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
