"""Circuit scenarios: the ``[plant]`` keys, ``mpm identify`` and the study on the circuit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from monitor.cli.main import main
from monitor.errors import ConfigError
from sim.circuit import PAPER_POINT_DERIVED
from sim.circuit_plant import ParameterChange
from sim.model import paper_model
from sim.plant_spec import controller_model
from sim.scenario import load_scenario

BASE = """\
name = "t"
duration_h = 2.0
seed = 3

[noise]
PSE = 0.0005
LOAD = 0.0005
SLEV = 0.05

[[setpoint]]
at_h = 0.5
LOAD = 0.47
"""


def _scenario(tmp_path: Path, plant: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(BASE + "\n" + plant)
    return path


def test_circuit_keys_are_read(tmp_path: Path) -> None:
    plant = '[plant]\nkind = "circuit"\n\n[[plant.change]]\nat_h = 0.5\nparameter = "phi_f"\nfactor = 1.1\n\n[[plant.change]]\nat_h = 1.0\nparameter = "alpha_r"\nrate_per_h = 0.02\n'  # noqa: E501
    sc = load_scenario(_scenario(tmp_path, plant))
    assert sc.plant.is_circuit
    assert sc.plant.changes == (
        ParameterChange(0.5, "phi_f", 1.1, 0.0),
        ParameterChange(1.0, "alpha_r", 1.0, 0.02),
    )


@pytest.mark.parametrize(
    ("plant", "key"),
    [
        ('[plant]\nkind = "nonlinear"\n', "plant.kind"),
        ('[plant]\nkind = "circuit"\ncolour = 1\n', "plant"),
        ('[plant]\nkind = "circuit"\n[[plant.change]]\nparameter = "hardness"\nfactor = 1.1\n',
         "plant.change[0].parameter"),
        ('[plant]\nkind = "circuit"\n[[plant.change]]\nparameter = "phi_f"\n',
         "plant.change[0].factor"),
        ('[plant]\nkind = "circuit"\n[[plant.change]]\nparameter = "phi_f"\nfactor = 9.0\n',
         "plant.change[0].factor"),
        ('[plant]\nkind = "circuit"\n[[plant.change]]\nparameter = "phi_f"\nfactor = 1.1\n'
         "rate_per_h = 0.1\n", "plant.change[0].rate_per_h"),
        ('[plant]\nkind = "circuit"\n[[plant.change]]\nat_h = 2.0\nparameter = "phi_f"\n'
         "factor = 1.1\n", "plant.change[0].at_h"),
        ('[plant]\n[[plant.change]]\nparameter = "phi_f"\nfactor = 1.1\n', "plant.change"),
        ('[plant]\nkind = "circuit"\nmodel = "missing.json"\n', "plant.model"),
        ('[controller]\nmodel = "missing.json"\n[plant]\nkind = "circuit"\n',
         "controller.model"),
        ('[controller]\nmodel = "m.json"\n', "controller.model"),
        ('[controller]\nmodel = "m.json"\n[plant]\nkind = "linear"\n', "controller.model"),
        ('[controller]\nmodel = "m.json"\nhorizon = 3\n[plant]\nkind = "circuit"\n',
         "controller"),
        ('[controller]\nmodel = "m.json"\n[plant]\nkind = "circuit"\nmodel = "m.json"\n',
         "plant.model"),
        ('[plant]\nkind = "circuit"\n[[mismatch]]\nelement = "g21"\ngain = 2.0\n', "mismatch"),
    ],
)  # fmt: skip
def test_bad_plant_keys_name_the_file_and_key(tmp_path: Path, plant: str, key: str) -> None:
    path = _scenario(tmp_path, plant)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message and key in message and "\n" not in message


def test_identify_json_is_a_controller_model(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["identify", "circuit-nominal", "--noise-free", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["elements"]) == set(data["paper"]) and len(data["elements"]) == 9
    for name, e in data["elements"].items():
        assert np.sign(e["k"]) == np.sign(data["paper"][name]["k"]), name
        assert set(e["se"]) == {"k", "a", "th"}
    (tmp_path / "identified.json").write_text(json.dumps(data))
    path = _scenario(tmp_path, '[plant]\nkind = "circuit"\nmodel = "identified.json"\n')
    spec = load_scenario(path).plant
    from_file = controller_model(spec, paper_model())
    built_in = controller_model(load_scenario("circuit-nominal").plant, paper_model())
    np.testing.assert_allclose(from_file.parameter_array("k"), built_in.parameter_array("k"))
    # The same file named as the controller's model: [controller] model.
    data["elements"]["g33"]["k"] *= 1.5
    (tmp_path / "changed.json").write_text(json.dumps(data))
    path = _scenario(
        tmp_path, '[controller]\nmodel = "changed.json"\n\n[plant]\nkind = "circuit"\n'
    )
    changed = controller_model(load_scenario(path).plant, paper_model())
    assert changed["g33"].k == pytest.approx(1.5 * built_in["g33"].k)
    assert changed["g32"].k == pytest.approx(built_in["g32"].k)


def test_identify_refuses_a_linear_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "nominal"]) == 2
    err = capsys.readouterr().err.strip()
    assert "nominal.toml" in err and "plant.kind" in err and "\n" not in err


def test_study_on_the_circuit_reports_the_circuit_truth(tmp_path: Path) -> None:
    out = tmp_path / "report.json"
    assert main(["study", "circuit-hardness", "-q", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert set(report["runs"]) >= {"nominal", "mismatch"}
    truth = report["truth"]
    assert set(truth["mismatched"]) == set(truth["elements"])
    # The truth's elements are the identified local model, not the controller's.
    model = controller_model(load_scenario("circuit-hardness").plant, paper_model())
    for name, e in truth["elements"].items():
        assert e["k"] != pytest.approx(model[name].k, rel=1e-3), name


def test_hardness_changes_the_load_row_of_the_local_model() -> None:
    from sim.plant_spec import truth_model

    sc = load_scenario("circuit-hardness")
    after = truth_model(sc.plant, sc.duration_h)
    before = controller_model(sc.plant, paper_model())
    ratio = after.parameter_array("k")[1] / before.parameter_array("k")[1]
    # Softer ore (phi_f x 0.9): LOAD responds less to CFF and SFW (g21, g23).
    assert 0.7 < ratio[0] < 0.95 and 0.7 < ratio[2] < 0.95
    assert PAPER_POINT_DERIVED.phi_f * 0.9 == pytest.approx(
        PAPER_POINT_DERIVED.scaled("phi_f", 0.9).phi_f
    )


def test_bench_times_the_circuit_loop_and_its_parts() -> None:
    from monitor.bench.suite import _circuit_closed_loop
    from monitor.config import load_config

    figures = _circuit_closed_loop(load_config(None), repeats=1, seed=5)
    assert set(figures) == {
        "circuit_5h_wall_s",
        "circuit_mpc_build_s",
        "circuit_plant_ms_per_sample",
    }
    assert all(v > 0 for v in figures.values())  # figures only: speed is not asserted


def test_circuit_draws_are_valid_scenarios_within_the_stated_ranges(tmp_path: Path) -> None:
    from monitor.compare_circuit import FACTOR, KINDS, draw_circuit_scenario
    from monitor.random_draws import scenario_toml

    rng = np.random.default_rng(11)
    changed = 0
    for index in range(60):
        path = tmp_path / f"d{index}.toml"
        path.write_text(scenario_toml(draw_circuit_scenario(rng, index)))
        sc = load_scenario(path)
        assert sc.plant.is_circuit and not sc.mismatches
        changed += bool(sc.plant.changes)
        for c in sc.plant.changes:
            assert c.parameter in KINDS and c.at_h == 0.0
            assert FACTOR[0] - 1e-9 <= max(c.factor, 1 / c.factor) <= FACTOR[1] + 1e-9
    # Two thirds of the draws change the circuit: 40 expected; a binomial(60, 2/3)
    # lies outside 23..54 with probability 8e-6 (scipy.stats.binom).
    assert 23 <= changed <= 54
