"""The default detector against look-alikes: what else could have made the residual.

* A delay added to an element the model has without one (the integrating LOAD and
  SLEV rows): its output change is about ``-k * dth * u``, proportional to the MV,
  which a gain change of a sibling element can mimic. The sibling must not be named;
  before the delay rivals (``delay_rivals``) 6 of 40 such windows named one.
* A gain error beside a ramp that starts mid-run: a slower pole of a sibling element
  mimics the ramp, so the sibling must not be named; before the drift rivals
  (``drift_rivals``) 9 of 60 such windows named one.
* The late-onset drift of the noise model: its onset is the maximum-likelihood one
  under each noise model tried, the likelihood the model choice compares.

Cases are drawn from a seed that changes per run (printed; ``MPM_TEST_SEED``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from monitor.analysis import Analysis, build_analysis
from monitor.config import Config
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from plugins.row_noise import ONSET_GRID, compose, fit_ar, fit_drift, onset_drift_columns
from sim.model import paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import parse_scenario
from tests.run_seeds import run_seed

INTEGRATING = ("g21", "g22", "g23", "g31", "g32", "g33")
DELAY_CASES = 30
SIBLINGS_ALLOWED = 2
"""Of 30 windows. With the rivals 0 of 160 delay and 2 of 210 ramp windows named a
sibling (about 1%: 3 or more of 30 with probability 0.006); without them 15% did
(3 or more of 30 with probability 0.85)."""


@pytest.fixture(scope="module")
def analysis(config: Config) -> Analysis:
    return build_analysis(config.analysis)


RAMP_CASES = 30
RAMP_RATES = {"PSE": 0.004, "LOAD": 0.003}  # CV units per hour, the largest drawn


def _window(config: Config, data: dict[str, Any]) -> Window:
    scenario = parse_scenario(data, f"<{data['name']}>")
    model = paper_model()
    plant = scenario.plant_model(model)
    traj = simulate_run(scenario, plant, model, config, run_streams(scenario.seed)[1])
    return Window.from_trajectory(traj, model, OP)


def _base(name: str, rng: np.random.Generator) -> dict[str, Any]:
    scale = float(rng.uniform(1.0, 3.0))
    return {
        "name": name,
        "duration_h": 5.0,
        "seed": int(rng.integers(1, 2**31)),
        "noise": {"PSE": 0.0005 * scale, "LOAD": 0.0005 * scale, "SLEV": 0.05 * scale},
        "setpoint": [
            {"at_h": float(rng.uniform(1.0, 2.5)), "LOAD": float(rng.choice([0.42, 0.48]))}
        ],
    }


def _delay_case(rng: np.random.Generator) -> tuple[str, dict[str, Any]]:
    element = str(rng.choice(INTEGRATING))
    data = _base("integrator-delay", rng)
    data["mismatch"] = [{"element": element, "delay_add_h": float(rng.uniform(0.01, 0.03))}]
    return element, data


def _ramp_case(rng: np.random.Generator) -> tuple[str, dict[str, Any]]:
    """A gain error of 25-100% in the PSE or LOAD row, a ramp on that CV from 0.5-3 h,
    and a PSE set-point move besides the LOAD one."""
    element = str(rng.choice(["g11", "g12", "g13", "g21", "g22", "g23"]))
    cv = "PSE" if element[1] == "1" else "LOAD"
    data = _base("gain-beside-a-ramp", rng)
    gain = float(np.exp(rng.choice([-1.0, 1.0]) * rng.uniform(np.log(1.25), np.log(2.0))))
    rate = float(rng.choice([-1.0, 1.0]) * RAMP_RATES[cv] * rng.uniform(0.3, 1.0))
    data["mismatch"] = [{"element": element, "gain": gain}]
    data["disturbance"] = [
        {"cv": cv, "kind": "ramp", "at_h": float(rng.uniform(0.5, 3.0)), "size": rate}
    ]
    move = {"at_h": float(rng.uniform(0.5, 3.0)), "PSE": float(rng.choice([0.77, 0.83]))}
    data["setpoint"] = sorted([*data["setpoint"], move], key=lambda m: float(m["at_h"]))
    return element, data


@pytest.mark.parametrize(
    ("draw", "count"), [(_delay_case, DELAY_CASES), (_ramp_case, RAMP_CASES)], ids=["delay", "ramp"]
)
def test_a_look_alike_of_a_sibling_names_no_sibling(
    config: Config, analysis: Analysis, draw: Callable[..., Any], count: int
) -> None:
    """Windows with one mismatched element and a look-alike: at most
    :data:`SIBLINGS_ALLOWED` of them name any other element."""
    rng = np.random.default_rng(run_seed())
    wrong = []
    for _ in range(count):
        element, data = draw(rng)
        detection = analysis.detect(_window(config, data))
        assert detection.error is None
        others = sorted(set(detection.flagged) - {element})
        if others:
            wrong.append((data, others))
    assert len(wrong) <= SIBLINGS_ALLOWED, wrong


def test_the_late_onset_is_the_maximum_likelihood_one_under_each_noise_model() -> None:
    """Brute force over the onset grid: the chosen onset minimises the whitened residual
    sum of squares of ``e`` on a level and the ramp, for the raw data and for fitted
    random-walk and AR noise models (a raw-data onset differs under coloured noise)."""
    rng = np.random.default_rng(run_seed())
    n = 1800
    t = np.arange(n) / (n - 1)
    differs = 0
    for _ in range(6):
        onset = rng.uniform(0.3, 0.7)
        walk = np.cumsum(rng.normal(size=n)) * rng.uniform(0.2, 2.0) / np.sqrt(n)
        e = np.maximum(t - onset, 0.0) + walk + 0.02 * rng.normal(size=n)
        level = np.ones((n, 1))
        _, drift = fit_drift(e, level)
        _, ar = fit_ar(drift(e), drift(level), 2)
        raw = onset_drift_columns(e)[1]
        for whiten in (None, drift, compose(ar, drift)):
            f = whiten or (lambda x: x)
            rss = []
            for o in ONSET_GRID:
                X = f(np.column_stack([np.ones(n), np.maximum(t - o, 0.0)]))
                coef, *_ = np.linalg.lstsq(X, f(e), rcond=None)
                rss.append(float(np.sum((f(e) - X @ coef) ** 2)))
            chosen = onset_drift_columns(e, whiten)[1]
            assert chosen == pytest.approx(ONSET_GRID[int(np.argmin(rss))]), (whiten, chosen)
            differs += whiten is not None and chosen != raw
    assert differs > 0  # the test can tell a whitened onset from the raw one
