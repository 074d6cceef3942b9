"""Detector ``partial_correlation``: the paper's partial correlation test and its variants.

For CV ``j`` and MV ``i`` (element ``gji``) it correlates what is left of the residual
``e_j = y_j - yhat_j`` with what is left of MV ``i``'s set-point-driven component once
both are purged of the other MVs' set-point-driven components. Two ways to purge them
(option ``partialling``):

``"oe"`` -- the paper's method, literally (Olivier and Craig 2013, section 4 and
    appendix A; Badwe et al. 2009): ``eps_u_i = u_i^r - G_ui(q) u~^r`` and
    ``eps_e_j = e_j - G_ej(q) u~^r``, ``u~^r`` the ``u^r`` of the MVs other than ``i``,
    ``G`` output-error models with ``nb = nf = 3`` (``B = b1 + b2 q^-1 + b3 q^-2``,
    ``F = 1 + f1 q^-1 + f2 q^-2 + f3 q^-3``) and ``nk = 1``, one ``B/F`` per input
    (separate denominators, as the paper's Table A.1), fitted as in
    as in :mod:`plugins.oe_fit`. Score: ``max_k |rho(eps_e_j(t), eps_u_i(t-k))|``.
    **Ill-posed on one set-point step**: all ``u^r`` are then
    filtered copies of that step, and a two-input OE of order 3 reproduces ``e_j``'s
    set-point-driven part from the other MVs down to the noise (``e_LOAD`` fits to its
    noise level on ``tau-g21-g23``), so nothing is left to correlate and no bundled
    mismatch is found. The figures say so (``ur_condition_number``, per element
    ``unique_fraction`` = ``var(eps_u_i) / var(u_i^r)``, the OE fits' ``fit_percent``).
``"model"`` (default) -- a variant, not the paper's method. The MV side is MV ``i``'s
    set-point-driven component seen through the controller's own element, ``x_ji = ghat_ji u_i^r``:
    the direction in which a gain error of ``gji`` moves ``e_j``. The partialling
    models are the row's other elements with free coefficients on their gain, pole
    and delay sensitivities (``ghat_jl u_l^r``, ``a d/da`` and ``d/dth`` of it, by
    central differences of the exact discretisation): an OE model whose dynamics are
    the controller model's, 1 to 3 free parameters per other MV instead of 6, which
    cannot re-create MV ``i``'s contribution from the others' the way a free order-3
    OE does. ``eps_x_ji`` and ``eps_e_ji`` are ``x_ji`` and ``e_j`` minus their
    least-squares fit on those regressors (and a constant). Pole sensitivities are
    left out for near-integrators (``a`` times the window below 0.1: the pole is not
    identifiable from hours of data), delay ones where ``th = 0``.
    Score: ``max_k |rho(eps_e_ji(t), eps_x_ji(t-k))|``; ``details.gain_error_rel`` is
    the lag-0 partial regression coefficient, an estimate of ``k_true / k - 1``.

Pinned defaults:

* analysis window: the whole window (``warmup_samples = 0``: a window carries the
  model's state at its first sample, so its residual needs no warm-up). A warm-up,
  if set, is dropped after ``u^r``, the residual and the OE/model outputs have been
  computed on the whole window, so a set-point change inside it still counts;
* ``u^r``: :func:`plugins.setpoint_driven.project_on_setpoints` with its defaults;
* lags: ``lags = [1, 60]`` samples (10 s to 10 min); lag 0 is never used, since the
  MPC computes ``u[k]`` from ``y[k]``; 60 covers the largest model
  delay (23 samples, g12) with room;
* ``prefilter_h``: residual and MV side both pass the same first-order low-pass
  ``(1 - p) / (1 - p q^-1)``, ``p = exp(-T / tau)``; default ``tau = 0.05 h``
  (18 samples) for ``"model"`` and none (the paper's) for ``"oe"``. It passes the
  set-point-driven content (the LOAD step settles over about an hour) and cuts the
  white measurement noise's variance about 36-fold, so that a correlation coefficient
  measures the mismatch against in-band noise, which is what a fixed 0.4 threshold
  presumes; the bound accounts for the autocorrelation it adds. Without it the
  bundled noise (0.05 % on LOAD) holds every partial correlation under 0.4;
* bound: Bartlett's formula, ``M = N // 2`` (:mod:`plugins.correlation_stats`);
* ``threshold = 0.4``; flagged when the score exceeds both threshold and bound;
* ``sensitivities = ["gain", "pole", "delay"]`` (``"model"``); ``oe_nb = 3``,
  ``oe_nf = 3``, ``oe_nk = 1`` (MATLAB's default ``nk``; the paper does not state
  it), ``oe_max_nfev = 40`` (``"oe"``).

An element whose MV failed the excitation check, or whose MV side is zero or wholly
explained by the other MVs, is "insufficient_excitation". A residual that is zero to
rounding (plant = model, no noise) scores 0.

Figures: ``ur_condition_number`` (of the column-normalised, mean-removed ``u^r``),
``ur_explained``, per element ``unique_fraction`` (the share of the MV side's variance
the partialling leaves: ``var(eps_x_ji) / var(x_ji)``, or ``var(eps_u_i) /
var(u_i^r)`` for ``"oe"``) and ``collinear_elements`` (unique fraction under 1 %).
Limitation they expose: with one LOAD step the LOAD-row contributions of CFF and SFW
correlate at -0.9998 (unique fraction about 3e-4), so only a large error separates
g21 from g23 (``gain-g21``, +50 %: flagged on seeds 101-105); the -23 % of
``tau-g21-g23`` is below what these windows can localise within the row.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor import hookimpl
from monitor.types import DetectionResult, DetectorSpec, ElementVerdict, ExcitationResult
from monitor.window import Window
from plugins.correlation_stats import (
    choice,
    correlation_verdict,
    insufficient_verdict,
    is_negligible,
    lag_range,
    lowpass,
    number,
    partial_out,
    read_options,
)
from plugins.oe_fit import fit_oe
from plugins.setpoint_driven import project_on_setpoints
from sim.lti import simulate_elements
from sim.model import Element, ModelMatrix, element_index

__all__ = ["PartialCorrelation", "model_regressors"]

FloatArray = NDArray[np.float64]

SENSITIVITIES = ("gain", "pole", "delay")
MODEL_PREFILTER_H = 0.05
COLLINEAR = 0.01
"""Unique fraction under which an element is listed in ``figures.collinear_elements``."""


def _sensitivity_list(value: Any) -> tuple[str, ...]:
    if not isinstance(value, list | tuple) or not all(v in SENSITIVITIES for v in value):
        raise ValueError(f"expected a list drawn from {SENSITIVITIES}, got {value!r}")
    if "gain" not in value:
        raise ValueError("the sensitivities must include 'gain'")
    return tuple(str(v) for v in value)


CHECKS: dict[str, tuple[Any, Any]] = {
    "partialling": ("model", choice("model", "oe")),
    "threshold": (0.4, number(0.0, 1.0)),
    "lags": ((1, 60), lag_range),
    "prefilter_h": (None, number(0.0, 24.0, optional=True)),
    "sensitivities": (SENSITIVITIES, _sensitivity_list),
    "bartlett_max_lag": (None, number(1, integer=True, optional=True)),
    "warmup_samples": (0, number(0, integer=True)),
    "oe_nb": (3, number(1, 10, integer=True)),
    "oe_nf": (3, number(1, 10, integer=True)),
    "oe_nk": (1, number(0, 100, integer=True)),
    "oe_max_nfev": (40, number(2, 10_000, integer=True)),
}


def model_regressors(
    model: ModelMatrix, ur: FloatArray, sensitivities: tuple[str, ...] = SENSITIVITIES
) -> dict[tuple[int, int], FloatArray]:
    """Per element ``(j, i)``: ``(N, c)`` columns ``[ghat_ji u_i^r, sensitivities...]``.

    Column 0 is the element's contribution (CV units); the pole column is
    ``a d/da`` and the delay column ``d/dth`` (per h) of it, by central differences.
    """
    T, n = model.sample_time_h, len(ur)
    base = simulate_elements(model, ur)
    cols: dict[tuple[int, int], list[FloatArray]] = {
        (j, i): [base[:, j, i]] for j in range(model.shape[0]) for i in range(model.shape[1])
    }
    steps: dict[str, dict[str, float]] = {"pole": {}, "delay": {}}
    for name, el in model.items():
        if "pole" in sensitivities and el.a * n * T >= 0.1:
            steps["pole"][name] = 1e-3 * el.a
        if "delay" in sensitivities and el.th > 0.0:
            steps["delay"][name] = min(0.05 * T, 0.5 * el.th)
    for kind, step in steps.items():
        if not step:
            continue
        sims = []
        for sign in (1.0, -1.0):
            upd = {
                nm: Element(model[nm].k, model[nm].a + sign * h, model[nm].th)
                if kind == "pole"
                else Element(model[nm].k, model[nm].a, model[nm].th + sign * h)
                for nm, h in step.items()
            }
            sims.append(simulate_elements(model.with_elements(upd), ur))
        for nm, h in step.items():
            j, i = element_index(nm)
            scale = model[nm].a if kind == "pole" else 1.0
            cols[(j, i)].append(scale * (sims[0][:, j, i] - sims[1][:, j, i]) / (2.0 * h))
    return {key: np.column_stack(c) for key, c in cols.items()}


def _condition_number(ur: FloatArray) -> float | None:
    x = ur - ur.mean(axis=0)
    norm = np.linalg.norm(x, axis=0)
    x = x[:, norm > 0] / norm[norm > 0]
    if x.shape[1] < 2:
        return None
    eig = np.linalg.eigvalsh(x.T @ x)
    return float(np.sqrt(eig[-1] / max(eig[0], 1e-300)))


def _unique(resid: FloatArray, full: FloatArray) -> float:
    total = float(np.var(full))
    return float(np.var(resid) / total) if total > 0 else 0.0


class PartialCorrelation:
    """The ``partial_correlation`` detector (module docstring)."""

    name = "partial_correlation"

    def __init__(self, options: Mapping[str, Any] | None = None) -> None:
        self.options = read_options(self.name, options or {}, CHECKS)
        tau = self.options["prefilter_h"]
        if tau is None:
            tau = MODEL_PREFILTER_H if self.options["partialling"] == "model" else 0.0
        self.prefilter_h: float = tau

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        opt = self.options
        first, last = opt["lags"]
        lags = list(range(first, last + 1))
        threshold = opt["threshold"]
        warmup = opt["warmup_samples"]
        model = window.model
        mvs, cvs = model.mv_names, model.cv_names
        figures: dict[str, Any] = {
            "partialling": opt["partialling"],
            "lags": [first, last],
            "prefilter_h": self.prefilter_h,
            "warmup_samples": warmup,
            "bartlett_max_lag": opt["bartlett_max_lag"],
        }
        names = {(j, i): f"g{j + 1}{i + 1}" for j in range(len(cvs)) for i in range(len(mvs))}
        figures["n_samples"] = window.n_samples - warmup
        if window.n_samples - warmup < 2 * last + 10:
            reason = f"{window.n_samples - warmup} samples after warm-up: too few for lag {last}"
            short = {n: insufficient_verdict(threshold, reason) for n in names.values()}
            return self._result(excitation, short, figures)
        ok = [mv in excitation.per_mv and excitation.mv_ok(mv) for mv in mvs]
        elements: dict[str, ElementVerdict]
        projection = project_on_setpoints(window)
        ur = projection.ur
        figures["ur_condition_number"] = _condition_number(ur)
        figures["ur_explained"] = dict(zip(mvs, projection.explained.tolist(), strict=True))
        e = window.residuals
        level = np.abs(window.y0) + window.y.std(axis=0)
        zero_e = [is_negligible(e[:, j], float(level[j])) for j in range(len(cvs))]
        if opt["partialling"] == "model":
            elements = self._model(window, ur, e, zero_e, ok, names, lags, figures)
        else:
            elements = self._oe(window, ur, e, zero_e, ok, names, lags, figures)
        unique = {n: v.details.get("unique_fraction") for n, v in elements.items()}
        figures["unique_fraction"] = unique
        figures["collinear_elements"] = [
            n for n, u in unique.items() if u is not None and u < COLLINEAR
        ]
        return self._result(excitation, elements, figures)

    def _result(
        self,
        excitation: ExcitationResult,
        elements: dict[str, ElementVerdict],
        figures: dict[str, Any],
    ) -> DetectionResult:
        first, last = self.options["lags"]
        if self.options["partialling"] == "model":
            meaning = (
                f"largest |correlation| over lags {first}..{last} samples between the residual "
                "e_j and the model contribution ghat_ji u_i^r of MV i's set-point-driven "
                "component, both low-passed alike and with the row's other elements' "
                "gain/pole/delay sensitivities regressed out (partial correlation)"
            )
        else:
            meaning = (
                f"largest |correlation| over lags {first}..{last} samples between eps_e_j = "
                "e_j - OE(other MVs' u^r) and eps_u_i = u_i^r - OE(other MVs' u^r) "
                "(the paper's partial correlation, OE order 3)"
            )
        return DetectionResult(
            detector=self.name,
            excitation=excitation,
            elements=elements,
            score_meaning=meaning,
            figures=figures,
        )

    def _model(
        self,
        window: Window,
        ur: FloatArray,
        e: FloatArray,
        zero_e: list[bool],
        ok: list[bool],
        names: dict[tuple[int, int], str],
        lags: list[int],
        figures: dict[str, Any],
    ) -> dict[str, ElementVerdict]:
        opt, T = self.options, window.sample_time_h
        threshold = opt["threshold"]
        regs = model_regressors(window.model, ur, opt["sensitivities"])
        w0 = opt["warmup_samples"]
        regs = {key: lowpass(val, self.prefilter_h, T)[w0:] for key, val in regs.items()}
        ef = lowpass(e, self.prefilter_h, T)[w0:]
        n_mv = window.model.shape[1]
        out: dict[str, ElementVerdict] = {}
        for (j, i), name in names.items():
            if not ok[i]:
                out[name] = insufficient_verdict(threshold, "MV failed the excitation check")
                continue
            x = regs[(j, i)][:, 0]
            others = [regs[(j, m)] for m in range(n_mv) if m != i]
            z = np.column_stack(others) if others else None
            eps_x = partial_out(x, z)
            unique = _unique(eps_x, x)
            if not np.any(x) or unique < 1e-12:
                reason = "MV's set-point-driven contribution is zero or explained by the others"
                out[name] = insufficient_verdict(threshold, reason)
                continue
            eps_e = np.zeros(len(x)) if zero_e[j] else partial_out(ef[:, j], z)
            gain_error = float(eps_e @ eps_x / (eps_x @ eps_x))
            out[name] = correlation_verdict(
                eps_e,
                eps_x,
                lags,
                threshold,
                bartlett_max_lag=opt["bartlett_max_lag"],
                details={"unique_fraction": unique, "gain_error_rel": gain_error},
            )
        figures["sensitivities"] = list(opt["sensitivities"])
        return out

    def _oe(
        self,
        window: Window,
        ur: FloatArray,
        e: FloatArray,
        zero_e: list[bool],
        ok: list[bool],
        names: dict[tuple[int, int], str],
        lags: list[int],
        figures: dict[str, Any],
    ) -> dict[str, ElementVerdict]:
        opt, T = self.options, window.sample_time_h
        threshold = opt["threshold"]
        orders = {"nb": opt["oe_nb"], "nf": opt["oe_nf"], "nk": opt["oe_nk"]}
        w0 = opt["warmup_samples"]
        n_mv = ur.shape[1]
        moving = [bool(np.any(ur[:, i])) for i in range(n_mv)]
        fits: dict[str, float] = {}
        nfev = 0
        eps_u: dict[int, FloatArray] = {}
        for i in range(n_mv):
            if not (ok[i] and moving[i]):
                continue
            inputs = [ur[:, m] for m in range(n_mv) if m != i and moving[m]]
            fit = fit_oe(ur[:, i], inputs, max_nfev=opt["oe_max_nfev"], **orders)
            eps_u[i] = ur[:, i] - fit.yhat
            fits[f"u:{window.model.mv_names[i]}"] = fit.fit_percent
            nfev += fit.nfev
        out: dict[str, ElementVerdict] = {}
        for (j, i), name in names.items():
            if i not in eps_u:
                reason = "MV failed the excitation check" if not ok[i] else "MV's u^r is zero"
                out[name] = insufficient_verdict(threshold, reason)
                continue
            unique = _unique(eps_u[i][w0:], ur[w0:, i])
            if unique < 1e-12:
                out[name] = insufficient_verdict(threshold, "MV's u^r is explained by the others")
                continue
            if zero_e[j]:
                eps_e = np.zeros(len(e))
            else:
                inputs = [ur[:, m] for m in range(n_mv) if m != i and moving[m]]
                fit = fit_oe(e[:, j], inputs, max_nfev=opt["oe_max_nfev"], **orders)
                eps_e = e[:, j] - fit.yhat
                fits[f"e:{name}"] = fit.fit_percent
                nfev += fit.nfev
            out[name] = correlation_verdict(
                lowpass(eps_e, self.prefilter_h, T)[w0:],
                lowpass(eps_u[i], self.prefilter_h, T)[w0:],
                lags,
                threshold,
                bartlett_max_lag=opt["bartlett_max_lag"],
                details={"unique_fraction": unique},
            )
        figures["oe_fit_percent"] = fits
        figures["oe_nfev_total"] = nfev
        figures["oe_orders"] = orders
        return out


@hookimpl
def mpm_register_detectors(register: Any) -> None:
    """Register ``partial_correlation``."""
    register(
        DetectorSpec(
            "partial_correlation",
            PartialCorrelation,
            "partial correlation of residuals with set-point-driven MV components "
            "(paper section 4); partialling 'model' (default) or the paper's OE order 3",
        )
    )
