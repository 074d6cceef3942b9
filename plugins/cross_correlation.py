"""Detector ``cross_correlation``: the baseline the paper improves on.

For CV ``j`` and MV ``i`` (element ``gji``): the largest ``|rho(e_j(t), u_i(t - k))|``
over the causal lags, ``e_j = y_j - yhat_j`` the residual and ``u_i`` the *raw
measured* MV (mean removed), with no partialling and no set-point-driven component.
Under feedback the MV carries the noise the controller rejects and the MVs move
together, so this test over-flags and mislocates; it ships as the reference the
partial correlation detector is judged against.

* Lag 0 is never used: the MPC computes ``u[k]`` from ``y[k]``, so the noise in
  ``e[k]`` correlates with ``u[k]`` whatever the model.
* ``prewhiten = "ar"`` fits an AR model to each mean-removed ``u_i`` by least squares
  and passes **both** ``u_i`` and ``e_j`` through the same whitening filter
  ``A_i(q) = 1 - a_1 q^-1 - ... - a_p q^-p`` (Box and Jenkins' prewhitening: the
  filtered pair's correlation is then proportional to the impulse response).
* The bound is Bartlett's (:mod:`plugins.correlation_stats`) at the lag of the
  largest ``|correlation|``. "mismatch": the score exceeds both ``threshold`` and the
  bound; "ok" only when a material error added to the residual would have been seen
  (:mod:`plugins.correlation_power`); otherwise "inconclusive".
* A warm-up drops the first samples of the residual (simulated over the whole
  window) and of the MVs.

An element whose MV failed the excitation check is "insufficient_excitation"; a
residual that is zero to rounding (plant = model, no noise) scores 0. Options:
:class:`CrossCorrelationOptions` (``[analysis.detectors.cross_correlation]``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from monitor import hookimpl
from monitor.plugin_options import PluginOptions, choice, given_or_default, number, option
from monitor.types import DetectionResult, DetectorSpec, ElementVerdict, ExcitationResult
from monitor.window import Window
from plugins.correlation_power import material_error, powered
from plugins.correlation_stats import (
    correlation_verdict,
    insufficient_verdict,
    is_negligible,
    lag_range,
    whitening_filter,
)

__all__ = ["CrossCorrelation", "CrossCorrelationOptions", "whitening_filter"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CrossCorrelationOptions(PluginOptions):
    """Options of ``cross_correlation``.

    Attributes
    ----------
    threshold : float
        Correlation above which (and above the bound) an element is a mismatch, in [0, 1].
    lags : (int, int)
        First and last lag, samples; ``1 <= first <= last`` (the largest model delay
        is 23 samples).
    prewhiten : "none" | "ar"
        Prewhitening of both series by the MV's AR filter (module docstring).
    ar_order : int
        Order of that AR filter.
    bartlett_max_lag : int or None
        Truncation ``M`` of Bartlett's sum, samples; ``None`` is ``N // 2``.
    warmup_samples : int
        Samples dropped from the start of the window.
    """

    plugin = "cross_correlation"
    threshold: float = option(0.4, number(0.0, 1.0))
    lags: tuple[int, int] = option((1, 60), lag_range)
    prewhiten: str = option("none", choice("none", "ar"))
    ar_order: int = option(10, number(1, 200, integer=True))
    bartlett_max_lag: int | None = option(None, number(1, integer=True, optional=True))
    warmup_samples: int = option(0, number(0, integer=True))


class CrossCorrelation:
    """The ``cross_correlation`` baseline detector (module docstring)."""

    name = "cross_correlation"

    def __init__(self, options: CrossCorrelationOptions | None = None) -> None:
        self.options = given_or_default(CrossCorrelationOptions, options)

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> CrossCorrelation:
        """The detector with the options of its configuration table."""
        return cls(CrossCorrelationOptions.parse(table))

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        """A verdict for every element of ``window`` (module docstring), with figures."""
        opt = self.options
        first, last = opt.lags
        lags = list(range(first, last + 1))
        threshold, warmup = opt.threshold, opt.warmup_samples
        mvs, cvs = window.model.mv_names, window.model.cv_names
        names = {(j, i): f"g{j + 1}{i + 1}" for j in range(len(cvs)) for i in range(len(mvs))}
        figures: dict[str, Any] = {
            "lags": [first, last],
            "prewhiten": opt.prewhiten,
            "ar_order": opt.ar_order if opt.prewhiten == "ar" else None,
            "bartlett_max_lag": opt.bartlett_max_lag,
            "warmup_samples": warmup,
            "n_samples": window.n_samples - warmup,
        }
        elements: dict[str, ElementVerdict] = {}
        if window.n_samples - warmup < 2 * last + 10:
            reason = f"{window.n_samples - warmup} samples after warm-up: too few for lag {last}"
            elements = {n: insufficient_verdict(threshold, reason) for n in names.values()}
            return self._result(excitation, elements, figures)
        e, du = window.residuals[warmup:], window.du[warmup:]
        level = np.abs(window.y0) + window.y[warmup:].std(axis=0)
        filters: dict[int, FloatArray] = {}
        for (j, i), name in names.items():
            if not (mvs[i] in excitation.per_mv and excitation.mv_ok(mvs[i])):
                elements[name] = insufficient_verdict(threshold, "MV failed the excitation check")
                continue
            u = du[:, i] - du[:, i].mean()
            if not np.any(u):
                elements[name] = insufficient_verdict(threshold, "MV does not move")
                continue
            x = np.zeros(len(u)) if is_negligible(e[:, j], float(level[j])) else e[:, j]
            x_err = x  # the residual with a material error added, if "ok" needs checking
            if opt.prewhiten == "ar":
                if i not in filters:
                    filters[i] = whitening_filter(u, opt.ar_order)
                u = signal.lfilter(filters[i], [1.0], u)
                x = signal.lfilter(filters[i], [1.0], x)
            verdict = correlation_verdict(
                x, u, lags, threshold, bartlett_max_lag=opt.bartlett_max_lag
            )
            if verdict.verdict == "ok":  # only with power: would a material error show?
                x_err = x_err + material_error(window, j, i)[warmup:]
                if opt.prewhiten == "ar":
                    x_err = signal.lfilter(filters[i], [1.0], x_err)
                with_error = correlation_verdict(
                    x_err, u, lags, threshold, bartlett_max_lag=opt.bartlett_max_lag
                )
                verdict = powered(verdict, with_error)
            elements[name] = verdict
        return self._result(excitation, elements, figures)

    def _result(
        self,
        excitation: ExcitationResult,
        elements: dict[str, ElementVerdict],
        figures: dict[str, Any],
    ) -> DetectionResult:
        first, last = self.options.lags
        white = " after AR prewhitening of both" if self.options.prewhiten == "ar" else ""
        meaning = (
            f"largest |correlation| over lags {first}..{last} samples between the residual e_j "
            f"and the raw measured MV u_i (mean removed){white}; no partialling"
        )
        return DetectionResult(
            detector=self.name,
            excitation=excitation,
            elements=elements,
            score_meaning=meaning,
            figures=figures,
        )


@hookimpl
def mpm_register_detectors(register: Any) -> None:
    """Register ``cross_correlation``."""
    register(
        DetectorSpec(
            "cross_correlation",
            CrossCorrelation.from_config,
            "baseline: plain correlation of residuals with the raw MVs (no partialling)",
        )
    )
