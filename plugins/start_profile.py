"""Standard errors of the elements that carry the uncertainty of a late drift's start.

Why: a drift that starts inside the window (:mod:`plugins.noise_model`) has its start
estimated by a scan and then held; the step column at the start is its derivative,
so the start's *local* uncertainty reaches the standard errors. But the controller
moves the MVs against the drift, so where the drift is shallow the profile over the
start is flat and rugged, with separate basins, and the element estimates move with
the start far beyond the tangent's reach: a perfect model under a PSE ramp from
1.19 h got its start at 1.04 h, and g11's ``k, a, th`` 3.2, 4.2 and 4.6 standard
errors off, while a start at 1.25 h (deviance 7.7, inside the 3-standard-error
region) gave all three within 1.

What: the start's profile. At the starts of the scan's range (every
:data:`STRIDE` samples, outwards from the estimate in both directions, the elements
re-fitted at each point by one Gauss-Newton step warm-started from the neighbouring
point, under the installed noise model) the deviance ``D(s) = n log(V(s) / V_min)``
and the elements' estimate ``x(s)``. Quadratic in the elements at each start (their
standard errors ``se`` as at the estimate), the profile deviance of a parameter is
``min_s D(s) + (x_p - x_p(s))^2 / se_p^2``, so its region of ``m`` standard errors is
the union over the starts of ``x_p(s) +- se_p sqrt(m^2 - D(s))``. The reported
standard error is the least one whose ``+- m`` covers the hull of that region for
each ``m`` in :data:`plugins.delay_profile.LEVELS` (the delay profile's rule), never
below ``se``. A sharp start (a steep drift) leaves every figure as it was. The
estimate is not moved to a better start the scan may find.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from plugins.delay_profile import LEVELS, STOP_DEVIANCE
from plugins.least_squares import lsq
from plugins.noise_model import DRIFT_STARTS, nuisance_columns

if TYPE_CHECKING:
    from plugins.row_fit import FloatArray, RowFit

__all__ = ["STRIDE", "start_standard_errors"]

STRIDE = 2
"""Samples between the starts scanned (finer than the profile's ruggedness, about
ten samples in trials)."""


def _chain(
    fit: RowFit, x: FloatArray, terms: Sequence[str], starts: FloatArray, v_stop: float
) -> tuple[list[float], list[FloatArray]]:
    """Profiled sums of squares and estimates along ``starts`` (h, in order), each
    warm-started from the previous point's; ends after the first above ``v_stop``."""
    rss: list[float] = []
    xs: list[FloatArray] = []
    cur = x.copy()
    for s in starts:
        fit.nuisance = nuisance_columns(fit.t_h, terms, float(s))
        e, J = fit.whitened(cur)
        v = float(e @ e)
        trial = np.clip(cur + lsq(J, e), fit.lower, fit.upper)
        e_t, _ = fit.whitened(trial)
        if float(e_t @ e_t) < v:
            cur, v = trial, float(e_t @ e_t)
        rss.append(v)
        xs.append(cur)
        if v > v_stop:
            break
    return rss, xs


def start_standard_errors(
    fit: RowFit, x: FloatArray, se: FloatArray, terms: Sequence[str], start_h: float
) -> tuple[FloatArray, dict[str, Any]]:
    """Standard errors (scaled) of ``fit``'s free parameters at ``x`` with the start
    ``start_h`` (h after the window's first sample) of the installed late drift
    (``terms``) profiled (module docstring); ``se`` are the figures at that start.

    Returns them and the details: the start, the hulls (h) of its profile regions of
    1, 2 and 3 standard errors' worth, the starts scanned and the factor by which
    each parameter's standard error grew.
    """
    installed = fit.nuisance
    e, _ = fit.whitened(x)
    v_hat, n = float(e @ e), len(e)
    since = fit.t_h - fit.t_h[0]
    span = float(since[-1])
    grid = since[(since >= DRIFT_STARTS[0] * span) & (since <= DRIFT_STARTS[-1] * span)][::STRIDE]
    v_stop = v_hat * math.exp(STOP_DEVIANCE / max(n, 1))
    up, down = grid[grid > start_h], grid[grid < start_h][::-1]
    rss_up, x_up = _chain(fit, x, terms, up, v_stop)
    rss_down, x_down = _chain(fit, x, terms, down, v_stop)
    fit.nuisance = installed
    starts = np.concatenate([[start_h], down[: len(rss_down)], up[: len(rss_up)]])
    rss = np.array([v_hat, *rss_down, *rss_up])
    xs = np.array([x, *x_down, *x_up])
    dev = n * np.log(np.maximum(rss, 1e-300) / max(float(rss.min()), 1e-300))
    out = np.array(se, dtype=np.float64)
    regions: dict[str, list[float]] = {}
    for m in LEVELS:
        inside = dev <= m * m
        regions[f"{m:g}"] = [float(starts[inside].min()), float(starts[inside].max())]
        half = np.sqrt(m * m - dev[inside])[:, None] * se[None, :]
        lo = np.min(xs[inside] - half, axis=0)
        hi = np.max(xs[inside] + half, axis=0)
        reach = np.maximum(x - lo, hi - x) / m
        out = np.where(np.isfinite(out), np.maximum(out, reach), out)
    details = {
        "start_h": start_h,
        "regions_h": regions,
        "starts_scanned": len(starts),
        "se_factor": {
            f"{p.element}.{p.name}": float(o / s) if s > 0 and math.isfinite(o) else 1.0
            for p, o, s in zip(fit.params, out, se, strict=True)
        },
    }
    return out, details
