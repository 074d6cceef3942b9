"""The updater tests' windows and updates: the study's own mismatch runs, simulated once
per test module and cached (``window``, ``update``), and the truths they are scored on.

Windows are the study's own: the mismatch run of a scenario (plant = the scenario's
perturbed model, controller = the paper's model), with the randomness the study uses
(``SeedSequence(seed).spawn(3)``, stream 1 for the mismatch run).
"""

from __future__ import annotations

import time
import tomllib
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from monitor.config import Config
from monitor.study import simulate_run
from monitor.types import Updater, UpdateResult
from monitor.window import Window
from plugins import closed_loop_id, sqp
from sim.model import SAMPLE_TIME_H, ModelMatrix, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from sim.scenario import Scenario, load_scenario, parse_scenario

T = SAMPLE_TIME_H
SEEDS = (101, 102, 103, 104, 105)
UPDATERS = ("sqp", "closed_loop_id")
FACTORIES: dict[str, Callable[..., Updater]] = {
    "sqp": sqp.SqpUpdater.from_config,
    "closed_loop_id": closed_loop_id.ClosedLoopIdUpdater.from_config,
}
CASES = {"gain-g21": ["g21"], "tau-g21-g23": ["g21", "g23"], "g11-multi": ["g11"]}
# The true plant parameters the updaters must recover.
PAPER_TRUTH = {
    ("gain-g21", "g21", "k"): 1.0725e-3,
    ("tau-g21-g23", "g21", "k"): 5.500e-4,
    ("tau-g21-g23", "g23", "k"): -1.0692e-3,
    ("g11-multi", "g11", "k"): -2.88e-4,
    ("g11-multi", "g11", "a"): 0.47056,
    ("g11-multi", "g11", "th"): 0.01221,
}
NOISE_FREE_TOL = {"k": 0.005, "a": 0.005, "th": 0.02}
RANDOM_WALK_SCENARIO = """
name = "gain-g21-load-walk"
duration_h = 5.0
seed = 101
[noise]
PSE = 0.0005
LOAD = 0.0005
SLEV = 0.05
[[setpoint]]
at_h = 1.0
LOAD = 0.50
[[mismatch]]
element = "g21"
gain = 1.5
[[disturbance]]
cv = "LOAD"
kind = "random_walk"
size = 0.005
"""


def mismatch_window(
    scenario: Scenario, config: Config, seed: int, noise_scale: float
) -> tuple[Window, ModelMatrix]:
    """The study's mismatch-run window and the true plant (mirrors monitor.study)."""
    model = paper_model()
    plant = scenario.plant_model(model)
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]
    traj = simulate_run(scenario, plant, model, config, streams[1], noise_scale=noise_scale)
    return Window.from_trajectory(traj, model, PAPER_OPERATING_POINT), plant


@pytest.fixture(scope="module")
def window(config: Config) -> Callable[..., tuple[Window, ModelMatrix]]:
    """``window(scenario, seed, noise_scale)``: cached (window, true plant)."""
    cache: dict[tuple[str, int, float], tuple[Window, ModelMatrix]] = {}

    def get(name: str, seed: int = 101, noise_scale: float = 1.0) -> tuple[Window, ModelMatrix]:
        key = (name, seed, noise_scale)
        if key not in cache:
            scenario = (
                parse_scenario(tomllib.loads(RANDOM_WALK_SCENARIO), "<test>")
                if name == "gain-g21-load-walk"
                else load_scenario(name)
            )
            cache[key] = mismatch_window(scenario, config, seed, noise_scale)
        return cache[key]

    return get


@pytest.fixture(scope="module")
def update(window: Callable[..., tuple[Window, ModelMatrix]]) -> Callable[..., Any]:
    """``update(updater, scenario, seed, noise_scale, flagged)``: cached result and time."""
    cache: dict[tuple[Any, ...], tuple[UpdateResult, float]] = {}
    updaters = {name: factory({}) for name, factory in FACTORIES.items()}

    def get(
        updater: str, name: str, seed: int = 101, noise_scale: float = 1.0, flagged: Any = None
    ) -> tuple[UpdateResult, float]:
        flagged = tuple(flagged or CASES[name])
        key = (updater, name, seed, noise_scale, flagged)
        if key not in cache:
            w, _ = window(name, seed, noise_scale)
            t0 = time.perf_counter()
            result = updaters[updater].update(w, list(flagged))
            cache[key] = (result, time.perf_counter() - t0)
        return cache[key]

    return get


def free_parameters(result: UpdateResult) -> list[tuple[str, str, float, float]]:
    """(element, parameter, estimate, se) of every estimated parameter."""
    out = []
    for name, est in result.elements.items():
        for p in ("k", "a", "th"):
            se = est.se[p]
            if se is not None:
                out.append((name, p, float(getattr(est, p)), float(se)))
    return out
