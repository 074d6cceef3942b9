"""One CV row's design and its hypotheses: every explanation of the residual, scored alike.

A :class:`Hypothesis` names the element blocks it fits (each with its role: an element
of the model, a rival-only wider block, an unexcited element), the deterministic
part of the disturbance (a level, a line over the window, or a ramp from a fitted
onset) under one of the row's noise models, and any extra disturbances (steps and
late ramps) whose onsets are fitted in turn. :class:`RowDesign` fits and scores
hypotheses (BIC on the whitened data, every fit cached); it whitens each design
column once per noise model (:class:`plugins.row_noise.CachedFilter`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from plugins.block_fit import Block, BlockStats, Fit, fit_blocks, stats_in_fit
from plugins.materiality import measured_against, rms
from plugins.row_noise import CachedFilter, ShiftedCorrelator, best_column, late_ramps, loglik

__all__ = [
    "DISTURBANCE_PENALTY",
    "NUISANCE_PENALTY",
    "BlockKey",
    "Hypothesis",
    "NoiseModel",
    "RowDesign",
    "Variant",
]

FloatArray = NDArray[np.float64]

DRIFT_PENALTY = 2
"""BIC parameters charged for a drift: as many as the largest element block, so a
drift and an element error compete as equals (a slow pole error and a ramp look
alike over one set-point step)."""

ONSET_PENALTY = 1
"""Extra BIC parameter charged for a fitted onset."""

NUISANCE_PENALTY = {"level": 0, "line": DRIFT_PENALTY, "late_ramp": DRIFT_PENALTY + ONSET_PENALTY}
"""BIC parameters charged for each deterministic part beyond the level."""

DISTURBANCE_PENALTY = DRIFT_PENALTY + ONSET_PENALTY
"""BIC parameters charged for each extra step or late ramp (its size and onset)."""

RIVAL_ONSETS = tuple(float(f) for f in np.arange(0.025, 0.95, 0.025))
"""Onsets tried (fractions of the window) for an extra late ramp."""

ROLES = ("model", "delayed", "unexcited")
"""Block roles: an element of the model; a wider block (a delay added to an element
the model has without one) and a block of an element whose MV moved too little for a
verdict of its own, both serving only as rivals."""

BlockKey = tuple[str, str]
"""``(element, role)``."""


class Variant(NamedTuple):
    """The deterministic part of the disturbance and the noise model (index)."""

    nuisance: str  # "level", "line" or "late_ramp"
    noise: int


@dataclass(frozen=True)
class NoiseModel:
    """One candidate noise model: random-walk MA coefficient, AR part, whitening filter."""

    theta: float
    ar: FloatArray
    whiten: CachedFilter


@dataclass(frozen=True)
class Hypothesis:
    """An explanation of the row's residual.

    ``blocks``: the element blocks, sorted by element then role; ``variant``: the
    deterministic part and noise model; ``disturbances``: extra ``"step"`` or
    ``"ramp"`` terms whose onsets are fitted in turn, each with the blocks and the
    terms before it.
    """

    blocks: tuple[BlockKey, ...]
    variant: Variant
    disturbances: tuple[str, ...] = ()

    @classmethod
    def of(
        cls, keys: set[BlockKey] | frozenset[BlockKey], variant: Variant, dist: tuple[str, ...] = ()
    ) -> Hypothesis:
        order = sorted(keys, key=lambda k: (k[0], ROLES.index(k[1])))
        return cls(tuple(order), variant, dist)

    @property
    def label(self) -> str:
        names = [e if r == "model" else f"{e}[{r}]" for e, r in self.blocks]
        parts = [" + ".join(names) or "no element", self.variant.nuisance]
        parts += [f"noise {self.variant.noise}", *self.disturbances]
        return ", ".join(parts)


@dataclass
class RowDesign:
    """The residual ``e`` of one row, its blocks, noise models and deterministic parts.

    ``nuisances`` maps ``"level"`` and ``"line"`` to their columns; ``late`` holds,
    per noise model, the level and the ramp whose onset is the maximum-likelihood one
    under that model (with its onset fraction). ``score(h)`` is the BIC of ``h``.
    """

    e: FloatArray
    pool: Mapping[BlockKey, Block]
    noise: list[NoiseModel]
    nuisances: dict[str, FloatArray]
    late: list[tuple[FloatArray, float]]
    ar_order: int
    fits: dict[Hypothesis, tuple[Fit, list[Block], float]] = field(default_factory=dict)
    _whitened: dict[tuple[str, int], FloatArray] = field(default_factory=dict)
    _correlators: dict[int, ShiftedCorrelator] = field(default_factory=dict)
    _dots: dict[tuple[int, int], tuple[FloatArray, FloatArray]] = field(default_factory=dict)

    @property
    def variants(self) -> list[Variant]:
        """Every deterministic part under every noise model (noise model outermost)."""
        kinds: list[str] = [k for k in ("level", "line") if k in self.nuisances]
        kinds += ["late_ramp"] if self.late else []
        return [Variant(t, k) for k in range(len(self.noise)) for t in kinds]

    @property
    def n_whitened(self) -> int:
        """Samples after whitening (the same under every noise model)."""
        return len(self.noise[0].whiten(self.e))

    def nuisance(self, v: Variant) -> FloatArray:
        return self.late[v.noise][0] if v.nuisance == "late_ramp" else self.nuisances[v.nuisance]

    def fit(self, h: Hypothesis) -> tuple[Fit, list[Block], float]:
        """The (relinearised) fit of ``h``, its blocks and its BIC (cached)."""
        if h not in self.fits:
            blocks = [self.pool[k] for k in h.blocks]
            whiten = self.noise[h.variant.noise].whiten
            nuisance = self.nuisance(h.variant)
            if h.disturbances:
                # The basis each onset is fitted against: the nuisance, the disturbances
                # fitted before, the blocks (whitened; the design's own arrays cached).
                fixed = [whiten(nuisance), *(whiten(b.X) for b in blocks)]
                extra: list[FloatArray] = []
                for shape in h.disturbances:
                    parts = [fixed[0], *(whiten(c[:, None]) for c in extra), *fixed[1:]]
                    extra.append(self._best_onset(shape, h.variant.noise, parts, len(extra)))
                nuisance = np.column_stack([nuisance, *extra])
            fit = fit_blocks(self.e, blocks, whiten, 4, nuisance)
            n_par = sum(b.X.shape[1] for b in blocks) + NUISANCE_PENALTY[h.variant.nuisance]
            n_par += len(h.disturbances) * DISTURBANCE_PENALTY
            m = self.n_whitened
            self.fits[h] = (fit, blocks, loglik(fit.rss, m) - 0.5 * n_par * np.log(m))
        return self.fits[h]

    def score(self, h: Hypothesis) -> float:
        return self.fit(h)[2]

    def best(self, hs: list[Hypothesis]) -> float:
        """The best score among ``hs``."""
        return max(self.score(h) for h in hs)

    def stats(self, h: Hypothesis, alpha: float, reference: float) -> dict[str, BlockStats]:
        """Each block's joint test and materiality in the fit of ``h`` (by element)."""
        fit, blocks, _ = self.fit(h)
        return {
            b.element: stats_in_fit(fit, blocks, k, alpha, reference) for k, b in enumerate(blocks)
        }

    def jointly_material(self, h: Hypothesis, threshold: float, reference: float) -> bool:
        """The blocks' changes together move the prediction materially (no cancelling)."""
        if len(h.blocks) < 2:
            return True
        fit, blocks, _ = self.fit(h)
        n = len(self.e)
        total, scale, start = np.zeros(n), np.inf, fit.n_nuisance
        for k, b in enumerate(blocks):
            sl = slice(start, start + b.X.shape[1])
            start += b.X.shape[1]
            total += fit.offsets[k] + fit.columns[k] @ fit.coef[sl]
            output = b.X[:, b.parameters.index("k")] if "k" in b.parameters else b.X[:, 0]
            scale = min(scale, measured_against(rms(output), reference))
        return rms(total) > threshold * scale

    def _best_onset(self, shape: str, k: int, parts: list[FloatArray], fresh: int) -> FloatArray:
        """The ramp (or step) column that, added to the basis ``parts`` (whitened), fits
        ``e`` best under noise model ``k``: all onsets at once. A step's onset is fitted
        to the sample, from after the samples the whitening drops (where steps are
        shifted copies of the first); a ramp's on :data:`RIVAL_ONSETS`. ``parts[1:1 +
        fresh]`` are disturbances fitted before (not the design's own columns)."""
        n = len(self.e)
        whiten: Callable[[FloatArray], FloatArray] = self.noise[k].whiten
        ramps = late_ramps(n, RIVAL_ONSETS)
        onsets = np.arange(max(n // 50, self.ar_order + 2), n - n // 50)
        if ("e", k) not in self._whitened:
            self._whitened["e", k] = whiten(self.e)
        if (shape, k) not in self._whitened:
            columns = ramps if shape == "ramp" else _unit_step(n, onsets[0])[:, None]
            self._whitened[shape, k] = whiten(columns)
        we, wc = self._whitened["e", k], self._whitened[shape, k]
        basis = np.hstack(parts)
        if shape == "ramp":
            return ramps[:, best_column(we, wc, basis)]
        if k not in self._correlators:
            self._correlators[k] = ShiftedCorrelator(wc[:, 0], onsets - onsets[0])
        corr = self._correlators[k]
        D = np.hstack(
            [
                corr.dots(p) if 1 <= i <= fresh else self._dots_of(k, corr, p)
                for i, p in enumerate(parts)
            ]
        )
        at = corr.best(self._dots_of(k, corr, we)[:, 0], we, basis, D)
        return _unit_step(n, onsets[at])

    def _dots_of(self, k: int, corr: ShiftedCorrelator, a: FloatArray) -> FloatArray:
        """``corr.dots(a)`` for one of the design's whitened arrays, computed once."""
        key = (k, id(a))
        hit = self._dots.get(key)
        if hit is None or hit[0] is not a:  # the reference held keeps the id unique
            hit = (a, corr.dots(a if a.ndim == 2 else a[:, None]))
            self._dots[key] = hit
        return hit[1]


def _unit_step(n: int, at: int) -> FloatArray:
    return np.where(np.arange(n) >= at, 1.0, 0.0)
