"""The row noise model's onset searches: the FFT search for a step's onset makes the
same choice as the explicit least-squares search over every candidate column."""

from __future__ import annotations

import numpy as np
import pytest

from plugins.least_squares import fit_ols, ols
from plugins.row_noise import (
    _drift_filter,
    best_column,
    best_shifted_column,
    compose,
    fit_ar,
    fit_drift,
    noise_filter,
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


@pytest.mark.parametrize("theta", [0.0, 0.9, 0.995, 1.0])
def test_the_one_pass_whitening_is_the_composed_filters(theta: float) -> None:
    """The noise model's whitening in one ``lfilter`` (random walk and AR part composed)
    gives the numbers of the two filters applied in turn, to rounding, on data and on
    regressors (the first ``1 + order`` samples dropped in both)."""
    rng = np.random.default_rng([run_seed(), int(theta * 1000)])
    x = np.cumsum(rng.normal(size=(600, 4)), axis=0) + 5.0
    drift = _drift_filter(theta)
    ar, ar_whiten = fit_ar(drift(x[:, 0]), drift(x[:, 1:]), 2)
    composed, one_pass = compose(ar_whiten, drift), noise_filter(theta, ar)
    for data in (x, x[:, 0]):
        expected = composed(data)
        got = one_pass(data)
        assert got.shape == expected.shape
        assert np.max(np.abs(got - expected)) <= 1e-9 * np.max(np.abs(expected))


def test_least_squares_from_column_blocks_matches_the_explicit_fit() -> None:
    """``fit_ols`` on column blocks (one of them a column a filter annihilated) gives the
    pseudo-inverse's coefficients, the residual sum of squares of the residual formed
    explicitly and the classical covariance; ``ols`` on the stacked design the same."""
    rng = np.random.default_rng(run_seed())
    n = 400
    blocks = [np.zeros((n, 1)), rng.normal(size=(n, 2)), rng.normal(size=(n, 3)) * 1e3]
    X = np.hstack(blocks)
    e = X @ rng.normal(size=6) + rng.normal(size=n)
    fit = fit_ols(e, blocks)
    coef = np.linalg.pinv(X) @ e
    rss = float(np.sum((e - X @ coef) ** 2))
    cov = np.linalg.pinv(X.T @ X) * rss / (n - X.shape[1])
    np.testing.assert_allclose(fit.coef, coef, rtol=1e-9, atol=1e-12)
    assert abs(fit.rss - rss) <= 1e-9 * rss
    np.testing.assert_allclose(fit.cov, cov, rtol=1e-8, atol=1e-15)
    stacked = ols(e, X)
    np.testing.assert_allclose(stacked[0], fit.coef, rtol=1e-12, atol=1e-15)


def test_the_shifted_search_handles_an_annihilated_column_anywhere() -> None:
    """A basis with a zero column (a level after a random-walk filter) in first place and
    elsewhere: the correlation search chooses as the explicit search over every
    delayed column does."""
    rng = np.random.default_rng(run_seed())
    n = 300
    first = np.cumsum(rng.normal(size=n)) * 0.1 + 1.0
    shifts = np.arange(0, n - 20)
    candidates = np.column_stack([np.concatenate([np.zeros(s), first[: n - s]]) for s in shifts])
    X = rng.normal(size=(n, 2))
    for basis in (np.column_stack([np.zeros(n), X]), np.column_stack([X, np.zeros(n)])):
        e = 3.0 * candidates[:, 111] + X @ np.array([0.5, -1.0]) + rng.normal(size=n)
        assert best_shifted_column(e, first, shifts, basis) == best_column(e, candidates, basis)
