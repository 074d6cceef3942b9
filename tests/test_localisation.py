"""Localisation by the default detector : bundled scenarios, seeds 101-105.

Windows are simulated exactly as ``mpm study`` does (same seeding, same closed loop)
and cached per module; the detector sees only the window and the model.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy import stats

from monitor.analysis import Analysis, DetectionOutcome, build_analysis
from monitor.config import Config
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from sim.model import ELEMENT_NAMES, paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import Scenario, load_scenario, parse_scenario
from tests.run_seeds import run_seed

SEEDS = (101, 102, 103, 104, 105)
PAPER_SCENARIOS = ("nominal", "tau-g21-g23", "gain-g21", "g11-multi")


@pytest.fixture(scope="module")
def analysis(config: Config) -> Analysis:
    return build_analysis(config.analysis)


@pytest.fixture(scope="module")
def detect(config: Config, analysis: Analysis) -> Callable[..., DetectionOutcome]:
    """``detect(scenario, seed, run)`` on the study's window of that run (cached)."""
    cache: dict[tuple[str, int, str], DetectionOutcome] = {}
    model = paper_model()

    def get(name: str, seed: int, run: str) -> DetectionOutcome:
        key = (name, seed, run)
        if key not in cache:
            scenario = load_scenario(name)
            plant = model if run == "nominal" else scenario.plant_model(model)
            stream = run_streams(seed)[0 if run == "nominal" else 1]
            traj = simulate_run(scenario, plant, model, config, stream)
            cache[key] = analysis.detect(Window.from_trajectory(traj, model, OP))
        return cache[key]

    return get


def test_the_default_detector_is_the_sensitivity_detector(config: Config) -> None:
    assert config.analysis.detector == "sensitivity"


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", ["nominal", "nominal-disturbed"])
@pytest.mark.parametrize("run", ["nominal", "mismatch"])
def test_nominal_plants_flag_nothing(detect, name: str, seed: int, run: str) -> None:
    outcome = detect(name, seed, run)
    assert outcome.error is None
    assert outcome.excitation_ok
    assert outcome.flagged == []


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", ["tau-g21-g23", "gain-g21", "g11-multi"])
def test_mismatch_is_located_exactly(detect, name: str, seed: int) -> None:
    outcome = detect(name, seed, "mismatch")
    assert outcome.flagged == load_scenario(name).mismatched_elements
    assert outcome.result is not None
    for element in outcome.flagged:
        verdict = outcome.result.elements[element]
        assert verdict.score is not None and verdict.bound is not None
        assert verdict.score > verdict.threshold and verdict.score > verdict.bound


@pytest.mark.parametrize("seed", SEEDS)
def test_no_excitation_fails_the_check_and_flags_nothing(detect, seed: int) -> None:
    outcome = detect("no-excitation", seed, "mismatch")
    assert outcome.result is not None
    assert not outcome.result.excitation.ok
    assert outcome.flagged == []
    verdicts = {v.verdict for v in outcome.result.elements.values()}
    assert verdicts == {"insufficient_excitation"}
    for mv in outcome.result.excitation.per_mv.values():
        assert not mv.ok and "no set-point change" in mv.reason


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_excitation_is_ok_on_the_paper_scenarios(detect, name: str) -> None:
    outcome = detect(name, 101, "mismatch")
    assert outcome.result is not None and outcome.result.excitation.ok


def test_estimates_point_at_the_true_shift(detect) -> None:
    """The detector's estimate (the updaters' starting point) is near the truth."""
    truth = load_scenario("gain-g21").plant_model(paper_model())["g21"].k
    outcome = detect("gain-g21", 101, "mismatch")
    assert outcome.result is not None
    assert outcome.result.estimates["g21"]["k"] == pytest.approx(truth, rel=0.05)


def _random_scenario(rng: np.random.Generator, index: int) -> Scenario:
    """A mismatch the code has not seen: random element, parameter and factor.

    Parameters and factors a plant could plausibly drift by: gain, pole (row 1) or time
    constant (rows 2 and 3, where it acts as a gain) by 30-60% up or down. Delay-only
    changes of a few samples on elements with hour-long time constants are below the
    detector's materiality (a 10% change of the element's output) and are left out.
    """
    element = str(rng.choice(ELEMENT_NAMES))
    parameter = str(
        rng.choice(["gain", "pole"] if element[1] == "1" else ["gain", "time_constant"])
    )
    factor = float(rng.uniform(1.3, 1.6))
    if rng.random() < 0.5:
        factor = 1.0 / factor
    data = {
        "name": f"random-{index}",
        "duration_h": 5.0,
        "seed": int(rng.integers(1, 2**31)),
        "noise": {"PSE": 0.0005, "LOAD": 0.0005, "SLEV": 0.05},
        "setpoint": [{"at_h": 1.0, "LOAD": 0.50}],
        "mismatch": [{"element": element, parameter: factor}],
    }
    return parse_scenario(data, f"<random {index}>")


UNSEEN_DRAWS = 24
UNSEEN_EXACT_RATE = 266 / 300
"""Exact rate of the default detector on these draws, measured over 25 session seeds
of 12 draws (none of the 300 named a wrong element). Every miss was "inconclusive":
a SLEV-row g32 that g31 or g33 fits as well after the one LOAD move (13); a g11
pole that a drift, a step disturbance or its siblings explain as well, or whose
error the window cannot show (16); g12 and g13 poles (5: four that the other fits
as well, one that the window cannot show)."""


def test_unseen_random_mismatches_are_located(config: Config, analysis: Analysis) -> None:
    """Random mismatches drawn from a seed that changes per run (printed): exact on
    at least the count a 1e-3 binomial tail at the measured rate allows (a fall of the
    rate to 65% fails about half the time), a wrong element at most once."""
    seed = run_seed()
    rng = np.random.default_rng(seed)
    model = paper_model()
    outcomes = []
    for index in range(UNSEEN_DRAWS):
        scenario = _random_scenario(rng, index)
        traj = simulate_run(
            scenario, scenario.plant_model(model), model, config, run_streams(scenario.seed)[1]
        )
        outcome = analysis.detect(Window.from_trajectory(traj, model, OP))
        outcomes.append((scenario.mismatched_elements, outcome.flagged, scenario.mismatches[0]))
    exact = sum(truth == flagged for truth, flagged, _ in outcomes)
    clean = sum(set(flagged) <= set(truth) for truth, flagged, _ in outcomes)
    assert exact >= int(stats.binom.ppf(1e-3, UNSEEN_DRAWS, UNSEEN_EXACT_RATE)), (seed, outcomes)
    assert clean >= UNSEEN_DRAWS - 1, (seed, outcomes)
