"""Excitation plans settle what routine moves leave open (offline, the controller's loop).

Two scenarios, each with a mismatch the closed-loop truth calls material
(:mod:`sim.closed_loop_truth`, which imports no detector): ``no-excitation-g21``
(set-points never move; g21 gain x2; the bundled ``no-excitation``'s +50% is not
material) and ``routine-slev-g22`` (only sump-level moves, MFS barely
moves; g22 gain +50%). Each time the default detector leaves the mismatched element
unsettled, the planner proposes a plan, and after its (signed) approval the controller
runs it and the detector names exactly the mismatched element; on the elements the plan
claims, the predicted and the reported power agree within a factor of 2; run again
without noise, the same plan keeps every CV inside its limits throughout and runs to
its end.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from monitor.config import load_config
from monitor.plans.offline import UNSETTLED, PlanOutcome, run_with_plan
from sim.closed_loop_truth import degradation, is_material
from sim.model import paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import load_scenario

pytestmark = pytest.mark.slow

SCENARIOS = {"no-excitation-g21": "g21", "routine-slev-g22": "g22"}


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def run(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, PlanOutcome, PlanOutcome, Path]:
    name = request.param
    config = load_config(None)
    scenario = load_scenario(name)
    rrd = tmp_path_factory.mktemp("plans") / f"{name}.rrd"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RERUN", "on")  # conftest turns Rerun off for everything else
        rec = rr.RecordingStream("mpm-test", recording_id=name)
        rec.set_sinks(rr.FileSink(str(rrd)))
        noisy = run_with_plan(scenario, config, recording=rec)
        rec.flush()
        rec.disconnect()
    assert noisy.plan is not None, f"{name}: no plan proposed"
    quiet = run_with_plan(scenario, config, noise_scale=0.0, plan=noisy.plan)
    return name, noisy, quiet, rrd


def test_the_mismatch_is_material_and_left_unsettled_by_routine_data(run) -> None:
    name, noisy, _, _ = run
    element = SCENARIOS[name]
    model = paper_model()
    plant = load_scenario(name).plant_model(model)
    assert is_material(degradation(plant, model, [element])[element])
    assert noisy.before is not None and noisy.before.result is not None
    assert noisy.before.flagged == []
    assert noisy.before.result.elements[element].verdict in UNSETTLED


def test_the_approved_plan_runs_and_localises_the_mismatch(run) -> None:
    name, noisy, _, _ = run
    assert noisy.plan is not None and SCENARIOS[name] in noisy.plan.elements
    assert noisy.outcome == "completed", noisy.events
    assert noisy.after is not None
    assert noisy.after.flagged == [SCENARIOS[name]]


def test_predicted_and_reported_power_agree_within_a_factor_of_two(run) -> None:
    """On every element the plan claims (predicted power at its target), the mismatched
    one included; an element the plan says it cannot bring to the target is not held to
    it (the prediction is made under the model in force, and the mismatched plant moves
    the loop differently: see docs/pages/plans.md)."""
    name, noisy, _, _ = run
    plan = noisy.plan
    assert plan is not None
    claimed = [e for e in plan.elements if plan.predicted_power[e] >= plan.target_power]
    assert SCENARIOS[name] in claimed
    for element in claimed:
        predicted = plan.predicted_power[element]
        reported = noisy.reported_power[element]
        assert reported > 0, element
        assert max(predicted / reported, reported / predicted) <= 2.0, (
            element,
            predicted,
            reported,
        )


def test_the_plan_moves_the_set_point_it_names_and_reaches_its_target(run) -> None:
    _, noisy, _, _ = run
    plan = noisy.plan
    assert plan is not None and noisy.plan_span is not None
    start, end = noisy.plan_span
    T = paper_model().sample_time_h
    assert start == round(plan.start_h / T) and end - start == round(plan.duration_h / T)
    # the elements the plan was sized on reach the target power, as predicted
    reached = [e for e in plan.elements if plan.predicted_power[e] >= plan.target_power]
    assert reached, plan.predicted_power
    assert any(noisy.reported_power[e] >= plan.target_power for e in reached)
    first = plan.steps[0]
    assert first.at_h == 0.0 and first.variable in plan.cv_names


def test_without_noise_the_plan_keeps_every_cv_inside_its_limits(run) -> None:
    _, _, quiet, _ = run
    assert quiet.outcome == "completed", quiet.events
    y = quiet.y
    assert np.all(y >= OP.y_min) and np.all(y <= OP.y_max)
    assert quiet.plan is not None
    margins = np.array([quiet.plan.margins[c] for c in quiet.plan.cv_names])
    assert np.all(y >= OP.y_min + 0.5 * margins) and np.all(y <= OP.y_max - 0.5 * margins)


def test_the_plan_is_in_rerun_with_its_predicted_and_actual_trajectories(run) -> None:
    _, noisy, _, rrd = run
    plan = noisy.plan
    assert plan is not None and noisy.plan_span is not None
    store = RrdReader(rrd).stream().collect()
    base = f"/mill/plan/{plan.plan_id}"
    for kind, expected in (
        ("predicted", np.asarray(plan.predicted_y)),
        ("actual", noisy.y[slice(*noisy.plan_span)]),
    ):
        entity = f"{base}/{kind}/LOAD"
        tbl = store.reader(index="plant_time", contents=entity).to_arrow_table()
        rows = [r[0] for r in tbl.column(f"{entity}:Scalars:scalars").to_pylist() if r]
        np.testing.assert_allclose(rows, expected[:, 1])
