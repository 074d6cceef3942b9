"""The sensitivity detector's row statistics keep their size under coloured noise.

Synthetic residuals (independent of the plant, so nothing should be flagged) are
regressed on the real sensitivities of a closed-loop window: white measurement noise,
a random-walk disturbance seen through it, and a step disturbance. A test at 99%
(Bonferroni over the row) should flag a row in about 1% of draws; Newey-West
covariances on these smooth regressors flagged 7-27%.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy import stats

from monitor.config import Config
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from plugins.row_regression import select_row
from plugins.sensitivity import SensitivityDetector
from sim.model import SAMPLE_TIME_H, paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import load_scenario

DRAWS = 60
NOISE = 5e-4


def _white(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.normal(size=n) * NOISE


def _random_walk(rng: np.random.Generator, n: int) -> np.ndarray:
    walk = np.cumsum(rng.normal(size=n)) * 0.002 * np.sqrt(SAMPLE_TIME_H)
    return walk + _white(rng, n)


def _step(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.where(np.arange(n) > int(rng.integers(n // 4, 3 * n // 4)), 0.005, 0.0) + _white(
        rng, n
    )


@pytest.fixture(scope="module")
def window(config: Config) -> Window:
    model = paper_model()
    traj = simulate_run(load_scenario("nominal"), model, model, config, run_streams(11)[0])
    return Window.from_trajectory(traj, model, OP)


@pytest.mark.parametrize("row", [0, 1], ids=["PSE", "LOAD"])
@pytest.mark.parametrize("noise", [_white, _random_walk, _step], ids=["white", "walk", "step"])
def test_false_alarm_rate_is_near_nominal(
    window: Window, row: int, noise: Callable[[np.random.Generator, int], np.ndarray]
) -> None:
    detector = SensitivityDetector()
    blocks = detector.row_blocks(window, row, {0, 1, 2})
    rng = np.random.default_rng(1000 + row)
    flagged = 0
    for _ in range(DRAWS):
        e = noise(rng, window.n_samples)
        flagged += bool(select_row(e - e[0], blocks, detector.options).selected)
    # Nominal size 1%; allow for the 10% materiality filter and a few % of misfit, and
    # fail only when the rate is clearly above 5%: P(X >= limit | p = 0.05) < 1e-3.
    limit = int(stats.binom.isf(1e-3, DRAWS, 0.05)) + 1
    assert flagged < limit, f"{flagged}/{DRAWS} rows flagged on pure {noise.__name__} noise"


def test_a_real_shift_is_flagged_with_the_right_size(window: Window) -> None:
    detector = SensitivityDetector()
    blocks = detector.row_blocks(window, 1, {0, 1, 2})
    g21 = next(b for b in blocks if b.element == "g21")
    rng = np.random.default_rng(5)
    e = 0.5 * g21.X[:, 0] + _white(rng, window.n_samples)
    row = select_row(e - e[0], blocks, detector.options)
    assert row.selected == ["g21"]
    value, se = row.stats["g21"].shifts["k"]
    assert abs(value - 0.5) < 4 * se
