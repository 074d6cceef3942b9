"""The correlation detectors' shared statistics: lagged correlations, their bounds, OE fits.

Split from ``tests/test_correlation_detectors.py`` (the detectors on simulated windows):
these tests need no closed-loop window, only the statistics of
:mod:`plugins.correlation_stats` and :mod:`plugins.oe_fit` on synthetic series.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal, stats

from plugins import correlation_stats as cs
from plugins import oe_fit, partial_correlation
from sim.model import SAMPLE_TIME_H
from tests.run_seeds import run_seed

# --- shared statistics --------------------------------------------------------------------


def test_lagged_correlation_sign_convention_and_formula() -> None:
    rng = np.random.default_rng(7)
    y = rng.normal(size=600)
    x = np.concatenate([np.zeros(5), y[:-5]]) + 0.5 * rng.normal(size=600)
    lags = list(range(-8, 9))
    values = cs.lagged_correlation(x, y, lags)
    assert lags[int(np.argmax(values))] == 5  # y leads x by 5 samples: positive lag
    xc, yc = x - x.mean(), y - y.mean()
    for k in (-3, 0, 5):
        direct = (xc[k:] @ yc[: len(yc) - k] if k >= 0 else xc[:k] @ yc[-k:]) / math.sqrt(
            (xc @ xc) * (yc @ yc)
        )
        assert values[lags.index(k)] == pytest.approx(direct, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("phi", [0.0, 0.9])
def test_bartlett_bound_holds_its_level_on_independent_ar1_pairs(phi: float) -> None:
    """One lag per pair (lags 1..60 in turn), so the trials are independent: binomial."""
    rng = np.random.default_rng(20260513)
    n, pairs = 1800, 2000
    x = signal.lfilter([1.0], [1.0, -phi], rng.normal(size=(pairs, n)), axis=1)
    y = signal.lfilter([1.0], [1.0, -phi], rng.normal(size=(pairs, n)), axis=1)
    over = naive = 0
    for r in range(pairs):
        lag = [1 + r % 60]
        c = abs(cs.lagged_correlation(x[r], y[r], lag)[0])
        over += c > cs.bartlett_bound(x[r], y[r], lag)[0]
        naive += c > cs.Z99 / math.sqrt(n)
    spread = 4.0 * math.sqrt(0.01 * 0.99 / pairs)  # four binomial standard deviations
    assert abs(over / pairs - 0.01) <= spread
    if phi > 0:  # the naive bound is blind to autocorrelation: exceeded far more often
        assert naive / pairs > 0.01 + 10 * spread


def test_partialled_bound_holds_under_a_step_disturbance() -> None:
    """A nominal row whose residual holds a step disturbance (not stationary), against
    one set-point step response as the MV side, both partialled on a level, a line and
    hourly hinges and low-passed like ``partial_correlation``'s sides. Flagged above 0.4
    and the 99.9% bound at the largest |correlation| over lags 1-60. With the partialled
    columns' degrees of freedom taken off Bartlett's effective pairs 1-2.5% of trials
    flag, without 5%: a step-shaped disturbance near the set-point step is a look-alike
    no bound removes, but the correction takes most of it. Seed per run."""
    rng = np.random.default_rng(run_seed())
    n, trials = 1800, 1000
    t = np.linspace(0.0, 5.0, n)
    hinges = [np.maximum(t - k, 0.0) for k in (1.0, 2.0, 3.0, 4.0)]
    q, _ = np.linalg.qr(np.column_stack([np.ones(n), t, *hinges]))
    partialled = q.shape[1] - 1
    z = float(stats.norm.isf(0.0005))
    lags = list(range(1, 61))

    def side(x: np.ndarray) -> np.ndarray:
        f = cs.lowpass(x, partial_correlation.MODEL_PREFILTER_H, SAMPLE_TIME_H)
        out: np.ndarray = f - q @ (q.T @ f)
        return out

    flags = {True: 0, False: 0}
    for _ in range(trials):
        at, tau = rng.uniform(0.5, 3.0), rng.uniform(0.1, 0.5)
        mv_side = side(np.where(t > at, 1.0 - np.exp(-(t - at) / tau), 0.0))
        step = np.where(t > rng.uniform(0.5, 4.5), rng.choice([-1.0, 1.0]) * 0.003, 0.0)
        residual = side(step + 0.001 * rng.normal(size=n))
        values = cs.lagged_correlation(residual, mv_side, lags)
        k = int(np.argmax(np.abs(values)))
        for correct in flags:
            bound = cs.bartlett_bound(
                residual, mv_side, [lags[k]], z=z, partialled=partialled if correct else 0
            )[0]
            flags[correct] += bool(abs(values[k]) > max(bound, 0.4))
    assert flags[True] <= 0.04 * trials, flags
    assert flags[True] <= 0.75 * flags[False], flags  # the correction takes a quarter or more


def test_reflection_coefficients_round_trip_and_stabilise() -> None:
    f = np.asarray(np.poly([0.95, 0.5 + 0.3j, 0.5 - 0.3j]).real, dtype=np.float64)
    assert oe_fit.poly_from_reflection(oe_fit.reflection_from_poly(f)) == pytest.approx(f)
    unstable = np.asarray(np.poly([1.2, 0.3, -0.5]).real, dtype=np.float64)
    kappa = oe_fit.reflection_from_poly(unstable)
    assert np.all(np.abs(kappa) < 1.0)
    assert np.max(np.abs(np.roots(oe_fit.poly_from_reflection(kappa)))) < 1.0


def test_fit_oe_recovers_two_inputs_with_separate_denominators() -> None:
    rng = np.random.default_rng(3)
    n, noise = 1800, 0.05
    u1 = np.repeat(rng.choice([-1.0, 1.0], size=n // 10), 10)
    u2 = np.repeat(rng.choice([-1.0, 1.0], size=n // 15), 15)
    f1, f2 = np.poly([0.9, 0.6, 0.3]).real, np.poly([0.8, 0.5 + 0.2j, 0.5 - 0.2j]).real
    clean = signal.lfilter([0, 0.2, -0.1, 0.05], f1, u1) + signal.lfilter([0, 0.1, 0.05], f2, u2)
    fit = oe_fit.fit_oe(clean + noise * rng.normal(size=n), [u1, u2], max_nfev=200)
    assert len(fit.f) == 2 and all(len(f) == 4 for f in fit.f)
    assert fit.max_pole < 1.0
    assert np.std(fit.yhat - clean) < 0.3 * noise  # the model error is well under the noise
    assert fit.fit_percent > 80.0


# --- the surrogate bound ----------------------------------------------------------------------


def step_response(n: int, at: int, tau: float) -> np.ndarray:
    t = np.arange(n, dtype=np.float64)
    out: np.ndarray = 1.0 - np.exp(-np.maximum(t - at, 0.0) / tau)
    return out


def test_surrogate_bound_matches_a_time_domain_simulation() -> None:
    """The Parseval shortcut equals phase-randomised copies built, purged and correlated
    in the time domain (same phases, so the same copies)."""
    rng = np.random.default_rng(11)
    n, lags = 600, list(range(1, 21))
    noise = np.cumsum(rng.normal(size=n)) * 0.1 + rng.normal(size=n)
    drift = np.linspace(-1.0, 1.0, n)[:, None]
    basis = cs.orthonormal_basis(drift, n)
    y = step_response(n, 150, 40.0)
    y = y - basis @ (basis.T @ y)
    phases = cs.random_phases(n, 300, np.random.default_rng(5))
    fast = cs.surrogate_bound(noise, y, lags, basis, phases, level=0.9)
    amp = np.abs(np.fft.rfft(noise - noise.mean()))
    amp[0] = 0.0
    copies = np.fft.irfft(amp * (phases[0] + 1j * phases[1]), n, axis=1)
    copies -= (copies @ basis) @ basis.T
    peaks = [np.max(np.abs(cs.lagged_correlation(c, y, lags))) for c in copies]
    assert fast == pytest.approx(float(np.quantile(peaks, 0.9)), rel=1e-3)


@pytest.mark.parametrize("kind", ["ar1", "random_walk", "ramp_from_mid_window"])
def test_correlation_verdict_holds_its_size_under_coloured_noise_and_drift(kind: str) -> None:
    """Residuals independent of one smooth set-point response, level and drift purged
    from both: at 99 % the largest correlation over 30 lags passes its bound in about
    1 % of trials (measured 0.3-1.3 %), where the plain bound passes far more often.
    Seed printed per run."""
    seed = int(np.random.SeedSequence().entropy % 2**32)  # type: ignore[operator]
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    n, trials, lags = 900, 150, list(range(1, 31))
    t = np.arange(n, dtype=np.float64)
    drift = np.column_stack([t / n, np.maximum(t - n / 2, 0.0) / n])
    over = naive = 0
    for _ in range(trials):
        y = cs.partial_out(step_response(n, int(rng.integers(100, 500)), 80.0), drift)
        white = rng.normal(size=n)
        if kind == "ar1":
            x = signal.lfilter([1.0], [1.0, -0.95], white)
        elif kind == "random_walk":
            x = np.cumsum(white) * 0.2 + white
        else:
            onset = rng.uniform(0.1, 0.6) * n
            x = white + 3.0 * np.maximum(t - onset, 0.0) / n + np.cumsum(white) * 0.05
        verdict = cs.correlation_verdict(cs.partial_out(x, drift), y, lags, 0.0, level=0.99)
        over += verdict.verdict == "mismatch"
        assert verdict.score is not None
        naive += verdict.score > cs.Z99 / math.sqrt(n)
    # nominal 1 %: 1.5 expected; 8 or more is a several-fold rise (P < 1e-3 at 1 %)
    assert over <= 7, (over, trials)
    assert naive > 5 * max(over, 1)
