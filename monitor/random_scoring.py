"""The randomized benchmark's rates with confidence intervals, by oracle lambda, and its
must-show criteria.

Every rate carries a 95% Clopper-Pearson (exact binomial) interval. Draws with a material
mismatch (closed-loop truth, :mod:`sim.closed_loop_truth`) are binned by the smallest
oracle lambda of their true elements (:mod:`monitor.localisability`) and each bin's exact
rate is shown beside the oracle's own expected rate, the mean over the bin's draws of the
product of ``Phi(sqrt(lambda) - 3.29)`` over the true elements. The criteria were fixed
before any draw was scored.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from scipy.stats import binomtest

__all__ = [
    "LAMBDA_BINS",
    "MUST_SHOW",
    "by_lambda",
    "check",
    "clopper_pearson",
    "intervals",
    "rate_text",
]

LAMBDA_BINS = ((0.0, 1.0), (1.0, 10.0), (10.0, 25.0), (25.0, 100.0), (100.0, math.inf))
"""Bins of the draw's smallest lambda: [lo, hi)."""
MUST_SHOW = {
    "exact_localisable_lower": 0.90,
    "wrong_element_upper": 0.01,
    "false_alarm_nominal": 0.02,
}
"""The single-window targets: on material draws with lambda >= 25, exact with a 95% lower
bound of at least 90%; draws naming a wrong element with a 95% upper bound of at most 1%;
nominal draws with anything flagged at most 2% (the point estimate)."""


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact binomial confidence interval of ``k`` successes in ``n`` (``(0, 1)`` if none)."""
    if n == 0:
        return 0.0, 1.0
    ci = binomtest(k, n).proportion_ci(level, method="exact")
    return float(ci.low), float(ci.high)


def intervals(figures: dict[str, Any]) -> dict[str, list[float]]:
    """The interval of every ``[count, draws]`` pair among ``figures``, by key."""
    return {
        k: list(clopper_pearson(*v))
        for k, v in figures.items()
        if isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) for x in v)
    }


def rate_text(k: int, n: int) -> str:
    """``k/n (p%, 95% CI lo-hi%)``, or ``-`` for no draws."""
    if not n:
        return "-"
    lo, hi = clopper_pearson(k, n)
    return f"{k}/{n} ({100 * k / n:.1f}%, {100 * lo:.1f}-{100 * hi:.1f})"


def bin_label(lo: float, hi: float) -> str:
    """``<1``, ``1-10``, ..., ``>100``."""
    if lo == 0.0:
        return f"<{hi:g}"
    return f">{lo:g}" if math.isinf(hi) else f"{lo:g}-{hi:g}"


def by_lambda(records: Sequence[Any], detector: str) -> list[dict[str, Any]]:
    """Per lambda bin of the material draws: draws, exact count, its CI, oracle power."""
    out = []
    for lo, hi in LAMBDA_BINS:
        draws = [r for r in records if r.material_draw and lo <= r.lambda_min < hi]
        exact = sum(r.exact(detector) for r in draws)
        power = sum(r.oracle_power for r in draws) / len(draws) if draws else None
        out.append({
            "bin": bin_label(lo, hi), "draws": len(draws), "exact": exact,
            "ci": list(clopper_pearson(exact, len(draws))), "oracle_power": power,
        })  # fmt: skip
    return out


def check(summary: dict[str, Any], detector: str) -> list[str]:
    """The :data:`MUST_SHOW` figures of ``detector``, each ending in ``met`` or ``NOT met``."""
    s = summary[detector]
    k, n = s["exact_localisable"]
    lo = clopper_pearson(k, n)[0]
    w, m = s["wrong_element"]
    hi = clopper_pearson(w, m)[1]
    f, nn = s["false_alarm_nominal"]
    fa = f / nn if nn else 0.0
    return [
        f"{detector}: exact on material lambda>=25 draws {k}/{n}, 95% lower bound "
        f"{100 * lo:.1f}% (target >= {100 * MUST_SHOW['exact_localisable_lower']:g}%): "
        + ("met" if n and lo >= MUST_SHOW["exact_localisable_lower"] else "NOT met"),
        f"{detector}: wrong element {w}/{m}, 95% upper bound {100 * hi:.2f}% (target <= "
        f"{100 * MUST_SHOW['wrong_element_upper']:g}%): "
        + ("met" if hi <= MUST_SHOW["wrong_element_upper"] else "NOT met"),
        f"{detector}: nominal false alarms {f}/{nn} = {100 * fa:.1f}% (target <= "
        f"{100 * MUST_SHOW['false_alarm_nominal']:g}%): "
        + ("met" if fa <= MUST_SHOW["false_alarm_nominal"] else "NOT met"),
    ]
