"""The fit of one CV row on its elements' blocks, and each block's test.

Used by :mod:`plugins.row_design`, which scores hypotheses by such fits. A *block* is
one element's columns (its parameter sensitivities); the fit regresses the residual
on nuisance columns and blocks after a noise model's whitening filter, relinearising
large shifts (Gauss-Newton), and :func:`block_stats` gives a block's joint Wald test
and materiality in it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import special

from plugins.least_squares import fit_ols
from plugins.materiality import measured_against, rms
from plugins.row_noise import nuisance_columns

__all__ = ["Block", "BlockStats", "Fit", "block_stats", "fit_blocks", "shift_range", "stats_in_fit"]

FloatArray = NDArray[np.float64]
Filter = Callable[[FloatArray], FloatArray]

CONVERGED = 1e-3
"""Gauss-Newton stops once no relative shift moves by more than this in a step (far
below any shift's standard error)."""

MAX_SHIFT = 1.5
"""Largest relative parameter shift the relinearised fit may reach (+150%)."""


Rebuild = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class Block:
    """One element's columns ``X`` (samples x parameters) at the model's parameters.

    ``rebuild(shift)``, if given, returns the columns and the exact output change
    ``y(p) - y(p0)`` at shifted parameters, so the fit can be relinearised
    (Gauss-Newton) when a shift is too large for the first-order model; without it
    the block is linear in its shifts (a gain alone).
    """

    element: str
    parameters: tuple[str, ...]
    units: tuple[float, ...]
    X: FloatArray
    rebuild: Rebuild | None = None


@dataclass(frozen=True)
class BlockStats:
    """How one block fares in a fit.

    ``score``: rms of the implied change of the element's output over the scale it is
    measured against (:func:`plugins.materiality.measured_against`: the larger of
    the output's rms and the row's reference; 0.5 = the contribution is 50% off).
    ``bound``: the score at which the block's joint Wald test would just reach the
    test level. ``shifts``: each
    parameter's estimate and standard error in its unit.
    """

    score: float
    bound: float
    wald: float
    p_value: float
    shifts: dict[str, tuple[float, float]]
    plausible: bool = True

    def passes(self, threshold: float) -> bool:
        """Material, significant, and a gain/pole shift inside the fit's range."""
        return self.plausible and self.score > threshold and self.score > self.bound


@dataclass(frozen=True)
class Fit:
    """A (relinearised) least-squares fit of one row: the state after the last step."""

    shifts: list[FloatArray]
    columns: list[FloatArray]
    offsets: list[FloatArray]
    coef: FloatArray
    cov: FloatArray
    rss: float
    n_nuisance: int
    dof: int
    """Residual degrees of freedom: whitened samples minus columns (at most 0 when the
    fit interpolates the data and says nothing of the noise)."""


def fit_blocks(
    e: FloatArray, blocks: list[Block], whiten: Filter, iterations: int, nuisance: FloatArray
) -> Fit:
    """Fit ``e`` on the ``nuisance`` columns and ``blocks``, relinearising rebuildable blocks.

    Each step regresses ``e`` minus the blocks' exact output changes on their columns
    at the current shifts (whitened by ``whiten``) and moves the shifts; between steps
    the shifts are clipped to the allowed range and the blocks rebuilt there. Without
    rebuildable blocks one step is the linear fit; with them, the steps stop early once
    the shifts have settled (:data:`CONVERGED`).
    """
    shifts = [np.zeros(b.X.shape[1]) for b in blocks]
    columns = [b.X for b in blocks]
    offsets = [np.zeros(len(e)) for _ in blocks]
    relinearise = any(b.rebuild is not None for b in blocks)
    steps = iterations if relinearise else 1
    m = nuisance.shape[1]
    wn = whiten(nuisance)
    for step in range(steps):
        # At the first step no block has moved: ``e`` itself (whitened once by a cached
        # filter), the same numbers as ``e`` minus zero offsets.
        if step == 0:
            target = whiten(e)
            X = [wn, *(whiten(c) for c in columns)]
        else:  # the moved target and rebuilt columns whitened together (one pass)
            w = whiten(np.column_stack([e - sum(offsets, np.zeros(len(e))), *columns]))
            target, X = w[:, 0], [wn, w[:, 1:]]
        fit = fit_ols(target, X)
        coef, cov, rss = fit.coef, fit.cov, fit.rss
        start = m
        for n, b in enumerate(blocks):
            width = b.X.shape[1]
            shifts[n] = shifts[n] + coef[start : start + width]
            start += width
        if step == steps - 1 or float(np.max(np.abs(coef[m:]), initial=0.0)) < CONVERGED:
            break
        for n, b in enumerate(blocks):
            if b.rebuild is not None:
                lo, hi = shift_range(b.parameters)
                shifts[n] = np.clip(shifts[n], lo, hi)
                columns[n], offsets[n] = b.rebuild(shifts[n])
            else:  # a linear block: its output change is its columns times its shifts
                offsets[n] = b.X @ shifts[n]
    return Fit(shifts, columns, offsets, coef, cov, rss, m, len(target) - len(coef))


MAX_ADDED_DELAY = 20.0
"""Largest delay the relinearised fit may add to an element without one (samples)."""


def shift_range(parameters: tuple[str, ...]) -> tuple[FloatArray, FloatArray]:
    """Bounds of the shifts in the relinearised fit: ``k`` keeps its sign, ``a > 0``,
    ``th >= 0``; a delay added to an element without one (``dth``, samples) is >= 0;
    the initial output's free response (``y0``) is unbounded."""
    lo = np.array([0.0 if p == "dth" else -np.inf if p == "y0" else -0.9 for p in parameters])
    hi = np.array(
        [MAX_ADDED_DELAY if p == "dth" else np.inf if p == "y0" else MAX_SHIFT for p in parameters]
    )
    return lo, hi


@lru_cache(maxsize=256)
def _f_quantile(q: int, dof: int, level: float) -> float:
    """The F(q, dof) distribution's ``level`` quantile (the same few per detection)."""
    return float(special.fdtri(q, dof, level))


def stats_in_fit(
    fit: Fit, blocks: list[Block], index: int, alpha: float, reference: float
) -> BlockStats:
    """Joint Wald test and materiality of ``blocks[index]`` in ``fit`` (of all ``blocks``).

    The noise variance is estimated from the fit's residual, so the test is the F test
    (Wald over the block's width against ``F(width, dof)``): in a window of a few samples
    the residual is nearly zero and the chi-square test would see power that is not there.
    A fit without residual degrees of freedom shows nothing (bound infinite).
    """
    start = fit.n_nuisance + sum(b.X.shape[1] for b in blocks[:index])
    b = blocks[index]
    sl = slice(start, start + b.X.shape[1])
    d, C = fit.shifts[index], fit.cov[sl, sl]
    q, dof = len(d), fit.dof
    if dof > 0:
        wald = float(d @ np.linalg.pinv(C) @ d)
        p_value = float(special.fdtrc(q, dof, wald / q))  # scipy.stats.f.sf
        crit = q * _f_quantile(q, dof, 1.0 - alpha)  # scipy.stats.f.isf
    else:  # the fit interpolates: no noise estimate, no power
        wald, p_value, crit = 0.0, 1.0, float("inf")
    output = b.X[:, b.parameters.index("k")] if "k" in b.parameters else b.X[:, 0]
    change = fit.offsets[index] + fit.columns[index] @ fit.coef[sl]
    scale = measured_against(rms(output), reference)
    score = float(np.sqrt(np.mean(change**2)) / scale)
    bound = score * float(np.sqrt(crit / wald)) if wald > 0 else float("inf")
    se = np.sqrt(np.maximum(np.diag(C), 0.0))
    shifted = {
        p: (float(v / u), float(s / u))
        for p, u, v, s in zip(b.parameters, b.units, d, se, strict=True)
    }
    plausible = all(
        -0.9 <= shifted[p][0] <= MAX_SHIFT for p in ("k", "a") if p in shifted
    )  # a gain that flips sign or a pole 3x off is a misfit, not a finding
    return BlockStats(score, bound, wald, p_value, shifted, plausible)


def block_stats(
    e: FloatArray,
    blocks: list[Block],
    index: int,
    alpha: float,
    whiten: Filter | None = None,
    iterations: int = 4,
    *,
    reference: float = 0.0,
    trend: bool = True,
) -> BlockStats:
    """Joint Wald test and materiality of ``blocks[index]`` in the fit of ``e`` on all.

    ``e`` and the blocks' columns are raw; ``whiten`` is the noise model's filter.
    Blocks with ``rebuild`` are relinearised at the estimate (Gauss-Newton, a few
    steps), so large shifts are judged on the exact output change. ``reference`` is
    the rms of the CV's predicted movement (see :func:`plugins.row_regression.select_row`).
    """
    nuisance = nuisance_columns(len(e), trend)
    fit = fit_blocks(e, blocks, whiten or (lambda x: x), iterations, nuisance)
    return stats_in_fit(fit, blocks, index, alpha, reference)
