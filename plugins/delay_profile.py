"""Profile-likelihood standard errors of the element delays, for the element updaters.

Why: the objective is continuous in a delay ``th`` but only piecewise smooth (its
slope jumps where ``th`` crosses a whole sample), and where the data barely identify
the element (a weak response under a random walk plus a ramp) it is flat and rugged
over much of ``[0, max_delay_h]``, with local minima. The sandwich standard error
comes from the local curvature inside one sample interval and then says nothing
about how far the delay could be: a PSE random walk (0.002-0.005/sqrt(h)) plus ramp
with a g11 mismatch (or none) gave th an rms z-score of 3.1 over 48 windows (single
ones up to 10.6) while k and a were right.

What: for each free delay, the profile deviance under the fitted noise model,

    D(th) = n log(V(th) / V_min),  V(th) = min over the other parameters of
    sum (L(q) e)^2 with the level and drift columns projected out,

(``n`` prefiltered samples; the Gaussian likelihood ratio of the chosen noise model,
with its variance profiled too) is evaluated at the whole samples of the delay's
range. ``{th : D(th) <= m^2}`` is the profile-likelihood region of ``m`` standard
errors' worth (68.3, 95.4, 99.7 % for m = 1, 2, 3). The delay's standard error is
the least ``s`` for which ``th_hat +- m s`` covers the hull of each of the three
regions (a profile with a long flat shoulder gets the se its far region needs, so
that 2 and 3 standard errors read right too), or the local sandwich figure where
that is larger: a region inside the neighbouring whole samples is below the grid's
resolution, where the local curvature is the better figure. With a quadratic
profile all of these agree.

A delay means nothing without a response: where the element itself is not
significant at ``m`` standard errors (its deviance with the gain at zero, the other
parameters at the estimate, below the chi-square quantile with one degree of
freedom per free parameter of the element, since under a zero gain its pole and
delay are unidentified and the statistic is a maximum over them), its region of
``m`` standard errors is the delay's whole range. Without this a fast-pole element
fitting one feature at one delay (a gain 2 se from zero) got a sharp profile 60
samples from the truth (z 20). The regions are reported (``delay_profile`` in the
row's details).

Cost: the other parameters are re-fitted at each point by one Gauss-Newton step
warm-started from the neighbouring point (the scan walks outwards from the estimate
in both directions; more steps changed no standard error in trials), two residual
evaluations a point; a direction ends at the range's bound or once the deviance
passes :data:`STOP_DEVIANCE`. Not done: the estimate is not moved to a better
whole-sample delay the scan may find (such a point is a different basin of a nearly
unidentified element, often with a far-off pole; its standard errors are then large
anyway).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import stats

from plugins.least_squares import lsq

if TYPE_CHECKING:
    from plugins.row_fit import FloatArray, RowFit

__all__ = ["LEVELS", "DelayProfile", "delay_profiles", "delay_standard_errors"]

LEVELS = (1.0, 2.0, 3.0)
"""Standard errors' worth of the profile regions the reported one must cover: the
region ``D <= m^2`` is the profile-likelihood interval of level 68.3, 95.4, 99.7 %."""

GN_STEPS = 1
"""Gauss-Newton steps of the other parameters at each grid point (warm-started)."""

STOP_DEVIANCE = 100.0
"""A scan direction ends where the deviance passes this (ten standard errors): a
second region beyond such a wall is not looked for."""


@dataclass(frozen=True)
class DelayProfile:
    """The profile of one free delay around an estimate.

    Attributes
    ----------
    index : position of the delay among the fit's free parameters.
    th : the estimate (scaled: samples).
    bounds : the delay's bounds (samples).
    grid : (m,) whole-sample delays scanned, ascending (samples).
    rss : (m,) profiled prefiltered sum of squares at each.
    v_hat, n : the estimate's prefiltered sum of squares and its number of samples.
    absent : deviance of the row with this element switched off (gain 0, the other
        parameters at the estimate) against the estimate.
    df : the element's free parameters (its joint region's degrees of freedom).
    """

    index: int
    th: float
    bounds: tuple[float, float]
    grid: FloatArray
    rss: FloatArray
    v_hat: float
    n: int
    absent: float
    df: int

    def deviance(self) -> tuple[FloatArray, float]:
        """Deviance at each grid point and at the estimate, against the least of them."""
        v_min = max(min(self.v_hat, float(self.rss.min(initial=math.inf))), 1e-300)
        dev = self.n * np.log(np.maximum(self.rss, 1e-300) / v_min)
        return dev, self.n * math.log(max(self.v_hat, 1e-300) / v_min)

    def identified(self, level: float) -> bool:
        """Whether the element's joint region of ``level`` standard errors' worth
        (``df`` degrees of freedom) excludes a zero gain; if not, no delay is."""
        p = 2.0 * float(stats.norm.sf(level))
        return self.absent > float(stats.chi2.isf(p, self.df))

    def region(self, level: float = 1.0) -> tuple[float, float]:
        """Hull ``(lo, hi)`` (samples) of the profile region ``D <= level**2`` with the
        estimate in it; the whole range where the element is not identified at ``level``."""
        if not self.identified(level):
            return self.bounds
        dev, _ = self.deviance()
        inside = self.grid[dev <= level**2]
        if not len(inside):
            return self.th, self.th
        return min(self.th, float(inside.min())), max(self.th, float(inside.max()))

    def se(self, local: float) -> float:
        """The delay's standard error (samples): the least ``s`` with ``th +- m s``
        covering the region of ``m`` standard errors for m in :data:`LEVELS`, or
        ``local`` (the sandwich figure) where that is larger."""
        reach = 0.0
        for m in LEVELS:
            lo, hi = self.region(m)
            reach = max(reach, max(self.th - lo, hi - self.th) / m)
        return max(reach, local) if math.isfinite(local) else local


def _chain(fit: RowFit, x: FloatArray, i: int, points: FloatArray, v_stop: float) -> FloatArray:
    """Profiled sums of squares along ``points`` (in order) for delay ``i``, each
    point's other parameters warm-started from the previous point's; the chain ends
    after the first point whose sum of squares exceeds ``v_stop``."""
    free = np.array([j for j in range(len(x)) if j != i], dtype=int)
    rss: list[float] = []
    prev = x.copy()
    for d in points:
        cur = prev.copy()
        cur[i] = d
        e, J = fit.whitened(cur)
        v = float(e @ e)
        for _ in range(GN_STEPS if len(free) else 0):
            trial = cur.copy()
            trial[free] = np.clip(cur[free] + lsq(J[:, free], e), fit.lower[free], fit.upper[free])
            e_t, J_t = fit.whitened(trial)
            v_t = float(e_t @ e_t)
            if not v_t < v:
                break
            cur, e, J, v = trial, e_t, J_t, v_t
        rss.append(v)
        prev = cur
        if v > v_stop:
            break
    return np.array(rss)


def delay_profiles(fit: RowFit, x: FloatArray) -> list[DelayProfile]:
    """The profile of every free delay of ``fit`` around the estimate ``x`` (scaled).

    Each delay is scanned at the whole samples of its bounds, outwards from the
    estimate in both directions (the other parameters, including other delays of the
    row, re-fitted at each point under ``fit``'s installed noise model), until the
    deviance against the estimate passes :data:`STOP_DEVIANCE` or the bound.
    """
    e, _ = fit.whitened(x)
    v_hat, n = float(e @ e), len(e)
    v_stop = v_hat * math.exp(STOP_DEVIANCE / max(n, 1))
    out = []
    for i, p in enumerate(fit.params):
        if p.name != "th":
            continue
        grid = np.arange(math.ceil(fit.lower[i] - 1e-9), math.floor(fit.upper[i] + 1e-9) + 1.0)
        up, down = grid[grid > x[i]], grid[grid <= x[i]][::-1]
        rss_up = _chain(fit, x, i, up, v_stop)
        rss_down = _chain(fit, x, i, down, v_stop)
        own = [j for j, q in enumerate(fit.params) if q.element == p.element]
        off = x.copy()
        off[[j for j in own if fit.params[j].name == "k"]] = 0.0
        e_off = fit.whiten(fit.residual(off)[0])
        out.append(
            DelayProfile(
                index=i,
                th=float(x[i]),
                bounds=(float(fit.lower[i]), float(fit.upper[i])),
                grid=np.concatenate([down[: len(rss_down)][::-1], up[: len(rss_up)]]),
                rss=np.concatenate([rss_down[::-1], rss_up]),
                v_hat=v_hat,
                n=n,
                absent=n * math.log(max(float(e_off @ e_off), 1e-300) / max(v_hat, 1e-300)),
                df=len(own),
            )
        )
    return out


def delay_standard_errors(
    fit: RowFit, x: FloatArray, local_se: FloatArray
) -> tuple[FloatArray, dict[str, Any]]:
    """Standard errors of ``fit``'s free parameters at the estimate ``x`` (scaled):
    ``local_se`` (the sandwich figures) with each free delay's replaced by its
    profile's (:meth:`DelayProfile.se`); and per delay (``"<element>.th"``) the hulls
    (h) of the regions of 1, 2 and 3 standard errors (``regions_h``), the local se
    (``local_se_h``), the estimate's deviance against the best whole-sample delay,
    the deviance of the element switched off (``element_deviance``) and the number of
    delays scanned.
    """
    se = np.array(local_se, dtype=np.float64)
    details: dict[str, Any] = {}
    for prof in delay_profiles(fit, x):
        p = fit.params[prof.index]
        se[prof.index] = prof.se(float(local_se[prof.index]))
        details[f"{p.element}.th"] = {
            "regions_h": {f"{m:g}": [v * p.scale for v in prof.region(m)] for m in LEVELS},
            "local_se_h": float(local_se[prof.index]) * p.scale,
            "deviance_at_estimate": prof.deviance()[1],
            "element_deviance": prof.absent,
            "grid_points": len(prof.grid),
        }
    return se, details
