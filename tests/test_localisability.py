"""The benchmark's oracle: is a true mismatch localisable in its window at its noise?

The noncentrality is checked against its meaning (the mean squared z of the GLS
amplitude test is ``1 + lambda``) by Monte Carlo under white noise and under a random
walk; a change its look-alikes can mimic scores zero. On a window of the bundled paper
case each piece is checked against an independent computation: the true change against
its closed form, the look-alike columns against finite differences of the simulator,
the alternative set against the distribution's kinds, lambda against a brute-force
least-squares minimum and its exact scaling with noise, and the oracle's stated power
``Phi(sqrt(lambda) - 3.29)`` against the rejection rate of the test it describes.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import linalg
from scipy.stats import binom

from monitor.config import Config
from monitor.localisability import (
    LOCALISABLE,
    Z_TEST,
    alternatives,
    kind_columns,
    localisability,
    noncentrality,
    nuisance_and_noise,
    oracle_power,
    true_changes,
)
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from sim.lti import simulate_elements
from sim.model import Element, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from sim.scenario import load_scenario
from tests.run_seeds import run_seed


def _mean_z_squared(
    rng: np.random.Generator, change: np.ndarray, nuisance: np.ndarray, cov: np.ndarray, draws: int
) -> float:
    """Mean squared z of the GLS estimate of the change's amplitude (known covariance)."""
    factor = linalg.cholesky(cov, lower=True)
    X = linalg.solve_triangular(factor, np.column_stack([change, nuisance]), lower=True)
    xtx_inv = np.linalg.inv(X.T @ X)
    noise = factor @ rng.standard_normal((len(change), draws))
    y = linalg.solve_triangular(factor, change[:, None] + noise, lower=True)
    beta = xtx_inv @ (X.T @ y)
    return float(np.mean(beta[0] ** 2 / xtx_inv[0, 0]))


@pytest.mark.parametrize("walk", [0.0, 2e-4])
def test_the_noncentrality_is_the_mean_squared_z_minus_one(walk: float) -> None:
    rng = np.random.default_rng(run_seed())
    n = 300
    t = np.linspace(0.0, 5.0, n)
    nuisance = np.column_stack([np.ones(n), 1 - np.exp(-np.clip(t - 1, 0, None))])
    change = 0.0004 * np.clip(t - 2, 0, None) ** 1.5
    cov = 1e-3**2 * np.eye(n) + walk**2 * np.minimum.outer(t, t)
    lam = noncentrality(change, nuisance, cov if walk else 1e-3**2)
    assert 10 < lam < 100
    draws = 4000
    mean = _mean_z_squared(rng, change, nuisance, cov, draws)
    # z^2 is noncentral chi-square(1, lam): variance 2 (1 + 2 lam). 3.29 standard errors:
    # a false failure below 1e-3; a lambda off by 10% (at lam >= 10, >= 1 against an SE
    # of at most 0.22) fails nearly always.
    assert abs(mean - (1 + lam)) < 3.29 * np.sqrt(2 * (1 + 2 * lam) / draws), (mean, lam)


def test_a_change_its_look_alikes_can_mimic_is_not_localisable() -> None:
    rng = np.random.default_rng(run_seed())
    nuisance = rng.standard_normal((200, 3))
    mimic = nuisance @ np.array([0.3, -1.0, 2.0])
    assert noncentrality(mimic, nuisance, 0.01) == pytest.approx(0.0, abs=1e-9)
    other = rng.standard_normal(200)
    assert noncentrality(other, nuisance, 0.04) == pytest.approx(
        noncentrality(other, nuisance, 0.01) / 4
    )


GAIN = 1.5


@pytest.fixture(scope="module")
def paper_window(config: Config):  # type: ignore[no-untyped-def]
    """A window of the bundled g21 case with g21's gain x1.5, white noise only."""
    scenario = load_scenario("gain-g21")
    model = paper_model()
    el = model["g21"]
    plant = model.with_element("g21", Element(el.k * GAIN, el.a, el.th))
    traj = simulate_run(scenario, plant, model, config, run_streams(scenario.seed)[1])
    return Window.from_trajectory(traj, model, PAPER_OPERATING_POINT), plant, scenario


def test_the_true_change_is_the_gain_error_times_the_element_output(paper_window) -> None:
    window, plant, _ = paper_window
    change = true_changes(window, plant, ["g21"])["g21"]
    expected = (GAIN - 1.0) * window.element_outputs[:, 1, 0]
    assert np.ptp(expected) > 0
    np.testing.assert_allclose(change, expected, rtol=1e-9, atol=1e-12 * np.ptp(expected))


@pytest.mark.parametrize("name", ["g12", "g23"])
def test_look_alike_columns_are_the_simulators_finite_differences(paper_window, name) -> None:
    window, _, _ = paper_window
    j, i = int(name[1]) - 1, int(name[2]) - 1
    model = window.model
    el = model[name]
    h = 1e-6

    def output(k: float, a: float, th: float) -> np.ndarray:
        m = model.with_element(name, Element(k, a, th))
        return simulate_elements(m, window.du, window.initial_state)[:, j, i]

    def log_step(f: float) -> dict[str, np.ndarray]:
        return {
            "gain": output(el.k * f, el.a, el.th),
            "pole": output(el.k, el.a * f, el.th),
            "time_constant": output(el.k / f, el.a / f, el.th),
        }

    up, down = log_step(math.exp(h)), log_step(math.exp(-h))
    cols = kind_columns(window, name)
    expected_kinds = {"gain", "time_constant", "delay"} | ({"pole"} if j == 0 else set())
    assert set(cols) == expected_kinds
    for kind in expected_kinds - {"delay"}:
        fd = (up[kind] - down[kind]) / (2 * h)
        scale = np.max(np.abs(fd)) + 1e-300
        assert np.max(np.abs(cols[kind] - fd)) < 1e-5 * scale, kind
    dt = 1e-7  # the right derivative in the delay (exact within a sample interval)
    fd = (output(el.k, el.a, el.th + dt) - output(el.k, el.a, el.th)) / dt
    assert np.max(np.abs(cols["delay"] - fd)) < 1e-4 * (np.max(np.abs(fd)) + 1e-300)


def test_the_alternatives_are_the_siblings_two_at_a_time_in_the_drawn_kinds(paper_window) -> None:
    window, _, _ = paper_window
    assert len(alternatives(window, "g21")) == 3 * 3  # g22 x g23, three kinds each
    assert len(alternatives(window, "g11")) == 4 * 4  # the PSE row also draws poles
    assert all(a.shape == (window.n_samples, 2) for a in alternatives(window, "g11"))


def test_lambda_is_the_brute_force_minimum_and_scales_with_the_noise(paper_window) -> None:
    window, plant, scenario = paper_window
    change = true_changes(window, plant, ["g21"])["g21"]
    lam = localisability(window, scenario, {"g21": change})["g21"]
    shared, variance = nuisance_and_noise(window, scenario, "g21")
    assert np.ndim(variance) == 0 and variance == pytest.approx(scenario.noise_std()[1] ** 2)
    brute = []
    for alt in alternatives(window, "g21"):
        X = np.hstack([shared, alt])
        fit = np.linalg.lstsq(X, change, rcond=None)[0]
        brute.append(float(np.sum((change - X @ fit) ** 2)) / variance)
    assert lam == pytest.approx(min(brute), rel=1e-6)
    assert lam > LOCALISABLE  # the bundled case holds the information
    noisy = dataclasses.replace(scenario, noise={cv: 10 * v for cv, v in scenario.noise.items()})
    assert localisability(window, noisy, {"g21": change})["g21"] == pytest.approx(
        lam / 100, rel=1e-9
    )


def test_the_oracles_power_is_its_tests_rejection_rate(paper_window) -> None:
    """The z test at 0.1% of an amplitude scaled to lambda = 20 (power 88%) against the
    hardest alternative, under the window's white noise."""
    window, plant, scenario = paper_window
    rng = np.random.default_rng(run_seed())
    change = true_changes(window, plant, ["g21"])["g21"]
    lam = localisability(window, scenario, {"g21": change})["g21"]
    target = 20.0
    change = change * math.sqrt(target / lam)
    shared, variance = nuisance_and_noise(window, scenario, "g21")
    alts = alternatives(window, "g21")
    hardest = min(alts, key=lambda a: noncentrality(change, np.hstack([shared, a]), variance))
    X = np.column_stack([change, shared, hardest])
    xtx_inv = np.linalg.inv(X.T @ X)
    draws = 2000
    y = change[:, None] + math.sqrt(variance) * rng.standard_normal((len(change), draws))
    z = (xtx_inv @ (X.T @ y))[0] / math.sqrt(variance * xtx_inv[0, 0])
    found = int(np.sum(np.abs(z) > Z_TEST))
    power = oracle_power(target)
    assert power == pytest.approx(0.88, abs=0.01)
    # Accept the found count inside the central 1 - 1e-3 of Binomial(draws, power); a
    # doubled miss rate (power 76%) falls inside it with probability far below 0.1.
    lo, hi = binom.ppf(5e-4, draws, power), binom.isf(5e-4, draws, power)
    doubled = 1 - 2 * (1 - power)
    assert binom.cdf(hi, draws, doubled) - binom.cdf(lo - 1, draws, doubled) < 0.1
    assert lo <= found <= hi, (found, draws, power)
