"""Regression of one CV's residual on element blocks, with a fitted disturbance model.

Used by the ``sensitivity`` detector. Each element contributes a *block* of columns
(its parameter sensitivities). The noise model (:mod:`plugins.row_noise`: white
measurement noise plus a random-walk disturbance, with an AR(2) correction on top,
a level and an optional drift) is fitted jointly with the regression (feasible
GLS); on the whitened data ordinary least squares with the classical covariance is
valid. A Monte Carlo check (tests) shows the resulting tests keep their size under
white noise, a random walk, a step, ramps (from the start or later) and a random
walk with drift, where Newey-West covariances on these smooth regressors did not
(false-alarm rates of 7-27% at a nominal 1%).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
from numpy.typing import NDArray

from plugins.block_fit import Block, BlockStats, Fit, fit_blocks, stats_in_fit
from plugins.row_noise import (
    best_column,
    best_shifted_column,
    compose,
    fit_ar,
    fit_drift,
    late_ramps,
    loglik,
    nuisance_columns,
    onset_drift_columns,
)

__all__ = ["Block", "BlockStats", "RowSelection", "select_row"]

FloatArray = NDArray[np.float64]
Filter = Callable[[FloatArray], FloatArray]

SWAP_MARGIN = 3.0
"""Log-likelihood (BIC) lead a chosen element needs over a swap for another element of
its row: odds of 20 to 1, "strong" evidence on Kass and Raftery's (1995) scale."""

DRIFT_PENALTY = 2
"""BIC parameters charged for the drift column: as many as the largest element block,
so a drift and an element error compete as equals (a slow pole error and a ramp look
alike over one set-point step)."""

ONSET_PENALTY = 1
"""Extra BIC parameter charged for a drift whose onset is fitted (the onset time)."""


@dataclass(frozen=True)
class RowSelection:
    """The chosen elements of one row, every element's statistics, the noise model.

    ``ambiguous`` maps a chosen element to the elements it could be swapped for with
    about as good a fit; ``drift`` says whether the drift column was needed.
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


STEP_RIVALS = (("step",), ("step", "step"), ("ramp", "step"), ("step", "ramp"))
"""The disturbances a step rival may add, in the order their onsets are fitted: a
step, two steps (a feed change and its correction), a step with a late drift."""

RIVAL_ONSETS = tuple(float(f) for f in np.arange(0.025, 0.95, 0.025))
"""Onsets tried (fractions of the window) for the late drift of a drift rival."""


def select_row(
    e: FloatArray,
    blocks: list[Block],
    options: Mapping[str, float],
    reference: float = 0.0,
    rivals: Mapping[str, Block] | None = None,
    unexcited: Mapping[str, Block] | None = None,
) -> RowSelection:
    """Which elements of one CV row explain its residual (best admissible subset).

    Noise model: a level and optionally a drift, either a straight line over the
    window (:func:`nuisance_columns`) or a ramp from an onset inside it
    (:func:`onset_drift_columns`, charged one BIC parameter more; its onset the
    maximum-likelihood one under each noise model), the random-walk filter and an AR
    part; two candidates for the filters (fitted on the full row fit, and on the
    residual alone) and the drift are chosen jointly with the subset, by BIC.

    A subset of the row's elements is admissible when each of its elements is material
    (score ``> threshold``), significant (joint Wald test at ``1 - confidence`` divided
    by the number of elements in the row and by the number of noise-model variants
    tried: Bonferroni, since the search takes a maximum) and plausible (gain and pole
    shifts inside the fit's range) in the subset's own fit, and when the elements'
    changes together move the prediction materially too, against the smallest of
    their scales (shifts that cancel each other, as collinear elements' can, explain a
    small residual with large opposite errors). The row's model is the admissible
    subset with the best Bayesian information criterion (the empty set included). A
    row has at most three elements, so all subsets are tried: collinear elements (CFF
    and SFW move together to hold SLEV) then neither share each other's error nor the
    blame for it. An element of the chosen subset is *ambiguous* when a subset without
    it but with another element of the row (one, or two together) fits about as well
    (BIC within :data:`SWAP_MARGIN`), whether or not that rival is admissible: the
    window cannot tell which is wrong.

    The score's scale is the larger of the element's own output rms and
    ``reference``, a fraction of the rms of the CV's predicted movement: an error
    matters when it moves the controller's prediction by a fraction of what the CV
    moves, so a weakly excited element with a large relative error is immaterial.

    A drift is a rival too (``drift_rivals``): a chosen element is ambiguous when the
    row without it fits about as well with a drift, a line or a late ramp whose onset
    is fitted together with the remaining elements (a slower pole of a sibling and a
    ramp that starts mid-run look alike). With ``step_rivals`` a step disturbance is
    one as well (a step just after a set-point move looks like a gain change of the
    MVs that moved): one step, two, or a step and a late drift (:data:`STEP_RIVALS`),
    each onset fitted to the sample in turn together with the remaining elements, and
    weighed against the chosen subset given the same disturbances, so that a step
    really in the window, away from the change, does not count for the rival alone.

    ``rivals`` holds wider blocks of some elements (a delay added to an element the
    model has without one) that only ever serve as rival explanations: a chosen
    element is ambiguous too when the row fits about as well with it replaced by such
    a block (a delay change of an integrator looks like a gain change of a sibling).
    They never enter the chosen model, so the tests of the plain blocks keep their
    power. So do the blocks in ``unexcited``, of elements whose MV moved too little
    for a verdict of their own: a chosen element is ambiguous when such an element,
    in its place, fits about as well (a weakly excited element's error otherwise
    lands on a sibling).
    """
    n = len(e)
    alpha = (1.0 - options["confidence"]) / max(len(blocks), 1)
    thr = options["threshold"]
    ident: Filter = lambda x: x  # noqa: E731
    use_trend = bool(options.get("drift_term", 1))
    nuisances = [nuisance_columns(n, False)]
    if use_trend:
        nuisances.append(nuisance_columns(n, True))
    line = nuisances[-1]
    late_drift = bool(use_trend and options.get("onset_drift", 1))
    if late_drift:
        nuisances.append(line)  # a placeholder: the onset is fitted per noise model below
    penalties = [0, DRIFT_PENALTY, DRIFT_PENALTY + ONSET_PENALTY][: len(nuisances)]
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
        ar, ar_whiten = fit_ar(drift(e_ref), drift(X_ref), int(options["ar_order"]))
        noise.append((theta, ar, compose(ar_whiten, drift)))

    order = [b.element for b in blocks]
    fits: dict[tuple[tuple[str, ...], int, int], tuple[Fit, list[Block]]] = {}
    Key = tuple[int, int]  # (drift column or not, noise model)
    variants: list[Key] = [(t, k) for k in range(len(noise)) for t in range(len(nuisances))]
    late = [onset_drift_columns(e, f) for _, _, f in noise] if late_drift else []

    def nuisance_of(v: Key) -> FloatArray:
        return late[v[1]][0] if v[0] == 2 else nuisances[v[0]]

    alpha /= len(variants)  # Bonferroni over the noise models tried as well

    pool = (
        {b.element: b for b in blocks}
        | {f"{k}+": b for k, b in (rivals or {}).items()}
        | {f"{k}~": b for k, b in (unexcited or {}).items()}
    )

    def fit_of(names: set[str], v: Key) -> tuple[Fit, list[Block]]:
        key = (tuple(sorted(names, key=lambda nm: (nm.rstrip("+~"), nm))), *v)
        if key not in fits:
            chosen = [pool[nm] for nm in key[0]]
            whiten = noise[v[1]][2]
            fits[key] = (fit_blocks(e, chosen, whiten, 4, nuisance_of(v)), chosen)
        return fits[key]

    def joint_material(names: set[str], v: Key) -> bool:
        """The subset's elements together move the prediction materially (no cancelling)."""
        if len(names) < 2:
            return True
        fit, chosen = fit_of(names, v)
        total, scale, start = np.zeros(n), np.inf, fit.n_nuisance
        for k, b in enumerate(chosen):
            sl = slice(start, start + b.X.shape[1])
            start += b.X.shape[1]
            total += fit.offsets[k] + fit.columns[k] @ fit.coef[sl]
            output = b.X[:, b.parameters.index("k")] if "k" in b.parameters else b.X[:, 0]
            scale = min(scale, max(float(np.sqrt(np.mean(output**2))), reference))
        return float(np.sqrt(np.mean(total**2))) > thr * max(scale, 1e-300)

    def stats_of(names: set[str], v: Key) -> dict[str, BlockStats]:
        fit, chosen = fit_of(names, v)
        return {
            b.element: stats_in_fit(fit, chosen, k, alpha, reference) for k, b in enumerate(chosen)
        }

    m = len(noise[0][2](e))  # samples after whitening (the same for every noise model)

    def bic(names: set[str], v: Key) -> float:
        fit, chosen = fit_of(names, v)
        n_par = sum(b.X.shape[1] for b in chosen) + penalties[v[0]]
        return loglik(fit.rss, m) - 0.5 * n_par * np.log(m)

    ramps = late_ramps(n, RIVAL_ONSETS)  # a ramp's onset may be a little off
    # A step's onset must be right to the sample (a ramp's may be a little off); from
    # after the samples the whitening drops, where steps are shifted copies of the first.
    step_onsets = np.arange(max(n // 50, int(options["ar_order"]) + 2), n - n // 50)
    whitened: dict[tuple[str, int], FloatArray] = {}  # per noise model, when a rival needs them

    def unit_step(at: int) -> FloatArray:
        return np.where(np.arange(n) >= at, 1.0, 0.0)

    def best_onset(shape: str, k: int, basis: FloatArray) -> FloatArray:
        """The ramp (or step) column that, added to ``basis`` (whitened), fits ``e`` best
        under noise model ``k``: all onsets at once."""
        whiten = noise[k][2]
        if ("e", k) not in whitened:
            whitened["e", k] = whiten(e)
        if (shape, k) not in whitened:
            columns = ramps if shape == "ramp" else unit_step(step_onsets[0])[:, None]
            whitened[shape, k] = whiten(columns)
        if shape == "ramp":
            return ramps[:, best_column(whitened["e", k], whitened[shape, k], basis)]
        shift = step_onsets - step_onsets[0]
        at = best_shifted_column(whitened["e", k], whitened[shape, k][:, 0], shift, basis)
        return unit_step(step_onsets[at])

    def disturbance_rival(names: set[str], v: Key, shapes: tuple[str, ...] = ("ramp",)) -> float:
        """BIC of ``names`` under variant ``v`` (its level or drift, its noise model)
        with late drifts and steps (``shapes``) added, each onset fitted in turn together
        with ``names`` and the ones before (the rival at its best: an onset fitted to
        ``e`` alone also answers to the error of the element left out)."""
        chosen = [pool[nm] for nm in sorted(names, key=order.index)]
        whiten = noise[v[1]][2]
        n_par = sum(b.X.shape[1] for b in chosen) + penalties[v[0]]
        n_par += len(shapes) * (DRIFT_PENALTY + ONSET_PENALTY)
        nuisance = nuisance_of(v)
        blocks_w = [whiten(b.X) for b in chosen]
        for shape in shapes:
            basis = np.hstack([whiten(nuisance), *blocks_w])
            nuisance = np.column_stack([nuisance, best_onset(shape, v[1], basis)])
        refit = fit_blocks(e, chosen, whiten, 4, nuisance)
        return loglik(refit.rss, m) - 0.5 * n_par * np.log(m)

    # The drift column and the noise model are candidates too: every subset is tried
    # with each, and the best admissible (subset, drift, noise model) wins.
    best: tuple[float, set[str], Key] = max(
        ((bic(set(), v), set(), v) for v in variants), key=lambda b: b[0]
    )
    for size in range(1, len(blocks) + 1):
        for subset in combinations(order, size):
            names = set(subset)
            for v in variants:
                if not all(st.passes(thr) for st in stats_of(names, v).values()):
                    continue
                if not joint_material(names, v):
                    continue
                value = bic(names, v)
                if value > best[0]:
                    best = (value, names, v)
    _, chosen_set, chosen_v = best
    result = stats_of(chosen_set, chosen_v)
    for nm in order:
        if nm not in chosen_set:
            result[nm] = stats_of(chosen_set | {nm}, chosen_v)[nm]
    ambiguous: dict[str, list[str]] = {}
    with_step: float | None = None  # the chosen subset's BIC with a step, when needed
    others = [
        set(t) for size in range(1, len(order)) for t in combinations(order, size)
    ]  # every subset, in size order: each fit is cached from the search
    for x in sorted(chosen_set, key=order.index):
        for other in others:
            new = other - chosen_set
            if x in other or not new:
                continue  # x kept, or x merely dropped (its own test's business)
            if best[0] - max(bic(other, v) for v in variants) < SWAP_MARGIN:
                label = " and ".join(sorted(new, key=order.index))
                if label not in ambiguous.get(x, []):
                    ambiguous.setdefault(x, []).append(label)
        if options.get("drift_rivals", 1) and use_trend and x not in ambiguous:
            rest = chosen_set - {x}
            without = max(
                max(bic(rest, v) for v in variants if v[0] > 0),
                max(disturbance_rival(rest, (0, k)) for k in range(len(noise))),
            )
            if best[0] - without < SWAP_MARGIN:
                ambiguous.setdefault(x, []).append("a drift instead")
        if options.get("step_rivals", 1) and x not in ambiguous:
            # Both sides get the step (on top of each level, drift and noise model):
            # a step really in the window must not count for the rival alone.
            if with_step is None:
                with_step = max(
                    disturbance_rival(chosen_set, v, c) for v in variants for c in STEP_RIVALS
                )
            rest = chosen_set - {x}
            without = max(disturbance_rival(rest, v, c) for v in variants for c in STEP_RIVALS)
            if max(best[0], with_step) - without < SWAP_MARGIN:
                ambiguous.setdefault(x, []).append("a step disturbance instead")
        for y in unexcited or {}:
            swapped = (chosen_set - {x}) | {f"{y}~"}
            if best[0] - max(bic(swapped, v) for v in variants) < SWAP_MARGIN:
                ambiguous.setdefault(x, []).append(f"{y} (too weakly excited to judge)")
        for y in rivals or {}:
            if y == x or y in ambiguous.get(x, []):
                continue
            swapped = (chosen_set - {x, y}) | {f"{y}+"}
            rival = max(bic(swapped, v) for v in variants)
            if best[0] - rival < SWAP_MARGIN:
                ambiguous.setdefault(x, []).append(f"{y} (with a delay)")
    selected = [nm for nm in order if nm in chosen_set]
    theta, ar, _ = noise[chosen_v[1]]
    onset = late[chosen_v[1]][1] if chosen_v[0] == 2 else None
    return RowSelection(
        selected, result, theta, ar, alpha, bool(chosen_v[0]), ambiguous, reference, onset
    )
