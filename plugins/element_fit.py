"""Shared machinery of the element updaters (:mod:`plugins.sqp`, :mod:`plugins.closed_loop_id`).

Both updaters re-identify only the flagged elements, jointly per CV row (rows are
independent), and differ only in the estimator. Shared here:

* :func:`element_response`: a candidate ``k/(s+a) exp(-th s)`` simulated with the exact
  zero-order hold with a fractional delay, and its exact derivatives (``lfilter``).
* :class:`RowFit`: the residual of one CV row, ``e = y_j - y0_j - sum_l g_jl u_l``
  (unflagged elements at the model, flagged ones at the candidate, from the window's
  initial state), its Jacobian, the scaled free parameters and bounds, the prefilter.
* :func:`select_noise_model`, :func:`hac_covariance` (from :mod:`plugins.noise_model`,
  re-exported here): the residual's noise model, whose inverse prefilters residual and
  Jacobian (a prediction-error criterion), and the HAC covariance of the scores.
* :func:`run_update`: per-row fit on the whole window, standard errors, objective
  before/after, and a refit on the first part of the window validated on the rest.

Constraints (the paper's section 6): the gain keeps its sign (``k* k > 0``, as the
bound ``|k*| in [1e-3, 1e3] |k|``); the pole stays stable (``a in [1e-3, 1/T]``
1/h); ``th in [0, max_delay_h]``. A model pole below ``hold_pole_below`` (the
near-integrators of rows 2 and 3, ``a = 1e-6``) is held: hours of data do not
identify it (near-integrators, a = 1e-6 /h). The objective is continuous in ``th`` with slope
jumps where ``th`` crosses a whole sample; it is smooth inside ``[dT, (d+1)T]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from monitor.plugin_options import Check, choice, either, flag, number, read_options
from monitor.types import ElementEstimate, UpdateResult
from monitor.window import Window
from plugins.noise_model import apply_prefilter, hac_covariance, sandwich, select_noise_model
from sim.model import Element, element_index

__all__ = [
    "COMMON_DEFAULTS",
    "FitOutcome",
    "Param",
    "RowFit",
    "element_response",
    "hac_covariance",
    "parse_options",
    "run_update",
    "sandwich",
    "select_noise_model",
]

FloatArray = NDArray[np.float64]
PARAMS = ("k", "a", "th")

COMMON_DEFAULTS: Mapping[str, Any] = {
    "holdout_fraction": 0.3,
    "hold_pole_below": 1e-3,
    "fit_delay": "auto",
    "max_delay_h": 0.25,
    "noise_model": "auto",
    "max_ar_order": 10,
    "hac_lags": "auto",
    "prewhiten": True,
}
"""Options both updaters accept, with their defaults (see the updaters' docstrings)."""


OPTION_CHECKS: Mapping[str, Check] = {
    "holdout_fraction": number(0.0, 0.5),
    "hold_pole_below": number(0.0),
    "fit_delay": choice("auto", "always", "never"),
    "max_delay_h": number(0.0),
    "noise_model": choice("auto", "white"),
    "max_ar_order": number(0, 50, integer=True),
    "hac_lags": either(choice("auto"), number(0, integer=True)),
    "prewhiten": flag(),
    "max_iter": number(1, integer=True),
    "max_interval_moves": number(1, integer=True),
    "n_time_constants": number(1, integer=True),
}
"""The check of each updater option (the shared checks of :mod:`monitor.plugin_options`)."""


def parse_options(
    options: Mapping[str, Any], defaults: Mapping[str, Any], updater: str
) -> dict[str, Any]:
    """Merge ``options`` over ``defaults``; unknown keys and bad values raise ConfigError."""
    checks = {key: (default, OPTION_CHECKS[key]) for key, default in defaults.items()}
    return read_options(f"updater {updater}", options, checks)


def element_response(
    k: float,
    a: float,
    th: float,
    u: FloatArray,
    y_init: float,
    past: FloatArray,
    T: float,
    derivs: Sequence[str] = (),
) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH response of ``k/(s+a) exp(-th s)`` and its parameter derivatives.

    Parameters
    ----------
    k, a, th : element parameters (CV unit/(MV unit h), 1/h, h).
    u : (N,) input deviations (MV units).
    y_init : the element's output at sample 0 (CV units).
    past : inputs before the window, ``past[m] = u[-1-m]``; older ones repeat the last.
    T : sample time, h.
    derivs : names among ``"k", "a", "th"`` to differentiate by.

    Returns
    -------
    y : (N,) element output (CV units).
    D : (N, len(derivs)) ``dy/dparam`` (at a fixed integer delay part ``floor(th/T)``).
    """
    N = len(u)
    d = math.floor(th / T + 1e-12)
    tau = max(th - d * T, 0.0)
    s = T - tau
    hist = np.full(d + 1, past[-1] if len(past) else 0.0)
    m = min(d + 1, len(past))
    hist[d + 1 - m :] = past[:m][::-1]
    u_ext = np.concatenate([hist, u])  # u_ext[n + d + 1] = u[n]
    um, um1 = u_ext[1:N], u_ext[: N - 1]  # u[n-d], u[n-d-1] for n = 0..N-2
    p = math.exp(-a * T)
    if a * T > 1e-6:
        e_s = math.exp(-a * s)
        c1 = -math.expm1(-a * s) / a
        c2 = -e_s * math.expm1(-a * tau) / a
        dc1 = (s * e_s - c1) / a
        dc2 = (T * p - s * e_s - c2) / a
    else:  # series in a: exact enough below a T = 1e-6 (near-integrators)
        e_s = math.exp(-a * s)
        c1, c2 = s - a * s * s / 2, tau - a * (T * T - s * s) / 2
        dc1, dc2 = -s * s / 2, -(T * T - s * s) / 2
    unit = c1 * um + c2 * um1
    y = np.empty(N)
    y[0] = y_init
    if N > 1:
        y[1:] = signal.lfilter([1.0], [1.0, -p], k * unit, zi=[p * y_init])[0]
    D = np.zeros((N, len(derivs)))
    if derivs and N > 1:
        forcing = {
            "k": lambda: unit,
            "a": lambda: k * (dc1 * um + dc2 * um1) - T * p * y[:-1],
            "th": lambda: k * e_s * (um1 - um),
        }
        F = np.vstack([forcing[name]() for name in derivs])
        D[1:] = signal.lfilter([1.0], [1.0, -p], F, axis=1).T
    return y, D


@dataclass(frozen=True)
class Param:
    """One free parameter: ``value = x * scale``, with bounds on ``x``."""

    element: str
    name: str
    scale: float
    lower: float
    upper: float


class RowFit:
    """The residual of one CV row as a function of its flagged elements' free parameters.

    Parameters
    ----------
    window : the data and the model in force.
    row : zero-based CV index.
    elements : flagged element names of this row.
    starts : starting parameters per element (model, or a valid hint).
    opts : parsed options (see :data:`COMMON_DEFAULTS`).
    """

    def __init__(
        self,
        window: Window,
        row: int,
        elements: Sequence[str],
        starts: Mapping[str, Element],
        opts: Mapping[str, Any],
    ) -> None:
        self.window, self.row, self.elements = window, row, list(elements)
        self.cols = [element_index(n)[1] for n in self.elements]
        self.T = window.sample_time_h
        model = window.model
        others = [c for c in range(model.shape[1]) if c not in self.cols]
        self.baseline: FloatArray = (
            window.y[:, row] - window.y0[row] - window.element_outputs[:, row, others].sum(axis=1)
        )
        self.fixed: dict[str, dict[str, float]] = {}
        self.held: dict[str, list[str]] = {}
        params: list[Param] = []
        x0: list[float] = []
        for name in self.elements:
            el, start = model[name], starts[name]
            self.fixed[name], self.held[name] = start.as_dict(), []
            sign, kscale = (1.0 if el.k >= 0 else -1.0), (abs(el.k) or 1.0)
            lo, hi = (1e-3, 1e3) if el.k != 0 else (-1e3, 1e3)
            params.append(Param(name, "k", sign * kscale, lo, hi))
            x0.append(start.k / (sign * kscale))
            if el.a >= opts["hold_pole_below"] and el.a > 0:
                params.append(Param(name, "a", el.a, 1e-3 / el.a, 1.0 / (self.T * el.a)))
                x0.append(start.a / el.a)
            else:
                self.held[name].append("a")
                self.fixed[name]["a"] = el.a
            if opts["fit_delay"] == "always" or (opts["fit_delay"] == "auto" and el.th > 0):
                params.append(Param(name, "th", self.T, 0.0, opts["max_delay_h"] / self.T))
                x0.append(start.th / self.T)
            else:
                self.held[name].append("th")
                self.fixed[name]["th"] = el.th
        self.params = params
        self.lower = np.array([p.lower for p in params])
        self.upper = np.array([p.upper for p in params])
        self.x0: FloatArray = np.clip(np.array(x0), self.lower, self.upper)
        self.prefilter: tuple[FloatArray, FloatArray] = (np.ones(1), np.ones(1))
        self.drop = opts["max_ar_order"] + 1 if opts["noise_model"] == "auto" else 0

    def values(self, x: FloatArray) -> dict[str, dict[str, float]]:
        """Element parameters (model units) for scaled parameters ``x``."""
        out = {n: dict(v) for n, v in self.fixed.items()}
        for p, xi in zip(self.params, x, strict=True):
            out[p.element][p.name] = float(xi * p.scale)
        return out

    def predict(self, x: FloatArray, inputs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Flagged elements' summed output on ``inputs`` (N, n_mv) and ``d/dx`` (N, p)."""
        vals, state = self.values(x), self.window.initial_state
        total = np.zeros(inputs.shape[0])
        J = np.zeros((inputs.shape[0], len(self.params)))
        for name, col in zip(self.elements, self.cols, strict=True):
            idx = [i for i, p in enumerate(self.params) if p.element == name]
            v = vals[name]
            y, D = element_response(
                v["k"], v["a"], v["th"], inputs[:, col], float(state.outputs[self.row, col]),
                state.past_inputs[col], self.T, [self.params[i].name for i in idx],
            )  # fmt: skip
            total += y
            J[:, idx] = D * np.array([self.params[i].scale for i in idx])
        return total, J

    def residual(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``e(x)`` on the measured MVs and ``dyhat/dx`` (so ``de/dx = -J``)."""
        yhat, J = self.predict(x, self.window.du)
        return self.baseline - yhat, J

    def whiten(self, z: FloatArray) -> FloatArray:
        """``z`` (N, ...) through the inverse noise model; the first ``drop`` samples go."""
        return apply_prefilter(self.prefilter, z, self.drop)

    def whitened(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Prefiltered residual and Jacobian."""
        e, J = self.residual(x)
        return self.whiten(e), self.whiten(J)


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
    first ``1 - holdout_fraction`` of the window and compares the RMS residual of the
    model and of that refit on the held-out tail, simulated over the whole window so
    the tail starts from each candidate's own state.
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
        e_after, _ = fit.residual(outcome.x)
        se = np.sqrt(np.abs(np.diag(outcome.cov))) * np.abs([p.scale for p in fit.params])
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
        }
        if N - n_est >= 2 and n_est >= 10 * (fit.drop + 1):
            part = RowFit(window.slice(0, n_est), row, names, starts, opts)
            x_val = estimator(part, select_noise_model(part, part.x0, opts)[0], opts).x
            e_val, _ = fit.residual(x_val)
            rb = float(np.sqrt(np.mean(e_before[n_est:] ** 2)))
            ra = float(np.sqrt(np.mean(e_val[n_est:] ** 2)))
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
