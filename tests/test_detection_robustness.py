"""The default detector on cases nobody tuned it for: drifts, and windows that end early.

* Perfect model (plant = model) with a ramp disturbance, alone and with a LOAD step:
  nothing may be flagged and nothing proposed. Ramp rates and seeds are drawn from a
  seed that changes per run and is printed, so a failure reproduces
  (``MPM_TEST_SEED=<seed> pytest ...``).
* Windows that end 0.02-0.5 h after the set-point move of each bundled mismatch
  scenario, seeds 101-105: no element outside the truth is flagged, and an element the
  window cannot judge yet is "inconclusive", never "ok".
"""

from __future__ import annotations

import os
import time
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

SEEDS = (101, 102, 103, 104, 105)
ENDS_AFTER_MOVE_H = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5)
SET_POINT_MOVE_H = 1.0  # every bundled mismatch scenario moves LOAD's set-point at 1 h


def run_seed() -> int:
    """A seed that changes per run (or ``MPM_TEST_SEED``), printed for reproduction."""
    seed = int(os.environ.get("MPM_TEST_SEED", time.time_ns() % 2**31))
    print(f"MPM_TEST_SEED={seed}")
    return seed


@pytest.fixture(scope="module")
def analysis(config: Config) -> Analysis:
    return build_analysis(config.analysis)


def _drift_scenario(kind: str, rate: float, seed: int) -> Scenario:
    cv = {"pse": "PSE", "slev": "SLEV"}[kind.split("+")[0]]
    disturbances: list[dict[str, object]] = [{"cv": cv, "kind": "ramp", "at_h": 0.0, "size": rate}]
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


@pytest.mark.parametrize("kind", ["pse", "slev", "pse+load", "slev+load"])
def test_a_perfect_model_under_drift_flags_and_proposes_nothing(
    config: Config, analysis: Analysis, kind: str
) -> None:
    rng = np.random.default_rng(run_seed())
    model = paper_model()
    for _ in range(5):
        seed = int(rng.integers(1, 2**31))
        # PSE ramp 0.005/h (either sign); SLEV ramp 0.1-0.5 m3/h (either sign)
        rate = 0.005 if kind.startswith("pse") else float(rng.uniform(0.1, 0.5))
        rate *= float(rng.choice([-1.0, 1.0]))
        scenario = _drift_scenario(kind, rate, seed)
        traj = simulate_run(scenario, model, model, config, run_streams(seed)[1])
        window = Window.from_trajectory(traj, model, OP)
        detection = analysis.detect(window)
        assert detection.error is None and detection.excitation_ok
        assert detection.flagged == [], (kind, rate, seed, detection.flagged)
        assert analysis.update(window, detection) is None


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
