"""Closed-loop materiality of the linear plant's elements: the circuit truth's measure.

No change is not material; a doubled g22 gain more than doubles the LOAD step test's
tracking cost; g32's gain barely enters that test; and the scores are those of
:func:`sim.circuit_truth.circuit_truth` on the same plant, element by element.
"""

from __future__ import annotations

import pytest

from sim.circuit_truth import DEGRADATION_THRESHOLD, circuit_truth
from sim.closed_loop_truth import degradation, is_material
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
    ours = degradation(plant, model, ["g32", "g33"])
    theirs = circuit_truth(plant, model, ControllerSettings()).degradation
    assert ours == pytest.approx({k: theirs[k] for k in ours}, rel=1e-9)
    assert not is_material(ours["g32"]) and is_material(ours["g33"])
