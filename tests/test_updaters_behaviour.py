"""How the updaters behave: elements left alone, validation on held-out data, rows fitted
independently, short windows, closed-loop identification's needs, the report's form."""

from __future__ import annotations

import dataclasses
import json
import math

import jsonschema
import numpy as np
import pytest

from monitor.report import report_schema
from plugins import closed_loop_id, sqp
from sim.model import paper_model
from tests.updater_fixtures import (
    CASES,
    FACTORIES,
    SEEDS,
    UPDATERS,
)

# --- behaviour ---------------------------------------------------------------------------


@pytest.mark.parametrize("updater", UPDATERS)
def test_an_element_that_is_not_mismatched_stays_at_the_model(update, updater):
    model_k = paper_model()["g21"].k
    clean, _ = update(updater, "nominal", 101, 0.0, ["g21"])
    assert clean.elements["g21"].k == pytest.approx(model_k, rel=1e-9)
    assert clean.validation["improvement"]["LOAD"] == 0.0  # nothing to improve on
    inside = 0
    for seed in SEEDS:
        result, _ = update(updater, "nominal", seed, 1.0, ["g21"])
        est = result.elements["g21"]
        inside += abs(est.k - model_k) <= 3 * est.se["k"]
        assert abs(est.k / model_k - 1) < 0.02
        assert abs(result.validation["improvement"]["LOAD"]) < 0.01  # noise only
    assert inside >= 4


@pytest.mark.parametrize("updater", UPDATERS)
def test_validation_on_held_out_data(update, window, updater):
    w, plant = window("gain-g21", 101, 1.0)
    result, _ = update(updater, "gain-g21", 101, 1.0)
    val = result.validation
    n_est = val["estimation_samples"]
    assert val["holdout_fraction"] == 0.3
    assert n_est + val["holdout_samples"] == w.n_samples
    tail = w.residuals[n_est:, 1]
    assert val["rms_before"]["LOAD"] == pytest.approx(float(np.sqrt(np.mean(tail**2))))
    # The floor: the residual of the true plant on the held-out tail (the noise).
    noise = dataclasses.replace(w, model=plant).residuals[n_est:, 1]
    floor = float(np.sqrt(np.mean(noise**2)))
    assert val["rms_before"]["LOAD"] > 2 * floor  # the mismatch shows on the tail
    assert val["rms_after"]["LOAD"] < 1.05 * floor  # the refit takes it out
    assert val["improvement_min"] == pytest.approx(
        1 - val["rms_after"]["LOAD"] / val["rms_before"]["LOAD"]
    )
    # the validation refit saw only the estimation part, yet lands near the full fit
    k_val, k_full = val["estimates"]["g21"]["k"], result.elements["g21"].k
    assert abs(k_val - k_full) < 5 * result.elements["g21"].se["k"]
    assert result.objective_before == pytest.approx(float(np.sum(w.residuals[:, 1] ** 2)))
    assert result.objective_after < result.objective_before


@pytest.mark.parametrize("updater", UPDATERS)
def test_rows_are_fitted_independently_and_hints_are_used(update, window, updater):
    w, _ = window("g11-multi", 102, 1.0)
    both = FACTORIES[updater]({}).update(w, ["g21", "g11"])
    alone = update(updater, "g11-multi", 102, 1.0)[0]
    assert set(both.elements) == {"g11", "g21"}
    for p in ("k", "a", "th"):
        assert getattr(both.elements["g11"], p) == pytest.approx(
            getattr(alone.elements["g11"], p), rel=1e-9
        )
    good = {"g11": {"k": -2.8e-4, "a": 0.5, "th": 0.012}}
    hinted = FACTORIES[updater]({}).update(w, ["g11"], hints=good)
    assert hinted.details["rows"]["PSE"]["hints_used"]["g11"] == ["k", "a", "th"]
    assert hinted.elements["g11"].k == pytest.approx(alone.elements["g11"].k, rel=1e-3)
    wrong_sign = FACTORIES[updater]({}).update(w, ["g11"], hints={"g11": {"k": 2.8e-4}})
    assert wrong_sign.details["rows"]["PSE"]["hints_used"]["g11"] == []


@pytest.mark.parametrize("samples", [15, 40])
def test_a_very_short_window_gets_an_estimate_without_a_validation(window, samples):
    """Fewer samples than the noise model's lags (the AR order is capped to a quarter
    of what is left after the prefilter's start-up), and too few for a hold-out."""
    w, _ = window("gain-g21", 101, 1.0)
    result = sqp.SqpUpdater().update(w.slice(0, samples), ["g21"])
    est = result.elements["g21"]
    assert math.isfinite(est.k) and est.k * paper_model()["g21"].k > 0
    assert result.validation["improvement"] == {}


def test_closed_loop_id_needs_a_set_point_change(window):
    w, _ = window("no-excitation", 101, 1.0)
    result = closed_loop_id.ClosedLoopIdUpdater().update(w, ["g21"])
    assert result.elements == {}
    assert result.details["status"] == "insufficient_excitation"


@pytest.mark.parametrize("updater", UPDATERS)
def test_result_is_report_ready_json(update, updater):
    result, _ = update(updater, "g11-multi", 103, 1.0)
    data = json.loads(json.dumps(result.as_dict(), allow_nan=False))
    schema = report_schema()
    jsonschema.validate(data, {"$ref": "#/$defs/update", "$defs": schema["$defs"]})
    assert data["elements"]["g11"]["before"] == paper_model()["g11"].as_dict()


def test_updates_are_fast(update):
    """The README sets 2 s per update (a benchmark target, measured in the report);
    this only guards against an order-of-magnitude slip such as a per-sample loop."""
    times = [update(u, sc, seed, 1.0)[1] for u in UPDATERS for sc in CASES for seed in SEEDS]
    assert max(times) < 10.0
