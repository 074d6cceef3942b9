"""The default detector on cases nobody tuned it for: drifts, and windows that end early.

* Perfect model (plant = model) with a ramp disturbance, alone and with a LOAD step,
  and with a ramp that starts mid-run: over seeds 101-105 nothing may be flagged and
  nothing proposed; on 20 more windows
  whose ramp rates and seeds are drawn from a seed that changes per run (printed, so a
  failure reproduces: ``MPM_TEST_SEED=<seed> pytest ...``), alarms stay within what
  the tests' 1% level allows.
* Windows that end 0.02-0.5 h after the set-point move of each bundled mismatch
  scenario, seeds 101-105: no element outside the truth is flagged, and an element the
  window cannot judge yet is "inconclusive", never "ok".
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from monitor.analysis import Analysis, build_analysis
from monitor.config import Config
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from sim.model import paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import Scenario, load_scenario, parse_scenario
from tests.run_seeds import run_seed

SEEDS = (101, 102, 103, 104, 105)
ENDS_AFTER_MOVE_H = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5)
SET_POINT_MOVE_H = 1.0  # every bundled mismatch scenario moves LOAD's set-point at 1 h


@pytest.fixture(scope="module")
def analysis(config: Config) -> Analysis:
    return build_analysis(config.analysis)


def _drift_scenario(kind: str, rate: float, seed: int, onset_h: float = 0.0) -> Scenario:
    cv = {"pse": "PSE", "slev": "SLEV", "load": "LOAD"}[kind.split("+")[0]]
    disturbances: list[dict[str, object]] = [
        {"cv": cv, "kind": "ramp", "at_h": onset_h, "size": rate}
    ]
    if kind.endswith("+load"):
        disturbances.append({"cv": "LOAD", "kind": "step", "at_h": 2.0, "size": 0.005})
    data = {
        "name": f"drift-{kind}",
        "duration_h": 5.0,
        "seed": seed,
        "noise": {"PSE": 0.0005, "LOAD": 0.0005, "SLEV": 0.05},
        "setpoint": [{"at_h": 1.0, "LOAD": 0.50}],
        "disturbance": disturbances,
    }
    return parse_scenario(data, f"<drift {kind}>")


DRIFTS = ("pse", "slev", "pse+load", "slev+load")
SLEV_RATES = (0.1, -0.2, 0.3, -0.4, 0.5)  # m3/h, one per seed of SEEDS
RANDOM_DRIFT_CASES = 20
# Each row test runs at 99% after Bonferroni, so a perfect model raises an alarm on at
# most about 1% of windows. Of 20 random windows, 3 or more happen with probability
# 1e-3 at that rate; a detector without its drift model flagged 5 of 5 PSE ramps.
RANDOM_DRIFT_ALARMS_ALLOWED = 2


def _drift_rate(kind: str, slev_rate: float, sign: float) -> float:
    """PSE ramp 0.005/h or the given SLEV ramp (m3/h), with ``sign``."""
    return sign * (0.005 if kind.startswith("pse") else abs(slev_rate))


def _drift_detection(
    config: Config, analysis: Analysis, kind: str, rate: float, seed: int, onset_h: float = 0.0
) -> list[str]:
    """Flagged elements of a perfect model under the drift; asserts no proposal."""
    model = paper_model()
    scenario = _drift_scenario(kind, rate, seed, onset_h)
    traj = simulate_run(scenario, model, model, config, run_streams(seed)[1])
    window = Window.from_trajectory(traj, model, OP)
    detection = analysis.detect(window)
    assert detection.error is None and detection.excitation_ok
    if not detection.flagged:
        assert analysis.update(window, detection) is None
    return detection.flagged


@pytest.mark.parametrize("kind", DRIFTS)
def test_a_perfect_model_under_drift_flags_and_proposes_nothing(
    config: Config, analysis: Analysis, kind: str
) -> None:
    for seed, slev_rate in zip(SEEDS, SLEV_RATES, strict=True):
        rate = _drift_rate(kind, slev_rate, 1.0 if seed % 2 else -1.0)
        flagged = _drift_detection(config, analysis, kind, rate, seed)
        assert flagged == [], (kind, rate, seed, flagged)


LATE_RATES = {"pse": 0.005, "load": 0.003, "slev": 0.3}  # CV units per hour


@pytest.mark.parametrize("kind", sorted(LATE_RATES))
def test_a_perfect_model_under_a_late_ramp_flags_and_proposes_nothing(
    config: Config, analysis: Analysis, kind: str
) -> None:
    """Ramps that start 0.5-2.5 h after the set-point move (a drift setting in mid-run).

    Without the late-ramp drift candidate a PSE ramp from 1.5 h flagged g12.
    """
    for seed in SEEDS:
        onset_h = 1.5 + 0.5 * (seed - SEEDS[0])
        rate = LATE_RATES[kind] * (1.0 if seed % 2 else -1.0)
        flagged = _drift_detection(config, analysis, kind, rate, seed, onset_h)
        assert flagged == [], (kind, rate, onset_h, seed, flagged)


def test_random_drifts_raise_no_more_alarms_than_the_tests_level(
    config: Config, analysis: Analysis
) -> None:
    rng = np.random.default_rng(run_seed())
    alarms = []
    for i in range(RANDOM_DRIFT_CASES):
        kind = DRIFTS[i % len(DRIFTS)]
        seed = int(rng.integers(1, 2**31))
        rate = _drift_rate(kind, float(rng.uniform(0.1, 0.5)), float(rng.choice([-1.0, 1.0])))
        flagged = _drift_detection(config, analysis, kind, rate, seed)
        if flagged:
            alarms.append((kind, rate, seed, flagged))
    assert len(alarms) <= RANDOM_DRIFT_ALARMS_ALLOWED, alarms


@pytest.mark.parametrize("name", ["gain-g21", "tau-g21-g23", "g11-multi"])
def test_early_windows_never_name_a_wrong_element(
    config: Config, analysis: Analysis, name: str
) -> None:
    scenario = load_scenario(name)
    short = replace(scenario, duration_h=SET_POINT_MOVE_H + max(ENDS_AFTER_MOVE_H) + 0.01)
    truth = set(scenario.mismatched_elements)
    model = paper_model()
    judged = 0
    for seed in SEEDS:
        traj = simulate_run(short, short.plant_model(model), model, config, run_streams(seed)[1])
        full = Window.from_trajectory(traj, model, OP)
        for after in ENDS_AFTER_MOVE_H:
            stop = int(np.searchsorted(full.t_h, SET_POINT_MOVE_H + after)) + 1
            detection = analysis.detect(full.slice(0, stop))
            assert detection.result is not None
            assert set(detection.flagged) <= truth, (name, seed, after, detection.flagged)
            for element in truth:
                verdict = detection.result.elements[element]
                # A truly mismatched element is never "ok": found, or not judged yet.
                assert verdict.verdict != "ok", (name, seed, after, element)
                judged += verdict.verdict == "mismatch"
            for element, verdict in detection.result.elements.items():
                if verdict.verdict == "ok":  # "ok" only with power
                    assert verdict.bound is not None and verdict.threshold is not None
                    assert verdict.bound < verdict.threshold, (name, seed, after, element)
    if name == "gain-g21":  # a +50% gain error shows within half an hour
        assert judged > 0


@pytest.mark.parametrize("name", ["gain-g21", "tau-g21-g23"])
def test_a_window_of_a_few_samples_calls_no_mismatched_element_ok(
    config: Config, analysis: Analysis, name: str
) -> None:
    """A window of 4-12 samples across the move: the row fits nearly interpolate it, so
    their residual says nothing of the noise and no element may be "ok" on that."""
    scenario = load_scenario(name)
    short = replace(scenario, duration_h=SET_POINT_MOVE_H + 0.1)
    truth = set(scenario.mismatched_elements)
    model = paper_model()
    traj = simulate_run(short, short.plant_model(model), model, config, run_streams(SEEDS[0])[1])
    full = Window.from_trajectory(traj, model, OP)
    move = int(np.searchsorted(full.t_h, SET_POINT_MOVE_H))
    for before in (1, 2, 4):
        for after in range(3, 9):
            detection = analysis.detect(full.slice(move - before, move + after))
            if detection.result is None:
                continue
            assert set(detection.flagged) <= truth, (before, after, detection.flagged)
            for element in truth:
                verdict = detection.result.elements[element].verdict
                assert verdict != "ok", (before, after, element)
