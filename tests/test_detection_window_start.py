"""A window that starts mid-transient is judged as the window from rest that covers it.

The daemon analyses windows that start anywhere, often 5-20 minutes after a set-point
move while the elements' outputs are still moving. The detector's columns then start
from the window's state (each element's output at the first sample and the inputs
before it), not from rest. For each bundled mismatch scenario, with a second
set-point move so that a slice holds a move of its own, slices starting 30-120
samples after the first move are compared with the whole window from rest:

* no element outside the scenario's truth is flagged, and no element is "mismatch"
  in one and "ok" in the other (a slice may stay inconclusive where the longer
  window decides: it has less data);
* each truth element's estimated relative shifts agree: ``|p_slice - p_full| <= z
  se_slice``. The slice's data are a subset of the covering window's, so the
  difference of the two estimates has a variance below ``se_slice**2`` and the
  two-sided test at ``z`` (Bonferroni over every comparison) fails falsely with
  probability below 1e-3. Columns simulated from rest put g11's pole estimate of
  g11-multi 5-6 standard errors off on these slices, beyond ``z``.
"""

from __future__ import annotations

import tomllib
from importlib import resources

import numpy as np
import pytest
from scipy import stats

from monitor.config import Config
from monitor.plugin_manager import get_plugin_manager
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from sim.model import paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import Scenario, parse_scenario

SCENARIOS = ("gain-g21", "g11-multi", "tau-g21-g23")
SEEDS = (101, 102)
STARTS_AFTER_MOVE = (30, 60, 90, 120)  # samples
MOVE_H = 1.0  # every bundled mismatch scenario moves LOAD's set-point at 1 h
PARAMETERS = ("k", "a", "th")
# Every (scenario, seed, start, truth element, parameter) is one comparison.
N_COMPARISONS = len(SEEDS) * len(STARTS_AFTER_MOVE) * len(PARAMETERS) * 4  # <= 2 truth each
Z = float(stats.norm.isf(1e-3 / (2 * N_COMPARISONS)))


def _with_return_move(name: str) -> Scenario:
    text = (resources.files("sim") / "scenarios" / f"{name}.toml").read_text()
    data = tomllib.loads(text)
    data["setpoint"].append({"at_h": 2.5, "LOAD": 0.45})
    return parse_scenario(data, f"<{name} with a return move>")


@pytest.mark.parametrize("name", SCENARIOS)
def test_a_slice_mid_transient_agrees_with_the_window_from_rest(config: Config, name: str):
    scenario = _with_return_move(name)
    truth = set(scenario.mismatched_elements)
    model = paper_model()
    host = get_plugin_manager()
    check = host.build_excitation_check(config.analysis.excitation, {})
    detector = host.build_detector("sensitivity", {})
    compared = 0
    for seed in SEEDS:
        plant = scenario.plant_model(model)
        traj = simulate_run(scenario, plant, model, config, run_streams(seed)[1])
        full = Window.from_trajectory(traj, model, OP)
        whole = detector.detect(full, check.check(full))
        move = int(np.searchsorted(full.t_h, MOVE_H))
        for after in STARTS_AFTER_MOVE:
            part = full.slice(move + after)
            assert np.max(np.abs(part.initial_state.outputs)) > 0  # mid-transient indeed
            sliced = detector.detect(part, check.check(part))
            where = (name, seed, after)
            assert {n for n, v in sliced.elements.items() if v.verdict == "mismatch"} <= truth
            for element, verdict in sliced.elements.items():
                pair = {verdict.verdict, whole.elements[element].verdict}
                assert pair != {"mismatch", "ok"}, (*where, element, pair)
            for element in truth:
                mine = sliced.elements[element].details.get("shifts", {})
                ref = whole.elements[element].details.get("shifts", {})
                for p in set(mine) & set(ref) & set(PARAMETERS):
                    value, se, reference = mine[p]["relative"], mine[p]["se"], ref[p]["relative"]
                    assert abs(value - reference) <= Z * se, (*where, element, p, value, reference)
                    compared += 1
    assert compared > 0
