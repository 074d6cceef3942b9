"""The residual's noise model of the element updaters.

Split out of :mod:`plugins.element_fit` (which uses it and re-exports
:func:`select_noise_model`) for both element updaters, :mod:`plugins.sqp` and
:mod:`plugins.closed_loop_id`. :func:`select_noise_model` chooses the residual's noise
model; its inverse prefilters residual and Jacobian (a prediction-error criterion,
:func:`plugins.prefilter.apply_prefilter`), and its deterministic columns are
projected out after the prefilter (:meth:`plugins.row_fit.RowFit.whiten`). It fits
by :func:`gauss_newton` on the prefiltered sum of squares. The HAC covariance of the
scores, re-exported here, is in :mod:`plugins.hac`.

Noise model (``noise_model = "auto"``). The residual at the true parameters is
whatever the model leaves out: white measurement noise, and on a real plant also
random-walk-like load disturbances that the controller feeds back; a least-squares
fit of an integrating element against a random-walk residual is a spurious
regression (badly off, with standard errors far too small). The model is
``e = (1 - c q^-1) / ((1 - q^-1) A(q)) w``, the MPC's own disturbance model (a random
walk seen through white noise) times an AR part; it nests white noise (``c = 1``,
``A = 1``) and integrated noise (``c < 1``). ``c`` is chosen on :data:`C_GRID` by the
profile likelihood (one BIC parameter for ``c < 1``), then ``A`` (order by BIC) on the
whitened residual.

Level and drift (``drift_model = "auto"``). A ramp disturbance is neither white nor a
random walk, and without a term for it the element fitted to the window absorbs it
through the MV the controller moves against it. The residual model therefore has a
deterministic part, ``e = beta_0 + beta_1 t + v`` with ``v`` the ARIMA noise above;
the candidates none, level, level plus drift, and a drift that starts inside the
window (a broken line: level, drift from the start, and a step there, the step being
the drift's derivative by its start, so that the start's uncertainty reaches the
standard errors; :mod:`plugins.start_profile`) each get their own ``c`` and AR part,
and the smallest BIC wins. The BIC charges one parameter per column the prefilter
leaves (differencing annihilates a level, which is then not charged), one for
``c < 1``, one per AR coefficient and one for a fitted start. The columns are
prefiltered like the residual and projected out of residual, Jacobian and
instruments (:meth:`plugins.row_fit.RowFit.whiten`): the joint least-squares (or IV)
fit of elements and nuisance coefficients (Frisch-Waugh-Lovell), so the standard
errors account for them. The trials behind these choices are in
``tests/test_updaters_drift.py``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from plugins.hac import hac_covariance, sandwich
from plugins.least_squares import lsq
from plugins.prefilter import apply_prefilter

if TYPE_CHECKING:
    from plugins.row_fit import FloatArray, RowFit

__all__ = [
    "C_GRID",
    "DETERMINISTIC_CHOICES",
    "apply_prefilter",
    "gauss_newton",
    "hac_covariance",
    "lsq",
    "nuisance_columns",
    "sandwich",
    "select_noise_model",
]

C_GRID = (0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 1.0)
"""Candidate MA coefficients ``c`` of the integrated noise model (1 = white)."""


def gauss_newton(fit: RowFit, x: FloatArray, max_iter: int = 30, rtol: float = 0.0) -> FloatArray:
    """Bounded (projected) Gauss-Newton on the prefiltered sum of squares, with halving.

    Stops when a step moves ``x`` by less than 1e-10, or when the sum of squares falls
    by less than ``rtol`` of itself (a looser ``rtol`` serves the noise-model search,
    which compares log-likelihoods, not digits of the parameters).
    """
    e, J = fit.whitened(x)
    v = float(e @ e)
    for _ in range(max_iter):
        dx = lsq(J, e)
        t = 1.0
        while t > 1e-3:
            xn = np.clip(x + t * dx, fit.lower, fit.upper)
            en, Jn = fit.whitened(xn)
            if float(en @ en) <= v:
                break
            t /= 2
        else:
            return x
        vn = float(en @ en)
        done = float(np.max(np.abs(xn - x), initial=0.0)) < 1e-10 or v - vn <= rtol * vn
        x, e, J, v = xn, en, Jn, vn
        if done:
            break
    return x


def _ar_bic(z: FloatArray, m: int) -> FloatArray:
    """AR polynomial ``[1, -phi_1, ...]`` of ``z`` by least squares, order <= m by BIC
    (and <= a quarter of the samples: a very short window gets fewer lags or none)."""
    m = min(m, max((len(z) - 1) // 4, 0))
    target = z[m:]
    lagged = np.column_stack([z[m - i : len(z) - i] for i in range(1, m + 1)] or [target[:0]])
    lagged = lagged.reshape(len(target), m)
    best, A = math.inf, np.ones(1)
    for p in range(m + 1):
        phi = lsq(lagged[:, :p], target) if p else np.zeros(0)
        res = target - lagged[:, :p] @ phi
        bic = len(target) * math.log(max(float(res @ res) / len(target), 1e-300))
        bic += p * math.log(len(target))
        if bic < best:
            best, A = bic, np.concatenate([[1.0], -phi])
    return A


SEARCH_RTOL = 1e-9
"""Relative fall of the sum of squares that ends a Gauss-Newton fit in the search
(a log-likelihood change of ``n * 1e-9``, far below one BIC unit)."""

DETERMINISTIC_CHOICES: tuple[tuple[str, ...], ...] = ((), ("level",), ("level", "drift"))
"""Deterministic parts of the disturbance the data choose among (``drift_model="auto"``)."""


LATE_DRIFT = ("level", "drift", "step")
"""Terms of a drift that starts inside the window: the step at its start is the drift's
derivative by the start time, so projecting it out carries the start's uncertainty
into the elements' standard errors (it also takes a level shift there)."""

DRIFT_STARTS = tuple(round(0.01 * i, 2) for i in range(5, 81))
"""Start times tried for a drift that begins inside the window, as fractions of its
length (0.05 to 0.8 in steps of 0.01; a drift starting later barely touches the fit)."""


def nuisance_columns(t_h: FloatArray, terms: Sequence[str], start_h: float = 0.0) -> FloatArray:
    """The residual model's deterministic columns over a window's sample times ``t_h`` (h).

    ``"level"``: a constant (CV units); ``"drift"``: the hours since ``start_h`` hours
    after the window's first sample (zero before), so its coefficient is a ramp rate
    in CV units per hour. After the integrated noise model's differencing the drift
    column is a constant (from ``start_h``), so a ramp and a random walk with drift
    are both covered.
    """
    since = np.asarray(t_h - t_h[0], dtype=np.float64)
    cols = {
        "level": np.ones(len(t_h)),
        "drift": np.maximum(since - start_h, 0.0),
        "step": (since >= start_h).astype(np.float64),
    }
    return np.column_stack([cols[t] for t in terms]) if terms else np.zeros((len(t_h), 0))


def _bic(e: FloatArray, k: int) -> float:
    """``n log(rss/n) + k log(n)`` of the whitened residual ``e``."""
    n = len(e)
    return n * math.log(max(float(e @ e) / n, 1e-300)) + k * math.log(n)


def _select_filter(
    fit: RowFit, x0: FloatArray, opts: Mapping[str, Any], free: bool = True, extra: int = 0
) -> tuple[FloatArray, dict[str, Any], float]:
    """The ARIMA part for the installed deterministic columns: ``c`` by profile
    likelihood, then the AR order by BIC; returns the start, its info and the BIC.

    The BIC charges one parameter per noise-model coefficient, per deterministic
    column the prefilter leaves (differencing annihilates a level: no parameter),
    ``extra`` more (a drift's start time) and, when ``free``, the element parameters;
    ``free=False`` keeps the elements at ``x0`` (the residual alone).
    """
    e0 = fit.residual(x0)[0]

    def refit(x: FloatArray) -> FloatArray:
        return gauss_newton(fit, x, rtol=SEARCH_RTOL) if free else x

    def whitened(x: FloatArray) -> FloatArray:
        return fit.whitened(x)[0] if free else fit.whiten(e0)

    def crit(x: FloatArray, n_noise: int) -> float:
        k = n_noise + fit.nuisance_rank() + extra + (len(fit.params) if free else 0)
        return _bic(whitened(x), k)

    one = np.ones(1)
    fit.prefilter = (one, one)
    x_white = refit(x0)
    info: dict[str, Any] = {"c": 1.0, "ar": []}
    if opts["noise_model"] == "white":
        return x_white, info, crit(x_white, 0)
    best, x = (math.inf, 1.0, x_white), x_white
    for c in C_GRID[::-1]:  # from white down, each fit starting from its neighbour's
        fit.prefilter = (np.array([1.0, -1.0]), np.array([1.0, -c])) if c < 1 else (one, one)
        x = refit(x) if c < 1 else x_white
        value = crit(x, int(c < 1))
        if value < best[0]:
            best = (value, c, x)
    _, c, x = best
    diff = np.array([1.0, -1.0]) if c < 1 else one
    fit.prefilter = (diff, np.array([1.0, -c]) if c < 1 else one)
    A = _ar_bic(whitened(x), opts["max_ar_order"])
    fit.prefilter = (np.convolve(A, diff), fit.prefilter[1])
    if len(A) > 1:
        x = refit(x)
    info.update(c=c, ar=[float(-v) for v in A[1:]])
    return x, info, crit(x, int(c < 1) + len(A) - 1)


def _drift_start(fit: RowFit, x: FloatArray, prefilter: tuple[FloatArray, FloatArray]) -> float:
    """Start (h after the window's first sample) of a drift that begins inside the
    window: least squares over :data:`DRIFT_STARTS`, then sample by sample around the
    best, elements held at ``x``, under ``prefilter`` (a scan: the noise model is
    held too)."""
    fit.prefilter = prefilter
    e0 = fit.residual(x)[0]
    since = fit.t_h - fit.t_h[0]
    span = float(since[-1])

    def rss(start: float) -> float:
        fit.nuisance = nuisance_columns(fit.t_h, LATE_DRIFT, start)
        e = fit.whiten(e0)
        return float(e @ e)

    coarse = min((rss(f * span), f * span) for f in DRIFT_STARTS)[1]
    step = (DRIFT_STARTS[1] - DRIFT_STARTS[0]) * span
    near = since[(since > coarse - step) & (since < coarse + step)]
    return min([(rss(float(t)), float(t)) for t in near] + [(rss(coarse), coarse)])[1]


Candidate = tuple[tuple[str, ...], float]
"""Deterministic terms and the drift's start (h after the window's first sample)."""


def _name(candidate: Candidate) -> str:
    terms, start = candidate
    return ("+".join(terms) or "none") + (f"@{start:.4g}h" if start > 0 else "")


def select_noise_model(
    fit: RowFit, x0: FloatArray, opts: Mapping[str, Any]
) -> tuple[FloatArray, dict[str, Any]]:
    """Choose and install ``fit.prefilter`` and ``fit.nuisance`` (module docstring).

    The deterministic terms are those of the smallest BIC among every candidate
    fitted two ways: with the elements free, and with the elements at the model (the
    residual alone, charged no element parameters), so that a drift the elements
    could absorb is not left to them; the elements are then fitted with those terms.
    Candidates: none, a level, a level and a drift over the whole window, and a level
    and a drift that starts inside the window (its start scanned with the elements
    at the model, one more BIC parameter). Returns the start for the estimator and
    the noise model's description: ``c``, ``ar``, ``deterministic`` (``[]``,
    ``["level"]`` or ``["level", "drift"]``), ``drift_start_h`` (0: from the window's
    start), their estimates (``level`` in CV units, ``drift`` in CV units per hour;
    at the start here, at the estimate in the update result) and the BIC of every
    candidate (``bic``, elements free; ``bic_at_model``).
    """
    one = np.ones(1)
    fit.prefilter, fit.nuisance = (one, one), nuisance_columns(fit.t_h, ())
    info: dict[str, Any] = {"kind": opts["noise_model"], "c": 1.0, "ar": [], "deterministic": []}
    if opts["noise_model"] == "white" and opts["drift_model"] == "none":
        return x0, info
    x_white = gauss_newton(fit, x0)
    e, _ = fit.whitened(x_white)
    if float(e @ e) <= 1e-24 * max(float(fit.baseline @ fit.baseline), 1e-300):
        return x_white, info  # an exact fit leaves no noise to model
    auto = opts["drift_model"] == "auto"
    x_model = np.clip(fit.scaled_model(), fit.lower, fit.upper)
    bics: dict[str, float] = {}
    bics_model: dict[str, float] = {}
    fits: dict[str, tuple[Candidate, FloatArray, dict[str, Any], Any]] = {}
    candidates: list[Candidate] = [(t, 0.0) for t in DETERMINISTIC_CHOICES] if auto else [((), 0.0)]
    line_filter = None
    for i, candidate in enumerate(candidates):
        name, extra = _name(candidate), int(candidate[1] > 0)
        fit.nuisance = nuisance_columns(fit.t_h, *candidate)
        x, part, bics[name] = _select_filter(fit, x_white, opts, extra=extra)
        fits[name] = (candidate, x, part, fit.prefilter)
        if auto:
            bics_model[name] = _select_filter(fit, x_model, opts, free=False, extra=extra)[2]
            if candidate == (("level", "drift"), 0.0):
                line_filter = fit.prefilter
        if auto and i == len(DETERMINISTIC_CHOICES) - 1 and line_filter is not None:
            start = _drift_start(fit, x_model, line_filter)
            candidates.append((LATE_DRIFT, start))
        elif auto and i == len(DETERMINISTIC_CHOICES):  # the start again, at the fit
            start = _drift_start(fit, x, fit.prefilter)
            if _name((LATE_DRIFT, start)) not in fits:
                candidates.append((LATE_DRIFT, start))
    best = min(bics, key=lambda k: min(bics[k], bics_model.get(k, math.inf)))
    (terms, start), x, part, prefilter = fits[best]
    fit.nuisance = nuisance_columns(fit.t_h, terms, start)
    fit.prefilter = prefilter
    x = gauss_newton(fit, x)  # to full precision under the chosen model
    info.update(part, deterministic=list(terms), drift_start_h=start, bic=bics)
    if auto:
        info["bic_at_model"] = bics_model
    info.update(dict(zip(terms, fit.nuisance_coef(x).tolist(), strict=True)))
    return x, info
