"""Detector ``cross_correlation``: the baseline the paper improves on.

For CV ``j`` and MV ``i`` (element ``gji``): the plain lagged correlation of the
residual ``e_j = y_j - yhat_j`` with the *raw measured* MV ``u_i``, no partialling and
no set-point-driven component. Under feedback the MV carries the noise the controller
rejects, and the MVs move together, so this test is expected to over-flag and to
mislocate (the noise the controller feeds back correlates with the raw MVs); it
ships as the reference the partial correlation detector is judged against.

Pinned defaults:

* analysis window: the whole window (``warmup_samples = 0``; a warm-up, if set, drops
  the first samples of the residual, simulated over the whole window, and of the MVs);
* signals: ``e_j`` and ``u_i - mean(u_i)`` (MV deviations), no prefilter;
* ``prewhiten = "none"``; ``"ar"`` fits an AR model of order ``ar_order = 10`` to each
  mean-removed ``u_i`` by least squares and passes **both** ``u_i`` and ``e_j`` through
  the same whitening filter ``A_i(q) = 1 - a_1 q^-1 - ... - a_p q^-p`` (Box and
  Jenkins' prewhitening: the correlation of the filtered pair is then proportional
  to the impulse response from ``u_i`` to ``e_j``);
* lags ``lags = [1, 60]`` samples; lag 0 is never used (the MPC computes ``u[k]`` from
  ``y[k]``, so the noise in ``e[k]`` correlates with ``u[k]``);
* bound: Bartlett's formula with ``M = N // 2`` (:mod:`plugins.correlation_stats`),
  the bound at the lag of the largest ``|correlation|``;
* ``threshold = 0.4``; "mismatch" when the score exceeds both threshold and bound.

An element whose MV failed the excitation check is "insufficient_excitation"; a
residual that is zero to rounding (plant = model, no noise) scores 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from monitor import hookimpl
from monitor.types import DetectionResult, DetectorSpec, ElementVerdict, ExcitationResult
from monitor.window import Window
from plugins.correlation_power import material_error, powered
from plugins.correlation_stats import (
    choice,
    correlation_verdict,
    insufficient_verdict,
    is_negligible,
    lag_range,
    number,
    read_options,
    whitening_filter,
)

__all__ = ["CrossCorrelation", "whitening_filter"]

FloatArray = NDArray[np.float64]


CHECKS: dict[str, tuple[Any, Any]] = {
    "threshold": (0.4, number(0.0, 1.0)),
    "lags": ((1, 60), lag_range),
    "prewhiten": ("none", choice("none", "ar")),
    "ar_order": (10, number(1, 200, integer=True)),
    "bartlett_max_lag": (None, number(1, integer=True, optional=True)),
    "warmup_samples": (0, number(0, integer=True)),
}


class CrossCorrelation:
    """The ``cross_correlation`` baseline detector (module docstring)."""

    name = "cross_correlation"

    def __init__(self, options: Mapping[str, Any] | None = None) -> None:
        self.options = read_options(self.name, options or {}, CHECKS)

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        opt = self.options
        first, last = opt["lags"]
        lags = list(range(first, last + 1))
        threshold, warmup = opt["threshold"], opt["warmup_samples"]
        mvs, cvs = window.model.mv_names, window.model.cv_names
        names = {(j, i): f"g{j + 1}{i + 1}" for j in range(len(cvs)) for i in range(len(mvs))}
        figures: dict[str, Any] = {
            "lags": [first, last],
            "prewhiten": opt["prewhiten"],
            "ar_order": opt["ar_order"] if opt["prewhiten"] == "ar" else None,
            "bartlett_max_lag": opt["bartlett_max_lag"],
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
            if opt["prewhiten"] == "ar":
                if i not in filters:
                    filters[i] = whitening_filter(u, opt["ar_order"])
                u = signal.lfilter(filters[i], [1.0], u)
                x = signal.lfilter(filters[i], [1.0], x)
            verdict = correlation_verdict(
                x, u, lags, threshold, bartlett_max_lag=opt["bartlett_max_lag"]
            )
            if verdict.verdict == "ok":  # only with power: would a material error show?
                x_err = x_err + material_error(window, j, i)[warmup:]
                if opt["prewhiten"] == "ar":
                    x_err = signal.lfilter(filters[i], [1.0], x_err)
                with_error = correlation_verdict(
                    x_err, u, lags, threshold, bartlett_max_lag=opt["bartlett_max_lag"]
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
        first, last = self.options["lags"]
        white = " after AR prewhitening of both" if self.options["prewhiten"] == "ar" else ""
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
            CrossCorrelation,
            "baseline: plain correlation of residuals with the raw MVs (no partialling)",
        )
    )
