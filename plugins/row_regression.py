"""Which elements of one CV row explain its residual: the model selection of ``sensitivity``.

Each element contributes a *block* of columns (its parameter sensitivities). The
disturbance is white measurement noise plus a random walk with an AR correction
(:mod:`plugins.row_noise`), with a level, a line over the window or a ramp from an
onset inside it; it is fitted jointly with the blocks (feasible GLS), so on the
whitened data ordinary least squares with the classical covariance is valid. Every
explanation is a :class:`plugins.row_design.Hypothesis` scored by one criterion
(BIC); the chosen model is the best admissible one, and a chosen element is
ambiguous when a rival (:mod:`plugins.row_rivals`) scores within the margin.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
from numpy.typing import NDArray

from plugins.block_fit import Block, BlockStats, fit_blocks
from plugins.row_design import BlockKey, Hypothesis, NoiseModel, RowDesign
from plugins.row_noise import (
    CachedFilter,
    fit_ar,
    fit_drift,
    noise_filter,
    nuisance_columns,
    onset_drift_columns,
)
from plugins.row_rivals import SWAP_MARGIN, Chosen, ambiguities

__all__ = ["SWAP_MARGIN", "Block", "BlockStats", "RowSelection", "select_row"]

FloatArray = NDArray[np.float64]
Filter = Callable[[FloatArray], FloatArray]


@dataclass(frozen=True)
class RowSelection:
    """The chosen elements of one row, every element's statistics, the noise model.

    ``ambiguous`` maps a chosen element to the rivals that fit about as well;
    ``drift`` says whether the chosen deterministic part drifts (a line or a late
    ramp, from ``drift_onset``, a fraction of the window); ``table`` holds every
    hypothesis of the subset search with its BIC and admissibility, ``rivals`` every
    rival scored against the chosen model (element, rival, score, chosen, ambiguous).
    """

    selected: list[str]
    stats: dict[str, BlockStats]
    theta: float
    ar: FloatArray
    alpha: float
    drift: bool = False
    ambiguous: dict[str, list[str]] = field(default_factory=dict)
    reference: float = 0.0
    drift_onset: float | None = None
    table: tuple[tuple[Hypothesis, float, bool], ...] = ()
    rivals: tuple[dict[str, object], ...] = ()


def select_row(
    e: FloatArray,
    blocks: list[Block],
    options: Mapping[str, float],
    reference: float = 0.0,
    rivals: Mapping[str, Block] | None = None,
    unexcited: Mapping[str, Block] | None = None,
) -> RowSelection:
    """The best admissible subset of the row's elements, and the ambiguous ones among it.

    Parameters
    ----------
    e : (N,) the row's residual (CV units, from its first sample).
    blocks : the row's element blocks (elements with a usable MV).
    options : the detector's options (``threshold``, ``confidence``, ``ar_order``,
        ``drift_term``, ``onset_drift`` and the rivals' switches).
    reference : the materiality floor, a fraction of the rms of the CV's predicted
        movement (CV units).
    rivals : rival-only wider blocks (a delay added to an element without one).
    unexcited : blocks of elements whose MV moved too little for a verdict.

    A subset is admissible when each element in its fit is material, significant (F
    test at ``1 - confidence``, Bonferroni over the row's elements and the variants
    tried) and plausible, and the elements' changes together move the prediction
    materially (no cancelling shifts). Every subset is tried under every
    deterministic part and noise model (two candidates: from the full row fit and
    from the residual alone); the best BIC wins, the empty set included.
    """
    n = len(e)
    alpha = (1.0 - options["confidence"]) / max(len(blocks), 1)
    thr = options["threshold"]
    ident: Filter = lambda x: x  # noqa: E731
    use_trend = bool(options["drift_term"])
    nuisances = {"level": nuisance_columns(n, False)}
    if use_trend:
        nuisances["line"] = nuisance_columns(n, True)
    line = nuisances["line" if use_trend else "level"]
    late_drift = bool(use_trend and options["onset_drift"])
    # Candidate noise models: one from the full row fit (with the drift column),
    # relinearised so that a large shift's first-order misfit is not mistaken for a
    # drifting disturbance; one from the residual alone, so that a drift is not
    # mistaken for shifts of the elements. The data choose (joint BIC below).
    full = fit_blocks(e, blocks, ident, 5, line)
    references = [
        (e - sum(full.offsets, np.zeros(n)), np.hstack([line, *full.columns])),
        (e, line),
    ]
    noise: list[tuple[float, FloatArray, Filter]] = []
    for e_ref, X_ref in references:
        theta, drift = fit_drift(e_ref, X_ref)
        if any(theta == other[0] for other in noise):
            continue
        ar, _ = fit_ar(drift(e_ref), drift(X_ref), int(options["ar_order"]))
        noise.append((theta, ar, noise_filter(theta, ar)))

    pool: dict[BlockKey, Block] = {(b.element, "model"): b for b in blocks}
    pool |= {(k, "delayed"): b for k, b in (rivals or {}).items()}
    pool |= {(k, "unexcited"): b for k, b in (unexcited or {}).items()}
    columns = [e, *nuisances.values(), *(b.X for b in pool.values())]
    models = [NoiseModel(theta, ar, CachedFilter(f, columns)) for theta, ar, f in noise]
    late = [onset_drift_columns(e, m.whiten) for m in models] if late_drift else []
    for m, (ramp, _) in zip(models, late, strict=False):
        m.whiten.keep(ramp)
    design = RowDesign(e, pool, models, nuisances, late, int(options["ar_order"]))
    variants = design.variants
    alpha /= len(variants)  # Bonferroni over the noise models tried as well
    order = tuple(b.element for b in blocks)

    def admissible(h: Hypothesis) -> bool:
        passes = all(st.passes(thr) for st in design.stats(h, alpha, reference).values())
        return passes and design.jointly_material(h, thr, reference)

    # The deterministic part and the noise model are chosen with the subset: every
    # subset is tried under each, and the best admissible hypothesis wins.
    table: list[tuple[Hypothesis, float, bool]] = []
    empty = [Hypothesis.of(set(), v) for v in variants]
    best = max(empty, key=design.score)
    table += [(h, design.score(h), True) for h in empty]
    for size in range(1, len(blocks) + 1):
        for subset in combinations(order, size):
            for v in variants:
                h = Hypothesis.of({(n, "model") for n in subset}, v)
                ok = admissible(h)
                table.append((h, design.score(h), ok))
                if ok and design.score(h) > design.score(best):
                    best = h
    chosen_set = {e for e, _ in best.blocks}
    result = design.stats(best, alpha, reference)
    for nm in order:
        if nm not in chosen_set:
            wider = Hypothesis.of(set(best.blocks) | {(nm, "model")}, best.variant)
            result[nm] = design.stats(wider, alpha, reference)[nm]
    chosen = Chosen(
        frozenset(best.blocks),
        best.variant,
        design.score(best),
        order,
        tuple(rivals or {}),
        tuple(unexcited or {}),
    )
    ambiguous, rival_table = ambiguities(chosen, design, options)
    model = design.noise[best.variant.noise]
    onset = late[best.variant.noise][1] if best.variant.nuisance == "late_ramp" else None
    return RowSelection(
        [nm for nm in order if nm in chosen_set],
        result,
        model.theta,
        model.ar,
        alpha,
        best.variant.nuisance != "level",
        ambiguous,
        reference,
        onset,
        tuple(table),
        tuple(rival_table),
    )
