"""Scenario signal semantics: disturbances (step, ramp, random walk), set-point schedules."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sim.model import SAMPLE_TIME_H
from sim.scenario import Scenario, load_scenario, parse_scenario

T = SAMPLE_TIME_H


def _scenario_with(tmp_path: Path, extra: str) -> Scenario:
    base = 'name = "sig"\nduration_h = 5.0\nseed = 1\n[noise]\n'
    path = tmp_path / "scenario.toml"
    path.write_text(base + extra)
    return load_scenario(path)


def _grid(hours: float) -> np.ndarray:
    return np.arange(round(hours / T) + 1) * T


@pytest.mark.parametrize("at_h", [2.0, 2.0 + 0.4 * T], ids=["on-grid", "off-grid"])
def test_step_and_ramp_disturbances(tmp_path: Path, at_h: float) -> None:
    sc = _scenario_with(
        tmp_path,
        f'[[disturbance]]\ncv = "LOAD"\nkind = "step"\nat_h = {at_h!r}\nsize = 0.005\n'
        f'[[disturbance]]\ncv = "SLEV"\nkind = "ramp"\nat_h = {at_h!r}\nsize = 0.3\n',
    )
    t = _grid(4.0)
    rng = np.random.default_rng(3)
    d = sc.disturbance_signal(t, rng)
    first = int(np.argmax(t >= at_h))
    assert t[first - 1] < at_h <= t[first] + 1e-12
    load, slev, pse = d[:, 1], d[:, 2], d[:, 0]
    assert np.all(load[:first] == 0.0) and np.all(load[first:] == 0.005)
    assert np.all(slev[:first] == 0.0)
    np.testing.assert_allclose(slev[first:], 0.3 * (t[first:] - at_h), rtol=0, atol=1e-14)
    assert np.all(pse == 0.0)
    # scale multiplies every disturbance; scale 0 gives a clean plant
    np.testing.assert_allclose(
        sc.disturbance_signal(t, rng, scale=0.5), 0.5 * d, rtol=1e-14, atol=0
    )
    assert np.all(sc.disturbance_signal(t, rng, scale=0.0) == 0.0)


RW_AT_H = 1.0
RW_SIZE = 0.002
RW_DRAWS = 3000


@pytest.fixture(scope="module")
def random_walk_draws(tmp_path_factory: pytest.TempPathFactory) -> tuple[np.ndarray, np.ndarray]:
    tmp = tmp_path_factory.mktemp("rw")
    sc = _scenario_with(
        tmp,
        f'[[disturbance]]\ncv = "PSE"\nkind = "random_walk"\nat_h = {RW_AT_H}\nsize = {RW_SIZE}\n',
    )
    t = _grid(3.0)
    rng = np.random.default_rng(12345)
    draws = np.stack([sc.disturbance_signal(t, rng)[:, 0] for _ in range(RW_DRAWS)])
    return t, draws


def test_random_walk_is_zero_until_and_at_its_start(
    random_walk_draws: tuple[np.ndarray, np.ndarray],
) -> None:
    """A walk that starts at at_h has moved 0 at t = at_h (as the ramp has)."""
    t, draws = random_walk_draws
    n_start = int(np.argmax(t >= RW_AT_H - 1e-12))
    assert np.all(draws[:, :n_start] == 0.0)
    assert np.all(draws[:, n_start] == 0.0), (
        f"random walk already has std {draws[:, n_start].std():.3e} at t = at_h "
        f"(expected 0; {RW_SIZE} * sqrt(T) = {RW_SIZE * math.sqrt(T):.3e})"
    )


@pytest.mark.parametrize("k", [1, 4, 36, 360, 720], ids=lambda k: f"at_h+{k}T")
def test_random_walk_std_grows_with_sqrt_of_elapsed_time(
    random_walk_draws: tuple[np.ndarray, np.ndarray], k: int
) -> None:
    """Var(w(t)) = size^2 (t - at_h), judged over many independent draws.

    The sample variance of R normal draws has relative standard deviation
    sqrt(2 / (R - 1)); 5 of those (plus 5 standard errors for the mean) bound a
    false alarm at about 1e-6 per check.
    """
    t, draws = random_walk_draws
    n_start = int(np.argmax(t >= RW_AT_H - 1e-12))
    n = n_start + k
    expected_var = RW_SIZE**2 * (t[n] - RW_AT_H)
    x = draws[:, n]
    ratio = x.var(ddof=1) / expected_var
    assert abs(ratio - 1.0) <= 5.0 * math.sqrt(2.0 / (RW_DRAWS - 1)), (
        f"Var ratio {ratio:.3f} at t - at_h = {k} samples"
    )
    assert abs(x.mean()) <= 5.0 * math.sqrt(expected_var / RW_DRAWS)


def test_random_walk_is_reproducible_from_the_rng(tmp_path: Path) -> None:
    sc = _scenario_with(
        tmp_path, '[[disturbance]]\ncv = "PSE"\nkind = "random_walk"\nat_h = 0.5\nsize = 0.002\n'
    )
    t = _grid(2.0)
    a = sc.disturbance_signal(t, np.random.default_rng(99))
    b = sc.disturbance_signal(t, np.random.default_rng(99))
    c = sc.disturbance_signal(t, np.random.default_rng(100))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_setpoint_schedule_applies_changes_at_the_right_sample() -> None:
    data = tomllib.loads(
        'name = "sp"\nduration_h = 3.0\nseed = 1\n[noise]\n'
        "[[setpoint]]\nat_h = 2.0\nPSE = 0.82\n"  # listed first, applies last
        "[[setpoint]]\nat_h = 1.0\nLOAD = 0.50\n"
        "[[setpoint]]\nat_h = 0.5\nLOAD = 0.47\n"
        f"[[setpoint]]\nat_h = {1.5 + 0.3 * T!r}\nSLEV = 31.0\n"  # between samples
    )
    sc = parse_scenario(data, "<test>")
    y0 = np.array([0.80, 0.45, 30.0])
    t = _grid(3.0)
    r = sc.setpoint_schedule(y0, t)
    assert r.shape == (len(t), 3)

    def expected(n: int) -> list[float]:
        tn = n * T
        pse = 0.82 if n >= 720 else 0.80
        load = 0.50 if n >= 360 else (0.47 if n >= 180 else 0.45)
        slev = 31.0 if tn >= 1.5 + 0.3 * T else 30.0
        return [pse, load, slev]

    for n in (0, 179, 180, 181, 359, 360, 540, 541, 542, 719, 720, len(t) - 1):
        assert r[n].tolist() == expected(n), n
    # the off-grid change lands on the first sample at or after at_h: sample 541
    assert r[540, 2] == 30.0 and r[541, 2] == 31.0
    # y0 is not modified
    assert y0.tolist() == [0.80, 0.45, 30.0]
