"""The benchmark's oracle: is a true mismatch localisable in its window at its noise?

The noncentrality is checked against its meaning (the mean squared z of the GLS
amplitude test is ``1 + lambda``) by Monte Carlo under white noise and under a
random walk; a change its look-alikes can mimic scores zero; and on windows of the
bundled paper case the oracle finds g21's error localisable at the bundled noise and
not at a hundred times it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import linalg

from monitor.config import Config
from monitor.localisability import (
    LOCALISABLE,
    localisability,
    look_alikes,
    noncentrality,
    true_changes,
)
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from sim.model import paper_model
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
    # z^2 is noncentral chi-square(1, lam): variance 2 (1 + 2 lam).
    assert abs(mean - (1 + lam)) < 5 * np.sqrt(2 * (1 + 2 * lam) / draws), (mean, lam)


def test_a_change_its_look_alikes_can_mimic_is_not_localisable() -> None:
    rng = np.random.default_rng(run_seed())
    nuisance = rng.standard_normal((200, 3))
    mimic = nuisance @ np.array([0.3, -1.0, 2.0])
    assert noncentrality(mimic, nuisance, 0.01) == pytest.approx(0.0, abs=1e-9)
    other = rng.standard_normal(200)
    assert noncentrality(other, nuisance, 0.04) == pytest.approx(
        noncentrality(other, nuisance, 0.01) / 4
    )


def _paper_window(config: Config, seed: int, noise_scale: float) -> tuple:
    scenario = load_scenario("gain-g21")
    noise = {cv: v * noise_scale for cv, v in scenario.noise.items()}
    scenario = dataclasses.replace(scenario, seed=seed, noise=noise)
    model = paper_model()
    plant = scenario.plant_model(model)
    traj = simulate_run(scenario, plant, model, config, run_streams(scenario.seed)[1])
    return Window.from_trajectory(traj, model, PAPER_OPERATING_POINT), plant, scenario


@pytest.mark.parametrize("seed", [101, 103])
def test_the_paper_case_is_localisable_at_its_noise_and_not_at_a_hundred_times(
    config: Config, seed: int
) -> None:
    window, plant, scenario = _paper_window(config, seed, 1.0)
    lam = localisability(window, scenario, true_changes(window, plant, ["g21"]))["g21"]
    assert lam > 10 * LOCALISABLE, lam
    nuisance, _ = look_alikes(window, scenario, "g21")
    assert nuisance.shape[1] >= 3  # a level and the gains of g22 and g23 at least
    noisy, plant, scenario = _paper_window(config, seed, 100.0)
    assert localisability(noisy, scenario, true_changes(noisy, plant, ["g21"]))["g21"] < LOCALISABLE
