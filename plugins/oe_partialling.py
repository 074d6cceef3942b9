"""The ``"oe"`` partialling of ``partial_correlation``: the paper's construction.

MV ``i``'s set-point-driven component ``u_i^r`` and the residual ``e_j`` are each
purged of the other MVs' ``u^r`` by output-error models (:mod:`plugins.oe_fit`), then
low-passed and purged of the drift columns as the detector's options say (neither by
default) and correlated. An element the test calls "ok" is tested again with a
material gain error added to its residual (:mod:`plugins.correlation_power`). The
``"model"`` variant's pieces are in :mod:`plugins.model_partialling`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from monitor.types import ElementVerdict
from monitor.window import Window
from plugins.correlation_power import material_error, powered
from plugins.correlation_stats import (
    correlation_verdict,
    insufficient_verdict,
    lowpass,
    partial_out,
    unique_fraction,
)
from plugins.oe_fit import fit_oe

if TYPE_CHECKING:
    from plugins.partial_correlation import PartialCorrelationOptions

__all__ = ["OEHost", "OETest", "oe_elements"]

FloatArray = NDArray[np.float64]


class OEHost(Protocol):
    """What the ``"oe"`` test reads of its detector (:mod:`plugins.partial_correlation`)."""

    @property
    def options(self) -> PartialCorrelationOptions: ...

    @property
    def prefilter_h(self) -> float: ...

    @property
    def oe_orders(self) -> dict[str, int]: ...

    def drift_columns(self, window: Window) -> FloatArray: ...

    def null_bound(
        self, window: Window, n: int
    ) -> Callable[[FloatArray, FloatArray, FloatArray], float] | None: ...


def oe_elements(
    detector: OEHost,
    window: Window,
    ur: FloatArray,
    e: FloatArray,
    zero_e: list[bool],
    ok: list[bool],
    names: dict[tuple[int, int], str],
    lags: list[int],
    figures: dict[str, Any],
) -> dict[str, ElementVerdict]:
    """The element verdicts of the ``"oe"`` partialling (figures filled in as a side effect)."""
    opt, T = detector.options, window.sample_time_h
    threshold = opt.threshold
    orders = detector.oe_orders
    w0 = opt.warmup_samples
    n_mv = ur.shape[1]
    moving = [bool(np.any(ur[:, i])) for i in range(n_mv)]
    drift = detector.drift_columns(window)[w0:]
    null = detector.null_bound(window, len(drift))
    fits: dict[str, float] = {}
    nfev = 0
    eps_u: dict[int, FloatArray] = {}
    for i in range(n_mv):
        if not (ok[i] and moving[i]):
            continue
        inputs = [ur[:, m] for m in range(n_mv) if m != i and moving[m]]
        fit = fit_oe(ur[:, i], inputs, max_nfev=opt.oe_max_nfev, **orders)
        eps_u[i] = ur[:, i] - fit.yhat
        fits[f"u:{window.model.mv_names[i]}"] = fit.fit_percent
        nfev += fit.nfev
    out: dict[str, ElementVerdict] = {}
    for (j, i), name in names.items():
        if i not in eps_u:
            reason = "MV failed the excitation check" if not ok[i] else "MV's u^r is zero"
            out[name] = insufficient_verdict(threshold, reason)
            continue
        unique = unique_fraction(eps_u[i][w0:], ur[w0:, i])
        if unique < 1e-12:
            out[name] = insufficient_verdict(threshold, "MV's u^r is explained by the others")
            continue
        inputs = [ur[:, m] for m in range(n_mv) if m != i and moving[m]]
        side_u = partial_out(lowpass(eps_u[i], detector.prefilter_h, T)[w0:], drift)
        test = OETest(detector, inputs, side_u, drift, null, lags, T)
        verdict = test.verdict(None if zero_e[j] else e[:, j], unique_fraction=unique)
        if "oe_fit_percent" in verdict.details:
            fits[f"e:{name}"] = verdict.details["oe_fit_percent"]
        if verdict.verdict == "ok":  # only with power: would a material error show?
            base = np.zeros(len(e)) if zero_e[j] else e[:, j]
            verdict = powered(verdict, test.verdict(base + material_error(window, j, i)))
        nfev += test.nfev
        out[name] = verdict
    figures["oe_fit_percent"] = fits
    figures["oe_nfev_total"] = nfev
    figures["oe_orders"] = orders
    return out


class OETest:
    """The ``"oe"`` test of one element, on a given residual: OE-partial it on the other
    MVs' ``u^r``, then correlate with the element's partialled ``eps_u``."""

    def __init__(
        self,
        detector: OEHost,
        inputs: list[FloatArray],
        side_u: FloatArray,
        drift: FloatArray,
        null: Callable[[FloatArray, FloatArray, FloatArray], float] | None,
        lags: list[int],
        sample_time_h: float,
    ) -> None:
        self.d, self.inputs, self.side_u, self.drift = detector, inputs, side_u, drift
        self.null, self.lags, self.T, self.nfev = null, lags, sample_time_h, 0

    def verdict(self, residual: FloatArray | None, **details: Any) -> ElementVerdict:
        """``residual`` None: a numerically zero residual (nothing to correlate)."""
        opt = self.d.options
        orders = self.d.oe_orders
        w0 = opt.warmup_samples
        if residual is None:
            eps_e = np.zeros(len(self.side_u) + w0)
        else:
            fit = fit_oe(residual, self.inputs, max_nfev=opt.oe_max_nfev, **orders)
            eps_e = residual - fit.yhat
            self.nfev += fit.nfev
            details["oe_fit_percent"] = fit.fit_percent
        side_e = partial_out(lowpass(eps_e, self.d.prefilter_h, self.T)[w0:], self.drift)
        null = None if residual is None else self.null
        bound = None if null is None else null(side_e, self.side_u, self.drift)
        return correlation_verdict(
            side_e,
            self.side_u,
            self.lags,
            opt.threshold,
            bartlett_max_lag=opt.bartlett_max_lag,
            level=opt.bound_level,
            details=details,
            null_bound=bound,
            partialled=self.drift.shape[1] if opt.partial_dof else 0,
        )
