"""Regression of one CV's residual on element blocks, with a fitted disturbance model.

Used by the ``sensitivity`` detector. Each element contributes a *block* of columns
(its parameter sensitivities). The noise model is white measurement noise plus a
random-walk disturbance (the ARIMA(0,1,1) a drifting plant gives), with an AR(2)
correction on top, fitted jointly with the regression (feasible GLS); on the
whitened data ordinary least squares with the classical covariance is valid. A
Monte Carlo check (tests) shows the resulting tests keep their size under white
noise, a random walk and a step disturbance, where Newey-West covariances on these
smooth regressors did not (false-alarm rates of 7-27% at a nominal 1%).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from numpy.typing import NDArray
from scipy import signal, stats

__all__ = ["Block", "BlockStats", "RowSelection", "select_row"]

FloatArray = NDArray[np.float64]
Filter = Callable[[FloatArray], FloatArray]

THETA_GRID = (0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 0.995, 1.0)
"""MA coefficients tried for the drift model; 1.0 is "no drift"."""

MAX_SHIFT = 1.5
"""Largest relative parameter shift the relinearised fit may reach (+150%)."""


Rebuild = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class Block:
    """One element's columns ``X`` (samples x parameters) at the model's parameters.

    ``rebuild(shift)``, if given, returns the columns and the exact output change
    ``y(p) - y(p0)`` at shifted parameters, so the fit can be relinearised
    (Gauss-Newton) when a shift is too large for the first-order model.
    """

    element: str
    parameters: tuple[str, ...]
    units: tuple[float, ...]
    X: FloatArray
    rebuild: Rebuild | None = None


@dataclass(frozen=True)
class BlockStats:
    """How one block fares in a fit.

    ``score``: rms of the implied change of the element's output over the rms of its
    output (0.5 = the element's contribution is 50% off). ``bound``: the score at which
    the block's joint Wald test would just reach the test level. ``shifts``: each
    parameter's estimate and standard error in its unit.
    """

    score: float
    bound: float
    wald: float
    p_value: float
    shifts: dict[str, tuple[float, float]]

    def passes(self, threshold: float) -> bool:
        return self.score > threshold and self.score > self.bound


@dataclass(frozen=True)
class RowSelection:
    selected: list[str]
    stats: dict[str, BlockStats]
    theta: float
    ar: FloatArray
    alpha: float


def _ols(e: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least squares with the classical covariance ``s^2 (X'X)^-1``."""
    solution = np.linalg.lstsq(X, e, rcond=None)
    coef: FloatArray = np.asarray(solution[0], dtype=np.float64)
    resid = e - X @ coef
    dof = max(len(e) - X.shape[1], 1)
    cov: FloatArray = np.linalg.pinv(X.T @ X) * float(resid @ resid) / dof
    return coef, cov


def _drift_filter(theta: float) -> Filter:
    """Innovations filter ``(1 - q^-1) / (1 - theta q^-1)`` of ARIMA(0,1,1) noise."""
    if theta >= 1.0:
        return lambda x: x[1:]  # no drift: the data as they are (first sample dropped)

    def whiten(x: FloatArray) -> FloatArray:
        out: FloatArray = signal.lfilter([1.0, -1.0], [1.0, -theta], x - x[0], axis=0)[1:]
        return out

    return whiten


def fit_drift(e: FloatArray, X: FloatArray) -> tuple[float, Filter]:
    """Drift model of ``e`` given regressors ``X``: ``theta`` by concentrated likelihood.

    The filter is monic and minimum phase, so the Gaussian likelihoods of the
    whitened regressions compare directly across ``theta``.
    """
    best_theta, best_ll = 1.0, -np.inf
    for theta in THETA_GRID:
        f = _drift_filter(theta)
        ew, Xw = f(e), f(X)
        coef, *_ = np.linalg.lstsq(Xw, ew, rcond=None)
        rss = float(np.sum((ew - Xw @ coef) ** 2))
        ll = -0.5 * len(ew) * np.log(max(rss, 1e-300) / len(ew))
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
        out: FloatArray = signal.lfilter(a, [1.0], x, axis=0)[order:]
        return out

    return -a[1:], whiten


def fit_ar(
    e: FloatArray, X: FloatArray, order: int, iterations: int = 8
) -> tuple[FloatArray, Filter]:
    """Iterated Cochrane-Orcutt AR(order) noise model of the regression of ``e`` on ``X``."""
    coef, _ = _ols(e, X)
    phi, whiten = _ar_filter(e - X @ coef, order)
    for _ in range(iterations):
        coef, _ = _ols(whiten(e), whiten(X))
        new_phi, new_whiten = _ar_filter(e - X @ coef, order)
        settled = bool(np.allclose(new_phi, phi, atol=1e-4))
        phi, whiten = new_phi, new_whiten
        if settled:
            break
    return phi, whiten


@dataclass(frozen=True)
class _Fit:
    """A (relinearised) least-squares fit of one row: the state after the last step."""

    shifts: list[FloatArray]
    columns: list[FloatArray]
    offsets: list[FloatArray]
    coef: FloatArray
    cov: FloatArray
    rss: float


def _gauss_newton(e: FloatArray, blocks: list[Block], whiten: Filter, iterations: int) -> _Fit:
    """Fit ``e`` on a constant and ``blocks``, relinearising blocks that can be rebuilt.

    Each step regresses ``e`` minus the blocks' exact output changes on their columns
    at the current shifts (whitened by ``whiten``) and moves the shifts; between steps
    the shifts are clipped to the allowed range and the blocks rebuilt there. Without
    rebuildable blocks one step is the linear fit.
    """
    shifts = [np.zeros(b.X.shape[1]) for b in blocks]
    columns = [b.X for b in blocks]
    offsets = [np.zeros(len(e)) for _ in blocks]
    relinearise = any(b.rebuild is not None for b in blocks)
    steps = iterations if relinearise else 1
    for step in range(steps):
        target = whiten(e - sum(offsets))
        X = whiten(np.hstack([np.ones((len(e), 1)), *columns]))
        coef, cov = _ols(target, X)
        rss = float(np.sum((target - X @ coef) ** 2))
        start = 1
        for n, b in enumerate(blocks):
            width = b.X.shape[1]
            shifts[n] = shifts[n] + coef[start : start + width]
            start += width
        if step == steps - 1:
            break
        for n, b in enumerate(blocks):
            if b.rebuild is not None:
                shifts[n] = np.clip(shifts[n], -0.9, MAX_SHIFT)  # k keeps its sign, a > 0, th >= 0
                columns[n], offsets[n] = b.rebuild(shifts[n])
    return _Fit(shifts, columns, offsets, coef, cov, rss)


def block_stats(
    e: FloatArray,
    blocks: list[Block],
    index: int,
    alpha: float,
    whiten: Filter | None = None,
    iterations: int = 4,
) -> BlockStats:
    """Joint Wald test and materiality of ``blocks[index]`` in the fit of ``e`` on all.

    ``e`` and the blocks' columns are raw; ``whiten`` is the noise model's filter.
    Blocks with ``rebuild`` are relinearised at the estimate (Gauss-Newton, a few
    steps), so large shifts are judged on the exact output change.
    """
    fit = _gauss_newton(e, blocks, whiten or (lambda x: x), iterations)
    start = 1 + sum(b.X.shape[1] for b in blocks[:index])
    b = blocks[index]
    sl = slice(start, start + b.X.shape[1])
    d, C = fit.shifts[index], fit.cov[sl, sl]
    wald = float(d @ np.linalg.pinv(C) @ d)
    p_value = float(stats.chi2.sf(wald, len(d)))
    crit = float(stats.chi2.isf(alpha, len(d)))
    output = b.X[:, b.parameters.index("k")] if "k" in b.parameters else b.X[:, 0]
    change = fit.offsets[index] + fit.columns[index] @ fit.coef[sl]
    score = float(np.sqrt(np.mean(change**2)) / max(np.sqrt(np.mean(output**2)), 1e-300))
    bound = score * float(np.sqrt(crit / wald)) if wald > 0 else float("inf")
    se = np.sqrt(np.maximum(np.diag(C), 0.0))
    shifted = {
        p: (float(v / u), float(s / u))
        for p, u, v, s in zip(b.parameters, b.units, d, se, strict=True)
    }
    return BlockStats(score, bound, wald, p_value, shifted)


def _loglik(e: FloatArray, blocks: list[Block], whiten: Filter, iterations: int = 4) -> float:
    """Concentrated Gaussian log-likelihood of the (relinearised) fit of ``e`` on ``blocks``."""
    rss = _gauss_newton(e, blocks, whiten, iterations).rss
    return -0.5 * len(e) * np.log(max(rss, 1e-300) / len(e))


def _relinearised_full_fit(
    e: FloatArray, blocks: list[Block], iterations: int = 4
) -> tuple[FloatArray, FloatArray]:
    """``e`` minus the exact output changes and the columns at the full fit's estimate."""
    fit = _gauss_newton(e, blocks, lambda x: x, iterations + 1)
    return e - sum(fit.offsets), np.hstack([np.ones((len(e), 1)), *fit.columns])


def select_row(e: FloatArray, blocks: list[Block], options: Mapping[str, float]) -> RowSelection:
    """Which elements of one CV row explain its residual (best admissible subset).

    A subset of the row's elements is admissible when each of its elements is material
    (score ``> threshold``) and significant (joint Wald test at ``1 - confidence``
    divided by the number of elements in the row: Bonferroni, since the search takes a
    maximum) in the subset's own fit. The row's model is the admissible subset with the
    best Bayesian information criterion (the empty set included). A row has at most
    three elements, so all subsets are tried: collinear elements (CFF and SFW move
    together to hold SLEV) then neither share each other's error nor the blame for
    it. Each verdict comes from the chosen fit.
    """
    # Noise model from the full row fit, relinearised so that a large shift's
    # first-order misfit is not mistaken for a drifting disturbance.
    e_ref, X_all = _relinearised_full_fit(e, blocks)
    theta, drift = fit_drift(e_ref, X_all)
    ar, ar_whiten = fit_ar(drift(e_ref), drift(X_all), int(options["ar_order"]))

    def whiten(x: FloatArray) -> FloatArray:
        return ar_whiten(drift(x))

    alpha = (1.0 - options["confidence"]) / len(blocks)
    thr = options["threshold"]
    best: tuple[float, list[Block]] = (_loglik(e, [], whiten), [])
    for size in range(1, len(blocks) + 1):
        for subset in combinations(blocks, size):
            chosen = list(subset)
            if not all(block_stats(e, chosen, n, alpha, whiten).passes(thr) for n in range(size)):
                continue
            n_par = sum(b.X.shape[1] for b in chosen)
            bic = _loglik(e, chosen, whiten) - 0.5 * n_par * np.log(len(e))
            if bic > best[0]:
                best = (bic, chosen)
    selected = best[1]
    result: dict[str, BlockStats] = {
        b.element: block_stats(e, selected, n, alpha, whiten) for n, b in enumerate(selected)
    }
    for b in blocks:
        if b not in selected:
            result[b.element] = block_stats(e, [*selected, b], len(selected), alpha, whiten)
    order = [b.element for b in blocks]
    names = sorted((b.element for b in selected), key=order.index)
    return RowSelection(names, result, theta, ar, alpha)
