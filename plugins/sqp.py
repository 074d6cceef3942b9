"""Updater ``sqp``: the paper's model update (section 6, eq. 30-34) by SLSQP.

For each CV row with flagged elements, the flagged elements' parameters minimise

    V(theta) = sum_n (L(q) e_j[n])^2,   e_j = y_j - y0_j - sum_l g_jl(theta) u_l,

where the unflagged elements of the row stay at the model, the flagged ones are
simulated exactly (fractional-delay ZOH) from the window's initial state, ``L`` is
the inverse of the residual's noise model (``L = 1`` for a white residual, which is
what the bundled scenarios give: then ``V`` is the paper's (30) in least squares),
and ``scipy.optimize.minimize(method="SLSQP")`` handles the paper's constraints as
bounds (gain keeps its sign, stable pole, ``th >= 0``; near-integrator poles held;
:mod:`plugins.element_fit`). Rows are independent; a row's elements are fitted jointly.

Choices
-------
Norm: least squares, not the paper's ``sum |e|``. With white measurement noise it is
the maximum-likelihood output-error criterion, it is smooth (SLSQP needs gradients;
``|e|`` has a kink at every sample), and its sandwich covariance gives standard
errors. Noise-free, both norms have the same minimiser (``e = 0``).

Input: the measured MVs, as in the paper's ``G u(k)`` (the direct method). The MPC
computes ``u[n]`` from ``y[n]``, but every element has at least one sample of lag, so
the prediction at ``n`` uses ``u`` up to ``n-1`` only: with white measurement noise
the residual at the true parameters is that noise, the fit is consistent, and it uses
all the input power (set-point and noise driven), where ``u^r`` would throw the
noise-driven part away. Coloured disturbances fed back by the controller would bias
it; the prefilter ``L`` (a prediction-error noise model) is what keeps it consistent
then, and :mod:`plugins.closed_loop_id` is the instrument-based alternative.

Delays: the objective is continuous in ``th`` but its slope jumps at whole samples.
SLSQP runs with ``th`` confined to one sample interval ``[dT, (d+1)T]``, where the
objective is smooth, starting from the interval of the start value; when the
optimum sits on an interval edge the neighbouring interval is tried, and the search
moves while the objective falls (a descent over the integer part).

Standard errors: ``cov = H^-1 S H^-1`` with ``H = J^T J`` (``J`` the prefiltered
Jacobian) and ``S`` the HAC long-run covariance of the scores ``J_n (L e)_n``
(:func:`plugins.element_fit.hac_covariance`), honest under autocorrelated residuals;
a free delay's from its profile likelihood instead where that is wider
(:mod:`plugins.delay_profile`: the local curvature of a nearly flat, rugged profile
understates it); under a drift that starts inside the window every parameter's
widened to cover its region under the start's profile (:mod:`plugins.start_profile`).

Options: :class:`SqpOptions` (``[analysis.updaters.sqp]``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize

from monitor import hookimpl
from monitor.plugin_options import given_or_default, number, option
from monitor.types import UpdateResult, UpdaterSpec
from monitor.window import Window
from plugins.element_fit import (
    FitOutcome,
    FloatArray,
    RowFit,
    UpdaterOptions,
    run_update,
    sandwich,
)

__all__ = ["SqpOptions", "SqpUpdater", "fit_least_squares", "mpm_register_updaters"]

NAME = "sqp"


@dataclass(frozen=True)
class SqpOptions(UpdaterOptions):
    """Options of ``sqp``: :class:`~plugins.element_fit.UpdaterOptions` and

    Attributes
    ----------
    max_iter : int
        SLSQP iterations per delay interval.
    max_interval_moves : int
        Most moves of the integer delay part in the interval search.
    """

    plugin = "updater sqp"
    max_iter: int = option(200, number(1, integer=True))
    max_interval_moves: int = option(20, number(1, integer=True))


def _slsqp(
    fit: RowFit, x_start: FloatArray, lower: FloatArray, upper: FloatArray, max_iter: int
) -> tuple[FloatArray, float, int]:
    """Bounded least squares by SLSQP from ``x_start``; returns x, V(x), iterations."""
    x_start = np.clip(x_start, lower, upper)
    e0, _ = fit.whitened(x_start)
    scale = max(float(e0 @ e0), 1e-300)

    def fun(x: FloatArray) -> tuple[float, FloatArray]:
        e, J = fit.whitened(x)
        return float(e @ e) / scale, -2.0 * (J.T @ e) / scale

    res = optimize.minimize(
        fun, x_start, jac=True, method="SLSQP", bounds=list(zip(lower, upper, strict=True)),
        options={"maxiter": max_iter, "ftol": 1e-14},
    )  # fmt: skip
    x = np.clip(res.x, lower, upper)
    e, _ = fit.whitened(x)
    return x, float(e @ e), int(res.nit)


def fit_least_squares(fit: RowFit, x_start: FloatArray, opts: Mapping[str, Any]) -> FitOutcome:
    """SLSQP over sample intervals of each free delay, then the sandwich covariance."""
    delays = [i for i, p in enumerate(fit.params) if p.name == "th"]

    def bounds(ints: Sequence[int]) -> tuple[FloatArray, FloatArray]:
        lo, hi = fit.lower.copy(), fit.upper.copy()
        for i, d in zip(delays, ints, strict=True):
            lo[i], hi[i] = max(lo[i], d), min(hi[i], d + 1.0)
        return lo, hi

    ints = [min(math.floor(x_start[i] + 1e-9), math.ceil(fit.upper[i]) - 1) for i in delays]
    x, v, nit = _slsqp(fit, x_start, *bounds(ints), opts["max_iter"])
    visited, moves = {tuple(ints)}, 0
    improved = True
    while improved and moves < opts["max_interval_moves"]:
        improved = False
        for n, i in enumerate(delays):
            step = -1 if x[i] <= ints[n] + 1e-7 else 1 if x[i] >= ints[n] + 1 - 1e-7 else 0
            cand = list(ints)
            cand[n] += step
            lo, hi = bounds(cand)
            if step == 0 or tuple(cand) in visited or np.any(lo > hi):
                continue
            visited.add(tuple(cand))
            xc, vc, nc = _slsqp(fit, x, lo, hi, opts["max_iter"])
            nit += nc
            if vc < v * (1 - 1e-12):
                x, v, ints, improved = xc, vc, cand, True
                moves += 1
    e, J = fit.whitened(x)
    H = J.T @ J
    cov, lags = sandwich(H, J * e[:, None], opts)
    return FitOutcome(
        x=x,
        cov=cov,
        details={
            "iterations": nit,
            "delay_intervals_tried": len(visited),
            "hac_lags": lags,
            "condition": float(np.linalg.cond(H)) if H.size else 0.0,
        },
    )


class SqpUpdater:
    """The paper's SQP update of the flagged elements (see module docstring)."""

    name = NAME

    def __init__(self, options: SqpOptions | None = None) -> None:
        self.options = given_or_default(SqpOptions, options)

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> SqpUpdater:
        """The updater with the options of its configuration table."""
        return cls(SqpOptions.parse(table))

    def update(
        self,
        window: Window,
        flagged: Sequence[str],
        hints: Mapping[str, Mapping[str, float]] | None = None,
    ) -> UpdateResult:
        """Re-identify ``flagged`` on ``window`` (:func:`plugins.element_fit.run_update`);
        ``hints`` (the detector's estimates) are start values where they respect the
        constraints."""
        return run_update(
            NAME,
            window,
            flagged,
            hints,
            self.options,
            fit_least_squares,
            {
                "objective": "sum of squared prefiltered residuals (L = 1: white), measured MVs",
                "optimizer": "scipy SLSQP per delay interval",
                "covariance": "sandwich, HAC (Bartlett, prewhitened); delays: profile",
            },
        )


@hookimpl
def mpm_register_updaters(register: Callable[[UpdaterSpec], None]) -> None:
    """Register ``sqp``."""
    register(
        UpdaterSpec(
            NAME,
            SqpUpdater.from_config,
            "least-squares output-error fit of the flagged elements by SLSQP "
            "(paper eq. 30), measured MVs, HAC standard errors",
        )
    )
