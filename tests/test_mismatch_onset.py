"""A mismatch that appears during a run: ``[[mismatch]] at_h = H``.

The plant runs on the model until H and on the mismatched plant after it, with the
state carried: checked against the element simulator (:func:`sim.lti.simulate_elements`)
started from the state the plant had at H, not against the plant's own code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from monitor.errors import ConfigError
from sim.lti import ElementState, StateSpace, history_length, simulate_elements
from sim.model import Element, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from sim.plant import LinearPlant
from sim.scenario import load_scenario

BASE = """name = "onset"
duration_h = 12.0
seed = 3
[noise]
LOAD = 0.001
[[mismatch]]
element = "g21"
gain = 1.5
at_h = 4.0
[[mismatch]]
element = "g21"
gain = 1.0
at_h = 8.0
[[mismatch]]
element = "g13"
delay_add_h = 0.05
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "onset.toml"
    path.write_text(text)
    return path


def test_the_plant_in_force_follows_the_entries(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, BASE))
    model = paper_model()
    T = model.sample_time_h
    assert sc.plant_model(model, 0.0)["g21"] == model["g21"]
    assert sc.plant_model(model, 0.0)["g13"].th == pytest.approx(model["g13"].th + 0.05)
    assert sc.plant_model(model, 5.0)["g21"].k == pytest.approx(1.5 * model["g21"].k)
    assert sc.plant_model(model)["g21"] == model["g21"]  # changed back by the end
    changes = sc.plant_changes(model)
    assert [n for n, _ in changes] == [round(4.0 / T), round(8.0 / T)]
    assert changes[0][1]["g21"].k == pytest.approx(1.5 * model["g21"].k)


def test_the_plant_switches_at_h_with_its_state_carried() -> None:
    model = paper_model()
    g21 = model["g21"]
    after = model.with_elements({"g21": Element(k=2 * g21.k, a=g21.a, th=0.1)})
    op = PAPER_OPERATING_POINT
    n0, N = 300, 700
    rng = np.random.default_rng(5)
    du = np.cumsum(rng.normal(size=(N, 3)), axis=0) * (op.u_max - op.u_min) * 1e-3
    zeros = np.zeros((N, 3))
    plant = LinearPlant(model, op, zeros, zeros, [(n0, after)])
    y = np.empty((N, 3))
    for n in range(N):
        y[n] = plant.true_output()
        plant.apply(op.u0 + du[n])
    before = simulate_elements(model, du[:n0]).sum(axis=2)
    np.testing.assert_allclose(y[:n0], op.y0 + before, rtol=0, atol=1e-12)
    # the state at n0 from the model's own run: element outputs and past MVs
    ss = StateSpace(model, history_length(after))  # the past MVs the new delay needs
    x = np.zeros(ss.n_states)
    for n in range(n0):
        x = ss.A @ x + ss.B @ du[n]
    state: ElementState = ss.element_state(x)
    later = simulate_elements(after, du[n0:], state).sum(axis=2)
    np.testing.assert_allclose(y[n0:], op.y0 + later, rtol=0, atol=1e-9)
    assert (
        np.abs(later - simulate_elements(model, du, None).sum(axis=2)[n0:]).max() > 1e-5
    )  # and it differs


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (("at_h = 4.0", "at_h = -1.0"), "mismatch[0].at_h"),
        (("at_h = 4.0", "at_h = 12.0"), "mismatch[0].at_h"),
        (("at_h = 4.0", 'at_h = "4"'), "mismatch[0].at_h"),
        (("at_h = 8.0", "at_h = 4.0"), "mismatch[1].element"),
    ],
)
def test_a_bad_onset_is_one_line_naming_file_and_key(
    tmp_path: Path, edit: tuple[str, str], key: str
) -> None:
    path = _write(tmp_path, BASE.replace(*edit, 1))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg and key in msg and "\n" not in msg, msg
