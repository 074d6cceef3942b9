"""Closed-loop materiality of the linear plant's elements: the circuit truth's measure
over a step test per CV.

No change is not material; a doubled g22 gain more than doubles the LOAD step test's
tracking cost; g32's gain barely enters any test; a doubled g11 gain matters in the PSE
test only; and the LOAD test's scores are those of :func:`sim.circuit_truth.circuit_truth`
on the same plant, element by element.
"""

from __future__ import annotations

import pytest

from sim.circuit_truth import DEGRADATION_THRESHOLD, circuit_truth
from sim.closed_loop_truth import degradation, is_material, step_rises
from sim.model import Element, paper_model
from sim.mpc import ControllerSettings


def _gain(name: str, factor: float):  # type: ignore[no-untyped-def]
    model = paper_model()
    el = model[name]
    return model.with_element(name, Element(el.k * factor, el.a, el.th))


def test_no_change_scores_zero_and_a_doubled_load_gain_is_material() -> None:
    model = paper_model()
    assert degradation(model, model, ["g21"]) == {"g21": pytest.approx(0.0, abs=1e-12)}
    rise = degradation(_gain("g22", 2.0), model, ["g22"])["g22"]
    assert rise > 1.0 and is_material(rise)
    assert not is_material(DEGRADATION_THRESHOLD)


def test_scores_match_the_circuit_truth_element_by_element() -> None:
    model = paper_model()
    plant = _gain("g32", 2.0).with_element("g33", _gain("g33", 0.7)["g33"])
    rises = step_rises(plant, model, ["g32", "g33"])
    theirs = circuit_truth(plant, model, ControllerSettings()).degradation
    assert {k: r["LOAD"] for k, r in rises.items()} == pytest.approx(
        {k: theirs[k] for k in rises}, rel=1e-9
    )
    worst = degradation(plant, model, ["g32", "g33"])
    assert worst == {k: max(r.values()) for k, r in rises.items()}
    assert not is_material(worst["g32"]) and is_material(worst["g33"])


def test_a_pse_row_error_is_material_in_the_pse_test_only() -> None:
    rises = step_rises(_gain("g11", 2.0), paper_model(), ["g11"])["g11"]
    assert is_material(rises["PSE"]) and not is_material(rises["LOAD"]), rises
