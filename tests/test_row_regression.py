"""The sensitivity detector's row statistics keep their size under coloured noise.

Synthetic residuals (independent of the plant, so nothing should be flagged) are
regressed on the real sensitivities of a closed-loop window: white measurement noise,
a random-walk disturbance seen through it, a step disturbance, a ramp (drift), a
ramp that starts inside the window and a random walk with drift. A test at 99%
(Bonferroni over the row) should flag a row in about 1% of draws; Newey-West
covariances on these smooth regressors flagged 7-27%, without a drift term a PSE
ramp of 0.005/h flagged g11 every time, and an onset fitted jointly with the
elements flagged 9-17% of PSE rows under a late ramp. The draws
come from a seed that changes per run and is printed (``MPM_TEST_SEED``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy import stats

from monitor.config import Config
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from plugins.row_regression import Block, select_row
from plugins.sensitivity import SensitivityDetector
from sim.model import SAMPLE_TIME_H, paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import load_scenario
from tests.run_seeds import run_seed

DRAWS = 80
NOISE = 5e-4
ALARMS: dict[str, int] = {}  # flagged rows per noise kind and row, pooled at the end


def _white(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.normal(size=n) * NOISE


def _random_walk(rng: np.random.Generator, n: int) -> np.ndarray:
    walk = np.cumsum(rng.normal(size=n)) * 0.002 * np.sqrt(SAMPLE_TIME_H)
    return walk + _white(rng, n)


def _step(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.where(np.arange(n) > int(rng.integers(n // 4, 3 * n // 4)), 0.005, 0.0) + _white(
        rng, n
    )


def _ramp(rng: np.random.Generator, n: int) -> np.ndarray:
    rate = rng.uniform(-0.005, 0.005)  # CV units per hour (PSE drifts of 0.005/h)
    return rate * np.arange(n) * SAMPLE_TIME_H + _white(rng, n)


def _late_ramp(rng: np.random.Generator, n: int) -> np.ndarray:
    """A ramp that starts inside the window (a drift setting in mid-run)."""
    rate = rng.uniform(-0.005, 0.005)
    onset = int(rng.uniform(0.2, 0.8) * n)
    return rate * np.maximum(np.arange(n) - onset, 0) * SAMPLE_TIME_H + _white(rng, n)


def _walk_and_ramp(rng: np.random.Generator, n: int) -> np.ndarray:
    return _random_walk(rng, n) + _ramp(rng, n) - _white(rng, n)


@pytest.fixture(scope="module")
def seed() -> int:
    return run_seed()


@pytest.fixture(scope="module")
def window(config: Config) -> Window:
    model = paper_model()
    traj = simulate_run(load_scenario("nominal"), model, model, config, run_streams(11)[0])
    return Window.from_trajectory(traj, model, OP)


@pytest.mark.parametrize("row", [0, 1], ids=["PSE", "LOAD"])
@pytest.mark.parametrize(
    "noise",
    [_white, _random_walk, _step, _ramp, _late_ramp, _walk_and_ramp],
    ids=["white", "walk", "step", "ramp", "late-ramp", "walk+ramp"],
)
def test_false_alarm_rate_is_near_nominal(
    window: Window,
    seed: int,
    row: int,
    noise: Callable[[np.random.Generator, int], np.ndarray],
) -> None:
    detector = SensitivityDetector()
    blocks = detector.row_blocks(window, row, {0, 1, 2})
    rng = np.random.default_rng([seed, row, len(ALARMS)])
    flagged = 0
    for _ in range(DRAWS):
        e = noise(rng, window.n_samples)
        flagged += bool(select_row(e - e[0], blocks, detector.options).selected)
    ALARMS[f"{noise.__name__}-{row}"] = flagged
    # Nominal size at most 1%: fail when this cell alone is implausible under 1%
    # (P(X >= limit | p = 0.01) < 1e-3, i.e. about 7%). Known weakness: a random walk
    # *with* drift gives 4-5% (the drift column competes with integrating elements
    # whose step responses are ramps); that cell is held at 5%, not 1%.
    rate = 0.05 if noise is _walk_and_ramp else 0.01
    limit = int(stats.binom.isf(1e-3, DRAWS, rate)) + 1
    assert flagged < limit, f"{flagged}/{DRAWS} rows flagged on pure {noise.__name__} noise"


def test_pooled_false_alarm_rate_is_at_most_nominal() -> None:
    """All cells together: a rise to a few percent in any of them fails here."""
    if len(ALARMS) < 12:
        pytest.skip("needs the twelve size cells above in the same run")
    draws = DRAWS * len(ALARMS)
    limit = int(stats.binom.isf(1e-3, draws, 0.018)) + 1  # 1% in ten cells, 5% in two
    assert sum(ALARMS.values()) < limit, ALARMS


def test_a_real_shift_is_flagged_with_the_right_size(window: Window) -> None:
    detector = SensitivityDetector()
    blocks = detector.row_blocks(window, 1, {0, 1, 2})
    g21 = next(b for b in blocks if b.element == "g21")
    rng = np.random.default_rng(5)
    e = 0.5 * g21.X[:, 0] + _white(rng, window.n_samples)
    row = select_row(e - e[0], blocks, detector.options)
    assert row.selected == ["g21"] and not row.ambiguous  # no rival takes a real shift
    value, se = row.stats["g21"].shifts["k"]
    assert abs(value - 0.5) < 4 * se


def test_an_unexcited_look_alike_makes_the_chosen_element_inconclusive(
    window: Window, seed: int
) -> None:
    """An element left out of the row's blocks (its MV moved too little for a verdict)
    whose output could have made the residual as well as the chosen element's: the
    chosen element is then ambiguous with it, not a plain mismatch. The look-alike here
    is made to match g21's gain column, so it fits as well whatever the noise."""
    detector = SensitivityDetector()
    blocks = detector.row_blocks(window, 1, {0, 1})
    g21 = next(b for b in blocks if b.element == "g21")
    e = 0.5 * g21.X[:, 0] + _white(np.random.default_rng(seed), window.n_samples)
    plain = select_row(e - e[0], blocks, detector.options)
    assert plain.selected == ["g21"] and not plain.ambiguous
    look_alike = Block("g23", ("k",), (1.0,), g21.X[:, :1].copy())
    guarded = select_row(e - e[0], blocks, detector.options, unexcited={"g23": look_alike})
    assert guarded.selected == ["g21"]
    assert guarded.ambiguous == {"g21": ["g23 (too weakly excited to judge)"]}


@pytest.mark.parametrize("row", [0, 1], ids=["PSE", "LOAD"])
def test_a_step_just_after_the_setpoint_move_names_no_element(
    window: Window, seed: int, row: int
) -> None:
    """A perfect model whose residual holds a step 5-10 noise standard deviations high,
    0-20 samples after the set-point move (where the MVs' responses rise fastest): it
    looks like a gain change of the elements that moved. With the step rival nothing is
    called a mismatch; without it (``step_rivals = 0``) the LOAD row names an element
    in a third to a half of the draws, the PSE row in some."""
    detector = SensitivityDetector()
    blocks = detector.row_blocks(window, row, {0, 1, 2})
    move = 1 + max(int(np.argmax(np.abs(np.diff(b.X[:, 0])))) for b in blocks)
    rng = np.random.default_rng([seed, row])
    n, draws = window.n_samples, 16
    named = {True: 0, False: 0}
    for _ in range(draws):
        onset = move + int(rng.integers(0, 21))
        size = rng.uniform(5.0, 10.0) * NOISE * rng.choice([-1.0, 1.0])
        e = np.where(np.arange(n) >= onset, size, 0.0) + _white(rng, n)
        for guard in named:
            options = {**detector.options, "step_rivals": int(guard)}
            result = select_row(e - e[0], blocks, options)
            named[guard] += any(x not in result.ambiguous for x in result.selected)
    assert named[True] == 0, named
    if row == 1:
        assert named[False] >= 2, named  # a case the rival is needed for


def test_a_step_elsewhere_does_not_hide_a_real_shift(window: Window, seed: int) -> None:
    """A real gain shift of g21 and a step disturbance of the LOAD row, 5-10 noise
    standard deviations high, well after the set-point move. The step rival is weighed
    against the chosen elements given a step of their own; weighed against them without
    one (as it was), a rival fitting the real step rather than g21's error won on the
    step alone and called a clear g21 shift "inconclusive" in 8-11 of 16 draws. (g22
    may still fit about as well: one set-point move moves both MVs.) Measured now over
    480 draws: g21 not chosen once, called "a step disturbance instead" once; so at
    most two of 16 may miss (three or more: about 4e-5 at that rate)."""
    detector = SensitivityDetector()
    blocks = detector.row_blocks(window, 1, {0, 1, 2})
    g21 = next(b for b in blocks if b.element == "g21")
    move = 1 + max(int(np.argmax(np.abs(np.diff(b.X[:, 0])))) for b in blocks)
    rng = np.random.default_rng([seed, 21])
    n = window.n_samples
    misses = []
    for _ in range(16):
        onset = int(rng.integers(move + n // 10, n - n // 20))
        size = rng.uniform(5.0, 10.0) * NOISE * rng.choice([-1.0, 1.0])
        e = 0.5 * g21.X[:, 0] + np.where(np.arange(n) >= onset, size, 0.0) + _white(rng, n)
        row = select_row(e - e[0], blocks, detector.options)
        if row.selected != ["g21"] or "a step disturbance instead" in row.ambiguous.get("g21", []):
            misses.append((onset, size, row.selected, row.ambiguous))
    assert len(misses) <= 2, misses
