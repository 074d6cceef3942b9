"""Shared machinery of the element updaters (:mod:`plugins.sqp`, :mod:`plugins.closed_loop_id`).

Both updaters re-identify only the flagged elements, jointly per CV row (rows are
independent), and differ only in the estimator. Shared here:

* :func:`element_response`, :class:`RowFit` (from :mod:`plugins.row_fit`, re-exported
  here): the exact candidate element simulation, and the residual of one CV row with
  its Jacobian, free parameters, bounds and noise model.
* :func:`select_noise_model`, :func:`hac_covariance` (from :mod:`plugins.noise_model`,
  re-exported here): the residual's noise model, whose inverse prefilters residual and
  Jacobian (a prediction-error criterion), and the HAC covariance of the scores.
* :func:`run_update`: per-row fit on the whole window, standard errors, objective
  before/after, and a refit on the first part of the window validated on the rest.

Constraints (the paper's section 6): the gain keeps its sign (``k* k > 0``, as the
bound ``|k*| in [1e-3, 1e3] |k|``); the pole stays stable (``a in [1e-3, 1/T]``
1/h); ``th in [0, max_delay_h]``. A model pole below ``hold_pole_below`` (the
near-integrators of rows 2 and 3, ``a = 1e-6`` 1/h) is held: hours of data do not
identify it. The objective is continuous in ``th`` with slope jumps where ``th``
crosses a whole sample; it is smooth inside ``[dT, (d+1)T]``.

The options both updaters accept are :class:`UpdaterOptions`; each updater's own
class adds its estimator's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor.plugin_options import PluginOptions, choice, either, flag, number, option
from monitor.types import ElementEstimate, UpdateResult
from monitor.window import Window
from plugins.delay_profile import delay_standard_errors
from plugins.noise_model import (
    apply_prefilter,
    gauss_newton,
    hac_covariance,
    sandwich,
    select_noise_model,
)
from plugins.row_fit import FloatArray, Param, RowFit, element_response
from plugins.start_profile import start_standard_errors
from sim.model import Element, element_index

__all__ = [
    "FitOutcome",
    "FloatArray",
    "Param",
    "RowFit",
    "UpdaterOptions",
    "element_response",
    "hac_covariance",
    "run_update",
    "sandwich",
    "select_noise_model",
]

PARAMS = ("k", "a", "th")


@dataclass(frozen=True)
class UpdaterOptions(PluginOptions):
    """Options both updaters accept.

    Attributes
    ----------
    holdout_fraction : float
        Tail of the window held out for validation (0 disables it), in [0, 0.5].
    hold_pole_below : float
        Model poles below this (1/h) are held at the model value (near-integrators).
    fit_delay : "auto" | "always" | "never"
        Estimate ``th``; "auto" only for elements whose model delay is > 0.
    max_delay_h : float
        Upper bound of the estimated delay, h.
    noise_model : "auto" | "white"
        "auto" prefilters by the inverse of the residual's noise model (integrated/MA(1)
        times AR, chosen by likelihood; :mod:`plugins.noise_model`); "white" never does.
    drift_model : "auto" | "none"
        "auto" lets the data choose (BIC, one parameter per column the prefilter
        leaves) whether the residual model also has a level, a level and a drift (a
        straight line over the window), or a drift that starts inside the window (with
        a step there), estimated jointly with the elements and reported under
        ``noise_model`` (``deterministic``, ``level``, ``drift``, ``drift_start_h``);
        "none" never adds them.
    max_ar_order : int
        Largest order of the AR part of the noise model.
    hac_lags : "auto" | int
        Bartlett bandwidth, samples; "auto" is Andrews' AR(1) plug-in.
    prewhiten : bool
        VAR(1) prewhitening of the scores before the HAC sum.
    """

    holdout_fraction: float = option(0.3, number(0.0, 0.5))
    hold_pole_below: float = option(1e-3, number(0.0))
    fit_delay: str = option("auto", choice("auto", "always", "never"))
    max_delay_h: float = option(0.25, number(0.0))
    noise_model: str = option("auto", choice("auto", "white"))
    drift_model: str = option("auto", choice("auto", "none"))
    max_ar_order: int = option(10, number(0, 50, integer=True))
    hac_lags: str | int = option("auto", either(choice("auto"), number(0, integer=True)))
    prewhiten: bool = option(True, flag())


@dataclass(frozen=True)
class FitOutcome:
    """What an estimator returns for one row: the estimate and its covariance (scaled)."""

    x: FloatArray
    cov: FloatArray
    details: Mapping[str, Any]


Estimator = Callable[[RowFit, FloatArray, Mapping[str, Any]], FitOutcome]
"""``estimator(fit, x_start, opts)``, with ``fit.prefilter`` already chosen."""


def _starts(
    window: Window, names: Sequence[str], hints: Mapping[str, Mapping[str, float]] | None
) -> tuple[dict[str, Element], dict[str, list[str]]]:
    """Model parameters, replaced by the hints that respect the paper's constraints."""
    starts: dict[str, Element] = {}
    used: dict[str, list[str]] = {}
    for name in names:
        el = window.model[name]
        vals, used[name] = el.as_dict(), []
        for key, value in (hints or {}).get(name, {}).items():
            try:
                v = float(value)
            except (TypeError, ValueError):
                continue
            valid = {"k": v * el.k > 0, "a": v > 0, "th": v >= 0}.get(key, False)
            if math.isfinite(v) and valid:
                vals[key] = v
                used[name].append(key)
        starts[name] = Element(**vals)
    return starts, used


def flagged_rows(flagged: Sequence[str]) -> dict[int, list[str]]:
    """Flagged elements grouped by CV row (zero-based), rows and columns in order."""
    rows: dict[int, list[str]] = {}
    for name in dict.fromkeys(flagged):
        rows.setdefault(element_index(name)[0], []).append(name)
    return {r: sorted(v) for r, v in sorted(rows.items())}


def _holdout(
    fit: RowFit, estimator: Estimator, opts: Mapping[str, Any], n_est: int
) -> tuple[float, float, FloatArray, RowFit]:
    """Refit on the first ``n_est`` samples under ``fit``'s noise model; RMS hold-out
    prediction errors of the model and of the refit, and the refit.

    Each candidate's residual over the whole window loses its level and drift (fitted
    on the estimation samples, at the model and jointly with the refit, extrapolated
    over the tail) and goes through the inverse noise model: the one-step-ahead
    prediction errors, whose RMS over the tail is compared (with a white noise model
    and no level or drift: the plain residuals). So an element fitted to a ramp or a
    random walk is not credited with predicting it.
    """
    part = RowFit(fit.window.slice(0, n_est), fit.row, fit.elements, fit.starts, fit.opts)
    part.prefilter, part.nuisance = fit.prefilter, fit.nuisance[:n_est]
    x_val = estimator(part, gauss_newton(part, part.x0), opts).x
    x_model = np.clip(part.scaled_model(), part.lower, part.upper)
    rms = []
    for x in (x_model, x_val):
        e, _ = fit.residual(x)
        e = apply_prefilter(fit.prefilter, e - fit.nuisance @ part.nuisance_coef(x), fit.drop)
        rms.append(float(np.sqrt(np.mean(e[n_est - fit.drop :] ** 2))))
    return rms[0], rms[1], x_val, part


def run_update(
    updater: str,
    window: Window,
    flagged: Sequence[str],
    hints: Mapping[str, Mapping[str, float]] | None,
    opts: Mapping[str, Any],
    estimator: Estimator,
    method: Mapping[str, Any],
) -> UpdateResult:
    """Fit every row of ``flagged`` with ``estimator``; errors, objective and validation.

    The reported parameters come from the whole window; the objective is the paper's
    (30) in least squares, ``sum_n e_j[n]^2`` (CV units squared) summed over the rows,
    for the model (before) and the estimate (after). The validation refits on the
    first ``1 - holdout_fraction`` of the window (under the noise model chosen on the
    whole window) and compares the RMS one-step prediction errors of the model and of
    that refit on the held-out tail (:func:`_holdout`), simulated over the whole
    window so the tail starts from each candidate's own state.

    Free delays get profile-likelihood standard errors (:mod:`plugins.delay_profile`;
    the regions under ``details.rows.<CV>.delay_profile``); under a drift that starts
    inside the window every parameter's also carries the start's profile
    (:mod:`plugins.start_profile`; under ``details.rows.<CV>.drift_start_profile``).
    """
    rows = flagged_rows(flagged)
    starts, used_hints = _starts(window, [n for v in rows.values() for n in v], hints)
    N = window.n_samples
    n_est = N - round(opts["holdout_fraction"] * N)
    elements: dict[str, ElementEstimate] = {}
    obj_before = obj_after = 0.0
    row_details: dict[str, Any] = {}
    validation: dict[str, Any] = {
        "holdout_fraction": opts["holdout_fraction"],
        "estimation_samples": n_est,
        "holdout_samples": N - n_est,
        "rms_before": {},
        "rms_after": {},
        "improvement": {},
        "estimates": {},
    }
    for row, names in rows.items():
        fit = RowFit(window, row, names, starts, opts)
        e_before = window.residuals[:, row]
        x_start, noise = select_noise_model(fit, fit.x0, opts)
        outcome = estimator(fit, x_start, opts)
        local = np.sqrt(np.abs(np.diag(outcome.cov)))
        se_x, profiled = delay_standard_errors(fit, outcome.x, local)
        start_details: dict[str, Any] = {}
        if noise.get("drift_start_h", 0.0) > 0:  # a late drift: its start's profile too
            se_x, start_details = start_standard_errors(
                fit, outcome.x, se_x, noise["deterministic"], noise["drift_start_h"]
            )
        coef = fit.nuisance_coef(outcome.x).tolist()
        noise.update(zip(noise["deterministic"], coef, strict=True))
        e_after, _ = fit.residual(outcome.x)
        se = se_x * np.abs([p.scale for p in fit.params])
        vals = fit.values(outcome.x)
        for name in names:
            ses: dict[str, float | None] = dict.fromkeys(PARAMS)
            for i, p in enumerate(fit.params):
                if p.element == name:
                    ses[p.name] = float(se[i]) if math.isfinite(se[i]) else None
            v = vals[name]
            elements[name] = ElementEstimate(
                k=v["k"], a=v["a"], th=v["th"], se=ses,
                before=window.model[name].as_dict(), held=tuple(fit.held[name]),
            )  # fmt: skip
        ss_b, ss_a = float(e_before @ e_before), float(e_after @ e_after)
        obj_before, obj_after = obj_before + ss_b, obj_after + ss_a
        cv = window.model.cv_names[row]
        row_details[cv] = {
            "elements": names,
            "objective_before": ss_b,
            "objective_after": ss_a,
            "hints_used": {n: [h for h in used_hints[n] if h not in fit.held[n]] for n in names},
            "noise_model": noise,
            **outcome.details,
            **({"delay_profile": profiled} if profiled else {}),
            **({"drift_start_profile": start_details} if start_details else {}),
        }
        if N - n_est >= 2 and n_est >= 10 * (fit.drop + 1):
            rb, ra, x_val, part = _holdout(fit, estimator, opts, n_est)
            validation["rms_before"][cv], validation["rms_after"][cv] = rb, ra
            floor = 1e-9 * float(np.sqrt(np.mean((window.y[:, row] - window.y0[row]) ** 2)))
            validation["improvement"][cv] = 1.0 - ra / rb if rb > floor else 0.0
            validation["estimates"].update(part.values(x_val))
    if validation["improvement"]:
        validation["improvement_min"] = min(validation["improvement"].values())
    return UpdateResult(
        updater=updater,
        elements=elements,
        objective_before=obj_before,
        objective_after=obj_after,
        validation=validation,
        details={"method": dict(method), "rows": row_details},
    )
