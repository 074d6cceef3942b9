"""The row noise model's onset searches: the FFT search for a step's onset makes the
same choice as the explicit least-squares search over every candidate column."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.row_noise import (
    best_column,
    best_shifted_column,
    compose,
    fit_ar,
    fit_drift,
    nuisance_columns,
)
from tests.run_seeds import run_seed


@pytest.mark.parametrize("n", [900, 60], ids=["long", "short"])
@pytest.mark.parametrize("walk", [0.0, 0.05, 0.3], ids=["white", "small-walk", "walk"])
def test_the_fft_step_search_matches_the_explicit_one(walk: float, n: int) -> None:
    """Residuals with a random walk (the fitted noise models differ: no drift, a
    partial and a full random walk), one real step and smooth regressors: the onset
    chosen from correlations equals the one from the (n, onsets) matrix of whitened
    steps, for the real step and for draws without one, in a long window and in a
    short one (onsets from the fourth sample on, after the samples the whitening
    drops). The step is 8 noise standard deviations high so that the search must also
    find it: at 4 it lost to the random walk's largest innovation in up to 7% of draws
    (none of 1,800 at 8; the two searches agreed on all 3,600)."""
    rng = np.random.default_rng([run_seed(), int(walk * 100), n])
    onsets = np.arange(max(n // 50, 4), n - n // 50)
    steps = (np.arange(n)[:, None] >= onsets[None, :]).astype(np.float64)
    X = np.column_stack([np.convolve(rng.normal(size=n), np.ones(n // 15) / (n // 15), "same")
                         for _ in range(2)]).cumsum(axis=0)  # fmt: skip
    for size in (0.0, 8.0):
        at = int(rng.integers(onsets[0], onsets[-1]))
        e = walk * np.cumsum(rng.normal(size=n)) + rng.normal(size=n)
        e += size * (np.arange(n) >= at) + X @ np.array([0.3, -0.2])
        base = np.hstack([nuisance_columns(n, True), X])
        _, drift = fit_drift(e, base)
        _, ar = fit_ar(drift(e), drift(base), 2)
        whiten = compose(ar, drift)
        basis = whiten(base)
        explicit = best_column(whiten(e), whiten(steps), basis)
        shifted = best_shifted_column(
            whiten(e), whiten(steps[:, :1])[:, 0], onsets - onsets[0], basis
        )
        assert shifted == explicit, (size, onsets[shifted], onsets[explicit])
        if size:
            assert abs(onsets[shifted] - at) <= 2  # a step of 8 noise sd is found
