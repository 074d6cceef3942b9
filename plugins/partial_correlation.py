"""Detector ``partial_correlation``: the paper's partial correlation test and a variant.

For CV ``j`` and MV ``i`` (element ``gji``) it correlates what is left of the residual
``e_j = y_j - yhat_j`` with what is left of MV ``i``'s set-point-driven component once
both are purged of the other MVs' set-point-driven components. Score:
``max_k |rho(eps_e(t), eps_u(t - k))|`` over the causal lags, flagged above
``threshold`` and above the significance bound. Two ways to purge (``partialling``):

``"oe"`` -- the paper's construction (Olivier and Craig 2013, eq. 24-27; Badwe et al.
    2009): ``eps_u_i = u_i^r - G_ui(q) u~^r`` and ``eps_e_j = e_j - G_ej(q) u~^r``,
    ``u~^r`` the ``u^r`` of the other MVs, ``G`` output-error models of orders
    ``oe_nb``, ``oe_nf``, ``oe_nk``, one ``B/F`` per input (:mod:`plugins.oe_partialling`).
    On one set-point step every ``u^r`` is a filtered copy of that step and the OE
    models reproduce the residual's set-point-driven part from the other MVs, so little
    is left to correlate (``ur_condition_number``, ``unique_fraction``,
    ``oe_fit_percent`` show it).
``"model"`` -- a variant, not the paper's method. The MV side is ``x_ji = ghat_ji
    u_i^r`` (MV ``i``'s set-point-driven component through the controller's own
    element: the direction a gain error of ``gji`` moves ``e_j``); both sides are
    purged by least squares of the row's other elements' gain, pole and delay
    sensitivities (``sensitivities``; pole ones left out for near-integrators, delay
    ones where ``th = 0``) and of a drift: a level, Legendre polynomials up to
    ``drift_degree`` and hinges ``max(t - t_k, 0)`` every ``drift_knots_h`` h (ramps
    that start mid-window, the slow part of random walks), after a first-order low-pass
    of both sides (``prefilter_h``). ``details.gain_error_rel`` is the lag-0 partial
    regression coefficient, an estimate of ``k_true / k - 1``.

Bound (both variants; :mod:`plugins.correlation_stats`): ``"bartlett"`` is Bartlett's
lag-by-lag bound for two autocorrelated series at ``bound_level`` (nine elements are
tested per window, hence a level above 99 %); with ``partial_dof`` the columns
partialled by least squares count as degrees of freedom used (the ``oe`` variant's
fitted models are not a projection on given columns and are not counted).
``"surrogate"`` is the ``bound_level`` quantile of the largest correlation over all
lags under ``H0``, from ``null_draws`` phase-randomised copies of the purged residual
side, each purged like the residual side (:func:`plugins.correlation_stats.surrogate_bound`);
the phases are seeded by the window's data, so a window always gets the same verdict.
Every bound is at most 1. "ok" only when a material error would have been seen
(:mod:`plugins.correlation_power`).

An element whose MV failed the excitation check, or whose MV side is zero or wholly
explained by the others, is "insufficient_excitation"; a residual that is zero to
rounding scores 0. Figures: ``ur_condition_number``, ``ur_explained``, per element
``unique_fraction`` (``var(eps_u) / var(MV side)``) and ``collinear_elements`` (under
:data:`COLLINEAR`). Options: :class:`PartialCorrelationOptions`
(``[analysis.detectors.partial_correlation]``).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor import hookimpl
from monitor.plugin_options import PluginOptions, choice, given_or_default, number, option
from monitor.types import DetectionResult, DetectorSpec, ElementVerdict, ExcitationResult
from monitor.window import Window
from plugins.correlation_stats import (
    correlation_verdict,
    insufficient_verdict,
    is_negligible,
    lag_range,
    lowpass,
    orthonormal_basis,
    partial_out,
    random_phases,
    surrogate_bound,
    unique_fraction,
)
from plugins.model_partialling import SENSITIVITIES, model_regressors, with_power
from plugins.oe_partialling import oe_elements
from plugins.setpoint_driven import project_on_setpoints

__all__ = ["PartialCorrelation", "PartialCorrelationOptions"]

FloatArray = NDArray[np.float64]

MODEL_PREFILTER_H = 0.05
"""The ``"model"`` variant's low-pass time constant, h (``prefilter_h`` unset)."""
MODEL_DRIFT = (1, 1.0)
"""The ``"model"`` variant's drift: degree of the polynomial and hinge spacing, h
(``drift_degree``, ``drift_knots_h`` unset; the ``"oe"`` variant's are 0: none)."""
COLLINEAR = 0.01
"""Unique fraction under which an element is listed in ``figures.collinear_elements``."""


def _sensitivity_list(value: Any) -> tuple[str, ...]:
    """The check of ``sensitivities``: a list drawn from :data:`SENSITIVITIES`, with gain."""
    if not isinstance(value, list | tuple) or not all(v in SENSITIVITIES for v in value):
        raise ValueError(f"expected a list drawn from {SENSITIVITIES}, got {value!r}")
    if "gain" not in value:
        raise ValueError("the sensitivities must include 'gain'")
    return tuple(str(v) for v in value)


@dataclass(frozen=True)
class PartialCorrelationOptions(PluginOptions):
    """Options of ``partial_correlation`` (``None``: the variant's own value).

    Attributes
    ----------
    partialling : "model" | "oe"
        How both sides are purged (module docstring).
    threshold : float
        Correlation above which (and above the bound) an element is a mismatch, in [0, 1].
    lags : (int, int)
        First and last lag, samples, ``1 <= first <= last``: lag 0 carries the MPC's
        feedback; the last covers the largest model delay (23 samples).
    prefilter_h : float or None
        Low-pass time constant of both sides, h; ``None``: :data:`MODEL_PREFILTER_H`
        under ``"model"``, none under ``"oe"``.
    sensitivities : tuple of "gain", "pole", "delay"
        The other elements' sensitivities purged under ``"model"`` (gain always).
    bartlett_max_lag : int or None
        Truncation ``M`` of Bartlett's sum, samples; ``None`` is ``N // 2``.
    warmup_samples : int
        Samples dropped from the start of the window.
    drift_degree : int or None
        Degree of the drift polynomial; ``None``: :data:`MODEL_DRIFT` under ``"model"``.
    drift_knots_h : float or None
        Spacing of the drift's hinges, h (0: none); ``None`` as for ``drift_degree``.
    bound : "bartlett" | "surrogate"
        The significance bound (module docstring).
    bound_level : float
        Its level (a probability).
    partial_dof : int
        1: count least-squares partialled columns as degrees of freedom used; 0: not.
    null_draws : int
        Phase-randomised copies behind the surrogate bound.
    oe_nb, oe_nf, oe_nk : int
        Orders and input delay (samples) of the ``"oe"`` partialling's models.
    oe_max_nfev : int
        Function evaluations allowed to each OE fit.
    """

    plugin = "partial_correlation"
    partialling: str = option("model", choice("model", "oe"))
    threshold: float = option(0.4, number(0.0, 1.0))
    lags: tuple[int, int] = option((1, 60), lag_range)
    prefilter_h: float | None = option(None, number(0.0, 24.0, optional=True))
    sensitivities: tuple[str, ...] = option(SENSITIVITIES, _sensitivity_list)
    bartlett_max_lag: int | None = option(None, number(1, integer=True, optional=True))
    warmup_samples: int = option(0, number(0, integer=True))
    drift_degree: int | None = option(None, number(0, 6, integer=True, optional=True))
    drift_knots_h: float | None = option(None, number(0.0, 24.0, optional=True))
    bound: str = option("bartlett", choice("bartlett", "surrogate"))
    bound_level: float = option(0.999, number(0.5, 0.9999))
    partial_dof: int = option(1, number(0, 1, integer=True))
    null_draws: int = option(2000, number(100, 100_000, integer=True))
    oe_nb: int = option(3, number(1, 10, integer=True))
    oe_nf: int = option(3, number(1, 10, integer=True))
    oe_nk: int = option(1, number(0, 100, integer=True))
    oe_max_nfev: int = option(40, number(2, 10_000, integer=True))


def _condition_number(ur: FloatArray) -> float | None:
    """2-norm condition number of the centred, unit-norm columns of ``ur`` that move
    (None with fewer than two): how collinear the MVs' set-point-driven parts are."""
    x = ur - ur.mean(axis=0)
    norm = np.linalg.norm(x, axis=0)
    x = x[:, norm > 0] / norm[norm > 0]
    if x.shape[1] < 2:
        return None
    eig = np.linalg.eigvalsh(x.T @ x)
    return float(np.sqrt(eig[-1] / max(eig[0], 1e-300)))


class PartialCorrelation:
    """The ``partial_correlation`` detector (module docstring)."""

    name = "partial_correlation"

    def __init__(self, options: PartialCorrelationOptions | None = None) -> None:
        self.options = given_or_default(PartialCorrelationOptions, options)
        model = self.options.partialling == "model"
        tau = self.options.prefilter_h
        self.prefilter_h: float = (MODEL_PREFILTER_H if model else 0.0) if tau is None else tau
        degree, knots = self.options.drift_degree, self.options.drift_knots_h
        self.drift_degree: int = (MODEL_DRIFT[0] if model else 0) if degree is None else degree
        self.drift_knots_h: float = (MODEL_DRIFT[1] if model else 0.0) if knots is None else knots

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> PartialCorrelation:
        """The detector with the options of its configuration table."""
        return cls(PartialCorrelationOptions.parse(table))

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        """A verdict for every element of ``window`` (module docstring), with figures."""
        opt = self.options
        first, last = opt.lags
        lags = list(range(first, last + 1))
        self._lags = lags
        threshold = opt.threshold
        warmup = opt.warmup_samples
        model = window.model
        mvs, cvs = model.mv_names, model.cv_names
        figures: dict[str, Any] = {
            "partialling": opt.partialling,
            "lags": [first, last],
            "prefilter_h": self.prefilter_h,
            "warmup_samples": warmup,
            "bartlett_max_lag": opt.bartlett_max_lag,
            "drift_degree": self.drift_degree,
            "drift_knots_h": self.drift_knots_h,
            "bound": opt.bound,
            "bound_level": opt.bound_level,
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
        if opt.partialling == "model":
            elements = self._model(window, ur, e, zero_e, ok, names, lags, figures)
        else:
            elements = oe_elements(self, window, ur, e, zero_e, ok, names, lags, figures)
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
        first, last = self.options.lags
        if self.options.partialling == "model":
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

    @property
    def oe_orders(self) -> dict[str, int]:
        """``nb``, ``nf``, ``nk`` of the ``"oe"`` partialling's models."""
        opt = self.options
        return {"nb": opt.oe_nb, "nf": opt.oe_nf, "nk": opt.oe_nk}

    def drift_columns(self, window: Window) -> FloatArray:
        """(N, c) drift columns (no constant): Legendre polynomials of degree 1 to
        ``drift_degree`` over the window and hinges ``max(t - t_k, 0)``, ``t_k`` every
        ``drift_knots_h`` h after the start."""
        t = window.t_h - window.t_h[0]
        span = max(float(t[-1]), 1e-300)
        cols = np.polynomial.legendre.legvander(2.0 * t / span - 1.0, self.drift_degree)[:, 1:]
        if self.drift_knots_h > 0.0:
            knots = np.arange(self.drift_knots_h, span, self.drift_knots_h)
            cols = np.column_stack([cols, np.maximum(t[:, None] - knots[None, :], 0.0)])
        out: FloatArray = cols
        return out

    def null_bound(
        self, window: Window, n: int
    ) -> Callable[[FloatArray, FloatArray, FloatArray], float] | None:
        """``bound(residual_side, mv_side, purged_columns)`` of the surrogate test, or
        None for Bartlett's. One set of random phases per window, seeded by its data."""
        if self.options.bound != "surrogate":
            return None
        data = np.ascontiguousarray(np.column_stack([window.y, window.u]))
        seed = np.frombuffer(hashlib.sha256(data.tobytes()).digest(), dtype=np.uint32)
        phases = random_phases(n, self.options.null_draws, np.random.default_rng(seed))
        level = self.options.bound_level

        def bound(noise: FloatArray, side: FloatArray, purged: FloatArray) -> float:
            basis = orthonormal_basis(purged, n)
            return surrogate_bound(noise, side, self._lags, basis, phases, level=level)

        return bound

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
        threshold = opt.threshold
        regs = model_regressors(window.model, ur, opt.sensitivities)
        w0 = opt.warmup_samples
        regs = {key: lowpass(val, self.prefilter_h, T)[w0:] for key, val in regs.items()}
        ef = lowpass(e, self.prefilter_h, T)[w0:]
        n_mv = window.model.shape[1]
        drift = self.drift_columns(window)[w0:]
        null = self.null_bound(window, len(ef))
        predicted = window.yhat[w0:] - window.yhat[0]
        movement = np.sqrt(np.mean(predicted**2, axis=0))
        out: dict[str, ElementVerdict] = {}
        for (j, i), name in names.items():
            if not ok[i]:
                out[name] = insufficient_verdict(threshold, "MV failed the excitation check")
                continue
            x = regs[(j, i)][:, 0]
            others = [regs[(j, m)] for m in range(n_mv) if m != i]
            z = np.column_stack([drift, *others])
            eps_x = partial_out(x, z)
            unique = unique_fraction(eps_x, x)
            if not np.any(x) or unique < 1e-12:
                reason = "MV's set-point-driven contribution is zero or explained by the others"
                out[name] = insufficient_verdict(threshold, reason)
                continue
            eps_e = np.zeros(len(x)) if zero_e[j] else partial_out(ef[:, j], z)
            gain_error = float(eps_e @ eps_x / (eps_x @ eps_x))
            bound = None if null is None or zero_e[j] else null(eps_e, eps_x, z)
            verdict = correlation_verdict(
                eps_e,
                eps_x,
                lags,
                threshold,
                bartlett_max_lag=opt.bartlett_max_lag,
                level=opt.bound_level,
                details={"unique_fraction": unique, "gain_error_rel": gain_error},
                null_bound=bound,
                partialled=z.shape[1] if opt.partial_dof else 0,
            )
            out[name] = with_power(verdict, x, eps_x, eps_e, movement[j])
        figures["sensitivities"] = list(opt.sensitivities)
        return out


@hookimpl
def mpm_register_detectors(register: Any) -> None:
    """Register ``partial_correlation``."""
    register(
        DetectorSpec(
            "partial_correlation",
            PartialCorrelation.from_config,
            "partial correlation of residuals with set-point-driven MV components "
            "(paper section 4); partialling 'model' (default) or the paper's OE order 3",
        )
    )
