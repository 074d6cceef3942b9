"""Updater ``closed_loop_id``: instrumental variables with set-point-driven instruments.

The same element model, residual, constraints and outputs as :mod:`plugins.sqp`, but
an estimator that stays consistent when the controller feeds coloured noise and
disturbances back into the MVs. For the flagged elements of CV row ``j`` it solves
the instrumental-variable equations

    sum_n z_n(theta) e_j[n](theta) = 0,

``e_j = y_j - y0_j - sum_l g_jl(theta) u_l`` the output error on the *measured* MVs
(as in :mod:`plugins.sqp`), and ``z_n(theta) = d/dtheta [sum_l g_jl(theta) u^r_l][n]``
the sensitivities of the flagged elements simulated on the *set-point-driven* MV
components ``u^r`` of :func:`plugins.setpoint_driven.project_on_setpoints`. ``u^r``
is a function of the set-points only (up to the projection's estimated weights), so
the instruments are uncorrelated with whatever noise or disturbance the residual
carries, whatever its colour; the measured MVs in the residual keep it exact, so a
noise-free window gives the true parameters (the equations hold at ``e = 0``).

Why IV rather than the two-stage/projection fit (the element simulated on ``u^r``,
fitted to ``y``): the two-stage residual at the true parameters contains
``G (u - u^r)``, the response to the noise-driven MV part and to the projection's
error; on the integrating rows that is integrated, slowly varying, and not small, so
the two-stage fit is biased by many standard errors. IV uses ``u^r`` only where
independence from the noise matters, in the instruments (the controller feeds
measurement noise back into the MVs).

The start is the Gauss-Newton least-squares fit that chooses the noise model (from
the model, or the hints). Residual, regressors and instruments are all prefiltered by
the inverse noise model (as in refined IV); the equations are solved by steps
``dx = (Z^T J)^-1 Z^T e``, halved while the IV criterion ``g^T (Z^T Z)^-1 g``
(``g = Z^T e``) does not fall, and clipped to the paper's bounds. ``th`` moves
continuously across sample boundaries (the exact simulation is continuous in ``th``;
the local Jacobian is exact inside each interval). Standard errors:
``cov = A^-1 S A^-T``, ``A = Z^T J``, ``S`` the HAC long-run covariance of
``z_n e_n`` (:func:`plugins.element_fit.hac_covariance`); a free delay's from the
least-squares profile likelihood under the same noise model where that is wider
(:mod:`plugins.delay_profile`); under a late drift each widened to cover its region
under the start's profile (:mod:`plugins.start_profile`). Without a set-point change
in the window there are no instruments and the result has no elements
(``details["status"] = "insufficient_excitation"``).

Options: :class:`ClosedLoopIdOptions` (``[analysis.updaters.closed_loop_id]``).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor import hookimpl
from monitor.plugin_options import given_or_default, number, option
from monitor.types import UpdateResult, UpdaterSpec
from monitor.window import Window
from plugins.element_fit import (
    FitOutcome,
    FloatArray,
    RowFit,
    UpdaterOptions,
    flagged_rows,
    run_update,
    sandwich,
)
from plugins.setpoint_driven import N_TIME_CONSTANTS, project_on_setpoints

__all__ = [
    "ClosedLoopIdOptions",
    "ClosedLoopIdUpdater",
    "fit_instrumental",
    "mpm_register_updaters",
]

NAME = "closed_loop_id"


@dataclass(frozen=True)
class ClosedLoopIdOptions(UpdaterOptions):
    """Options of ``closed_loop_id``: :class:`~plugins.element_fit.UpdaterOptions` and

    Attributes
    ----------
    max_iter : int
        Gauss-Newton steps on the IV equations.
    n_time_constants : int
        First-order set-point responses in the projection that gives ``u^r``
        (:mod:`plugins.setpoint_driven`).
    """

    plugin = "updater closed_loop_id"
    max_iter: int = option(60, number(1, integer=True))
    n_time_constants: int = option(N_TIME_CONSTANTS, number(1, integer=True))


_UR_CACHE: weakref.WeakKeyDictionary[Window, dict[int, FloatArray]] = weakref.WeakKeyDictionary()


def _setpoint_driven(window: Window, n_time_constants: int) -> FloatArray:
    """``u^r`` of ``window``, computed once per window (rows of one update share it)."""
    per_window = _UR_CACHE.setdefault(window, {})
    if n_time_constants not in per_window:
        proj = project_on_setpoints(window, n_time_constants=n_time_constants)
        per_window[n_time_constants] = proj.ur
    return per_window[n_time_constants]


def fit_instrumental(fit: RowFit, x_start: FloatArray, opts: Mapping[str, Any]) -> FitOutcome:
    """Solve the IV equations of one row (see module docstring)."""
    ur = _setpoint_driven(fit.window, opts["n_time_constants"])

    def parts(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        e, J = fit.whitened(x)
        Z = fit.whiten(fit.predict(x, ur)[1])
        g = Z.T @ e
        crit = float(g @ np.linalg.pinv(Z.T @ Z) @ g)
        return e, J, Z, crit

    x = x_start.copy()
    e, J, Z, crit = parts(x)
    it = 0
    for it in range(1, opts["max_iter"] + 1):  # noqa: B007 - reported below
        try:
            dx = np.linalg.solve(Z.T @ J, Z.T @ e)
        except np.linalg.LinAlgError:
            break
        t, accepted = 1.0, False
        while t > 1e-4:
            xn = np.clip(x + t * dx, fit.lower, fit.upper)
            en, Jn, Zn, cn = parts(xn)
            if cn < crit or cn == 0.0:
                accepted = True
                break
            t /= 2
        if not accepted:
            break
        step = np.max(np.abs(xn - x))
        x, e, J, Z, crit = xn, en, Jn, Zn, cn
        if step < 1e-10:
            break
    A = Z.T @ J
    cov, lags = sandwich(A, Z * e[:, None], opts)
    at_bound = [
        f"{p.element}.{p.name}"
        for p, xi, lo, hi in zip(fit.params, x, fit.lower, fit.upper, strict=True)
        if xi <= lo or xi >= hi
    ]
    return FitOutcome(
        x=x,
        cov=cov,
        details={
            "iterations": it,
            "iv_criterion": crit,
            "at_bound": at_bound,
            "hac_lags": lags,
            "condition": float(np.linalg.cond(A)) if A.size else 0.0,
            "instrument_correlation": _instrument_correlation(Z, J),
        },
    )


def _instrument_correlation(Z: FloatArray, J: FloatArray) -> list[float]:
    """Correlation of each instrument with its regressor (1 = no feedback-driven part)."""
    out = []
    for z, j in zip(Z.T, J.T, strict=True):
        den = float(np.linalg.norm(z) * np.linalg.norm(j))
        out.append(float(z @ j) / den if den > 0 else 0.0)
    return out


class ClosedLoopIdUpdater:
    """Instrumental-variable re-identification of the flagged elements."""

    name = NAME

    def __init__(self, options: ClosedLoopIdOptions | None = None) -> None:
        self.options = given_or_default(ClosedLoopIdOptions, options)

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> ClosedLoopIdUpdater:
        """The updater with the options of its configuration table."""
        return cls(ClosedLoopIdOptions.parse(table))

    def update(
        self,
        window: Window,
        flagged: Sequence[str],
        hints: Mapping[str, Mapping[str, float]] | None = None,
    ) -> UpdateResult:
        """Re-identify ``flagged`` on ``window`` (:func:`plugins.element_fit.run_update`);
        ``hints`` (the detector's estimates) are start values where they respect the
        constraints."""
        if not np.any(np.ptp(window.r, axis=0) > 0):
            rows = list(flagged_rows(flagged))
            ss = float(np.sum(window.residuals[:, rows] ** 2))
            return UpdateResult(
                updater=NAME,
                elements={},
                objective_before=ss,
                objective_after=ss,
                validation={},
                details={
                    "status": "insufficient_excitation",
                    "reason": "no set-point change in the window: no instruments",
                },
            )
        return run_update(
            NAME,
            window,
            flagged,
            hints,
            self.options,
            fit_instrumental,
            {
                "objective": "IV equations; reported objective = sum of squared residuals",
                "instruments": "flagged elements' sensitivities on u^r (set-point driven MVs)",
                "covariance": "IV sandwich, HAC (Bartlett, prewhitened); delays: profile",
            },
        )


@hookimpl
def mpm_register_updaters(register: Callable[[UpdaterSpec], None]) -> None:
    """Register ``closed_loop_id``."""
    register(
        UpdaterSpec(
            NAME,
            ClosedLoopIdUpdater.from_config,
            "instrumental-variable fit of the flagged elements, instruments from the "
            "set-point-driven MVs u^r; HAC standard errors",
        )
    )
