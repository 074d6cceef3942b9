"""Scenario files: bundled scenarios and strict loading (signals: test_scenario_signals)."""

from __future__ import annotations

import math
import shutil
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from monitor.errors import ConfigError
from sim.model import CV_NAMES, ELEMENT_NAMES, SAMPLE_TIME_H, Element, paper_model
from sim.scenario import Mismatch, bundled_scenarios, load_scenario

T = SAMPLE_TIME_H

# The bundled files and the elements each one perturbs.
BUNDLED_TRUTH = {
    "nominal": [],
    "tau-g21-g23": ["g21", "g23"],
    "gain-g21": ["g21"],
    "g11-multi": ["g11"],
    "no-excitation": ["g21"],
    "no-excitation-g21": ["g21"],
    "routine-slev-g22": ["g22"],
    "nominal-disturbed": [],
    # The circuit's changes are parameters, not elements (tests/test_circuit_scenarios.py).
    "circuit-nominal": [],
    "circuit-hardness": [],
    "circuit-rocks": [],
    "circuit-hardness-drift": [],
}

VALID = """\
name = "test"
description = "a valid scenario the error cases start from"
duration_h = 5.0
seed = 7

[noise]
PSE = 0.0005
LOAD = 0.0005
SLEV = 0.05

[[setpoint]]
at_h = 1.0
LOAD = 0.50

[[mismatch]]
element = "g21"
gain = 1.5

[[disturbance]]
cv = "LOAD"
kind = "step"
at_h = 2.0
size = 0.005
"""


def _write(tmp_path: Path, text: str, name: str = "scenario.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _bundled_file(name: str) -> Path:
    return Path(str(resources.files("sim") / "scenarios" / f"{name}.toml"))


# -- bundled scenarios -------------------------------------------------------------------


def test_bundled_names_are_the_spec_table() -> None:
    assert sorted(bundled_scenarios()) == sorted(BUNDLED_TRUTH)


@pytest.mark.parametrize("name", sorted(BUNDLED_TRUTH))
def test_bundled_scenario_loads(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.duration_h > 0
    assert isinstance(sc.seed, int)
    assert sc.mismatched_elements == BUNDLED_TRUTH[name]
    # "every bundled scenario states its noise"
    raw = tomllib.loads(_bundled_file(name).read_text())
    assert isinstance(raw.get("noise"), dict) and raw["noise"]
    assert np.all(sc.noise_std() >= 0) and np.any(sc.noise_std() > 0)
    # the plant model is a valid model of the same shape
    plant = sc.plant_model(paper_model())
    assert plant.shape == (3, 3)


@pytest.mark.parametrize("name", sorted(BUNDLED_TRUTH))
def test_load_by_name_and_by_path_agree(name: str, tmp_path: Path) -> None:
    by_name = load_scenario(name)
    copy = tmp_path / f"{name}.toml"
    shutil.copyfile(_bundled_file(name), copy)
    by_path = load_scenario(copy)
    by_str = load_scenario(str(copy))
    assert by_path == by_name
    assert by_str == by_name
    assert str(copy) in by_path.source
    # a file without the .toml suffix is still taken as a path when it exists
    plain = tmp_path / "scenario-without-suffix"
    shutil.copyfile(_bundled_file(name), plain)
    assert load_scenario(plain) == by_name


def test_perturbed_parameters_match_spec_table() -> None:
    model = paper_model()

    def sig4(x: float, ref: float) -> None:  # equal to 4 significant digits
        assert abs(x - ref) <= 0.5 * 10 ** (math.floor(math.log10(abs(ref))) - 3), (x, ref)

    tau = load_scenario("tau-g21-g23").plant_model(model)
    sig4(tau["g21"].k, 5.500e-4)
    sig4(tau["g23"].k, -1.0692e-3)
    # time_constant keeps the static gain k/a (README "Scenario files")
    for e in ("g21", "g23"):
        assert tau[e].k / tau[e].a == pytest.approx(model[e].k / model[e].a, rel=1e-12)
        assert tau[e].th == model[e].th

    gain = load_scenario("gain-g21").plant_model(model)
    sig4(gain["g21"].k, 1.0725e-3)
    assert gain["g21"].a == model["g21"].a and gain["g21"].th == model["g21"].th

    g11 = load_scenario("g11-multi").plant_model(model)["g11"]
    sig4(g11.k, -2.88e-4)
    sig4(g11.a, 0.47056)
    sig4(g11.th, 0.01221)

    noexc = load_scenario("no-excitation")
    sig4(noexc.plant_model(model)["g21"].k, 1.0725e-3)
    assert noexc.setpoints == ()  # "no set-point change"

    for name, truth in BUNDLED_TRUTH.items():
        plant = load_scenario(name).plant_model(model)
        for e in ELEMENT_NAMES:
            if e not in truth:
                assert plant[e] == model[e], (name, e)


def test_nominal_disturbed_has_a_load_step_and_a_pse_random_walk() -> None:
    sc = load_scenario("nominal-disturbed")
    kinds = {(d.cv, d.kind) for d in sc.disturbances}
    assert ("LOAD", "step") in kinds and ("PSE", "random_walk") in kinds
    assert sc.mismatched_elements == []


def test_mismatch_factor_order() -> None:
    """gain, pole, time_constant, then delay: th' = th * delay + delay_add_h."""
    el = Element(k=2.0e-3, a=0.7, th=0.02)
    m = Mismatch("g11", gain=2.0, pole=3.0, delay=1.5, delay_add_h=0.001, time_constant=4.0)
    out = m.apply(el)
    assert out.k == pytest.approx(2.0e-3 * 2.0 / 4.0, rel=1e-15)
    assert out.a == pytest.approx(0.7 * 3.0 / 4.0, rel=1e-15)
    assert out.th == pytest.approx(0.02 * 1.5 + 0.001, rel=1e-15)


# -- errors ----------------------------------------------------------------------------------


def _replace(old: str, new: str) -> str:
    assert old in VALID, old
    return VALID.replace(old, new, 1)


ERROR_CASES = [
    # (id, file text, fragments the message must contain besides the path)
    ("unknown-top-level-key", "colour = 1\n" + VALID, ["colour"]),
    ("unknown-noise-key", _replace("SLEV = 0.05", "SLEV = 0.05\nPSEE = 0.1"), ["noise.PSEE"]),
    ("unknown-mismatch-key", _replace("gain = 1.5", "gian = 1.5"), ["mismatch[0].gian"]),
    (
        "unknown-key-in-second-mismatch",
        VALID + '\n[[mismatch]]\nelement = "g23"\npoel = 2.0\n',
        ["mismatch[1].poel"],
    ),
    ("unknown-setpoint-cv", _replace("LOAD = 0.50", "LAOD = 0.50"), ["setpoint[0].LAOD"]),
    (
        "unknown-disturbance-key",
        _replace("size = 0.005", "size = 0.005\nsise = 1"),
        ["disturbance[0].sise"],
    ),
    ("duration-string", _replace("duration_h = 5.0", 'duration_h = "5.0"'), ["duration_h"]),
    ("duration-bool", _replace("duration_h = 5.0", "duration_h = true"), ["duration_h"]),
    ("noise-bool", _replace("PSE = 0.0005", "PSE = true"), ["noise.PSE"]),
    ("seed-float", _replace("seed = 7", "seed = 7.5"), ["seed"]),
    ("seed-string", _replace("seed = 7", 'seed = "7"'), ["seed"]),
    ("gain-string", _replace("gain = 1.5", 'gain = "1.5"'), ["mismatch[0].gain"]),
    ("setpoint-value-string", _replace("LOAD = 0.50", 'LOAD = "0.50"'), ["setpoint[0].LOAD"]),
    ("name-number", _replace('name = "test"', "name = 3"), ["name"]),
    (
        "unknown-element",
        _replace('element = "g21"', 'element = "g44"'),
        ["mismatch[0].element", "g44"],
    ),
    (
        "unknown-disturbance-cv",
        _replace('cv = "LOAD"', 'cv = "FLOW"'),
        ["disturbance[0].cv", "FLOW"],
    ),
    (
        "unknown-disturbance-kind",
        _replace('kind = "step"', 'kind = "sine"'),
        ["disturbance[0].kind", "sine"],
    ),
    ("negative-duration", _replace("duration_h = 5.0", "duration_h = -1.0"), ["duration_h"]),
    ("zero-duration", _replace("duration_h = 5.0", "duration_h = 0.0"), ["duration_h"]),
    ("nan-duration", _replace("duration_h = 5.0", "duration_h = nan"), ["duration_h"]),
    ("negative-setpoint-at", _replace("at_h = 1.0", "at_h = -1.0"), ["setpoint[0].at_h"]),
    ("negative-disturbance-at", _replace("at_h = 2.0", "at_h = -0.5"), ["disturbance[0].at_h"]),
    ("negative-noise", _replace("PSE = 0.0005", "PSE = -0.0005"), ["noise.PSE"]),
    (
        "negative-random-walk-std",
        _replace('kind = "step"', 'kind = "random_walk"').replace("size = 0.005", "size = -0.005"),
        ["disturbance[0].size"],
    ),
    ("zero-gain", _replace("gain = 1.5", "gain = 0.0"), ["mismatch[0].gain"]),
    (
        "negative-resulting-delay",
        _replace("gain = 1.5", "delay_add_h = -1.0"),
        ["mismatch[0].delay_add_h"],
    ),
    ("missing-name", _replace('name = "test"\n', ""), ["name"]),
    ("missing-duration", _replace("duration_h = 5.0\n", ""), ["duration_h"]),
    ("missing-seed", _replace("seed = 7\n", ""), ["seed"]),
    ("missing-element", _replace('element = "g21"\n', ""), ["mismatch[0].element"]),
    ("missing-disturbance-size", _replace("size = 0.005\n", ""), ["disturbance[0].size"]),
    ("missing-setpoint-at", _replace("at_h = 1.0\n", ""), ["setpoint[0].at_h"]),
    ("missing-disturbance-kind", _replace('kind = "step"\n', ""), ["disturbance[0].kind"]),
    (
        "noise-not-a-table",
        _replace("[noise]\n", "").replace("PSE = 0.0005", "noise = 0.0005", 1),
        ["noise"],
    ),
    ("mismatch-not-array", _replace("[[mismatch]]", "[mismatch]"), ["mismatch"]),
]


@pytest.mark.parametrize(
    ("text", "fragments"), [pytest.param(t, f, id=i) for i, t, f in ERROR_CASES]
)
@pytest.mark.parametrize("as_str", [False, True], ids=["Path", "str"])
def test_bad_file_names_file_and_key(
    tmp_path: Path, text: str, fragments: list[str], as_str: bool
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(str(path) if as_str else path)
    msg = str(info.value)
    assert str(path) in msg, msg
    for fragment in fragments:
        assert fragment in msg, msg


def test_valid_base_file_loads(tmp_path: Path) -> None:
    """The error cases above differ from a file that loads: each error is the edit's."""
    sc = load_scenario(_write(tmp_path, VALID))
    assert sc.mismatched_elements == ["g21"]
    assert sc.setpoints[0].values == {"LOAD": 0.50}
    assert sc.disturbances[0].size == 0.005
    assert sc.noise_std().tolist() == [0.0005, 0.0005, 0.05]


def test_missing_noise_key_means_zero(tmp_path: Path) -> None:
    sc = load_scenario(_write(tmp_path, _replace("SLEV = 0.05\n", "")))
    assert sc.noise_std()[CV_NAMES.index("SLEV")] == 0.0


def test_invalid_toml_syntax_names_file_and_line(tmp_path: Path) -> None:
    text = _replace("duration_h = 5.0", "duration_h = = 5.0")
    line = text.splitlines().index("duration_h = = 5.0") + 1
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert str(path) in msg
    assert f"line {line}" in msg, msg


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)


def test_unknown_bundled_name_lists_bundled_names() -> None:
    with pytest.raises(ConfigError) as info:
        load_scenario("gain-g12")
    msg = str(info.value)
    assert "gain-g12" in msg
    for name in BUNDLED_TRUTH:
        assert name in msg, msg
