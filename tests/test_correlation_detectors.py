"""The correlation detectors: ``partial_correlation``, the ``cross_correlation`` baseline.

Windows come from :func:`monitor.study.simulate_run` with the study's seeding (one
``SeedSequence(seed).spawn(3)`` stream per run: 0 the nominal run, 1 the mismatch run)
and are cached per module. The LOAD-row acceptance (the paper's Figs. 5-7) runs on
seeds 101-105 with the bundled noise; the noise-free replication on seed 101.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from monitor.config import Config
from monitor.errors import ConfigError
from monitor.study import simulate_run
from monitor.types import DetectionResult, Detector, ElementVerdict, ExcitationResult, MVExcitation
from monitor.window import Window
from plugins import correlation_stats as cs
from plugins import cross_correlation, model_partialling, oe_fit, partial_correlation
from plugins.setpoint_driven import project_on_setpoints
from sim.model import ELEMENT_NAMES, MV_NAMES, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from sim.scenario import load_scenario
from tests.test_correlation_stats import step_response

SEEDS = (101, 102, 103, 104, 105)
LOAD_ROW = ("g21", "g22", "g23")
RUN_INDEX = {"nominal": 0, "mismatch": 1}
MODULES = {"partial_correlation": partial_correlation, "cross_correlation": cross_correlation}


def excitation(failing: tuple[str, ...] = ()) -> ExcitationResult:
    """An excitation result built by hand: every MV passes except ``failing``."""
    return ExcitationResult(
        "test", {mv: MVExcitation(mv not in failing, {}, "test") for mv in MV_NAMES}
    )


def build(name: str, options: dict[str, Any] | None = None) -> Detector:
    """The detector ``name`` as its plugin registers it."""
    specs: list[Any] = []
    MODULES[name].mpm_register_detectors(specs.append)
    (spec,) = specs
    assert spec.name == name
    detector: Detector = spec.factory(options or {})
    return detector


@pytest.fixture(scope="module")
def window(config: Config) -> Callable[..., Window]:
    """``window(scenario, seed, run="mismatch", noise_scale=1.0)``, cached."""
    cache: dict[tuple[str, int, str, float], Window] = {}

    def get(name: str, seed: int, run: str = "mismatch", noise_scale: float = 1.0) -> Window:
        key = (name, seed, run, noise_scale)
        if key not in cache:
            scenario = load_scenario(name)
            model = paper_model()
            plant = model if run == "nominal" else scenario.plant_model(model)
            streams = np.random.SeedSequence(seed).spawn(len(RUN_INDEX) + 1)
            rng = np.random.default_rng(streams[RUN_INDEX[run]])
            trajectory = simulate_run(scenario, plant, model, config, rng, noise_scale=noise_scale)
            cache[key] = Window.from_trajectory(trajectory, model, PAPER_OPERATING_POINT)
        return cache[key]

    return get


@pytest.fixture(scope="module")
def detected(window: Callable[..., Window]) -> Callable[..., DetectionResult]:
    """``detected(detector, scenario, seed, run="mismatch", noise_scale=1.0, **options)``."""
    cache: dict[tuple[Any, ...], DetectionResult] = {}

    def get(
        detector: str,
        scenario: str,
        seed: int,
        run: str = "mismatch",
        noise_scale: float = 1.0,
        **options: Any,
    ) -> DetectionResult:
        key = (detector, scenario, seed, run, noise_scale, tuple(sorted(options.items())))
        if key not in cache:
            win = window(scenario, seed, run, noise_scale)
            cache[key] = build(detector, options).detect(win, excitation())
        return cache[key]

    return get


def load_flags(result: DetectionResult) -> set[str]:
    return {n for n in result.flagged if n in LOAD_ROW}


# --- plugin surface ---------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(MODULES))
def test_registers_a_detector_that_meets_the_protocol(name: str) -> None:
    specs: list[Any] = []
    MODULES[name].mpm_register_detectors(specs.append)
    assert [s.name for s in specs] == [name] and specs[0].description
    detector = specs[0].factory({})
    assert isinstance(detector, Detector) and detector.name == name


@pytest.mark.parametrize("name", sorted(MODULES))
@pytest.mark.parametrize(
    ("options", "key"),
    [({"no_such_key": 1}, "no_such_key"), ({"threshold": "high"}, "threshold"),
     ({"lags": [0, 60]}, "lags"), ({"warmup_samples": -1}, "warmup_samples")],
)  # fmt: skip
def test_bad_option_is_a_config_error_naming_the_key(
    name: str, options: dict[str, Any], key: str
) -> None:
    with pytest.raises(ConfigError, match=key):
        build(name, options)


# --- LOAD row: the paper's Figs. 5-7 with the bundled noise -----------------------------------


@pytest.mark.parametrize("run", ["nominal", "mismatch"])
@pytest.mark.parametrize("seed", SEEDS)
def test_nominal_flags_nothing_in_the_load_row(
    detected: Callable[..., DetectionResult], seed: int, run: str
) -> None:
    assert load_flags(detected("partial_correlation", "nominal", seed, run)) == set()


@pytest.mark.parametrize("seed", SEEDS)
def test_gain_g21_flags_g21_alone_in_the_load_row(
    detected: Callable[..., DetectionResult], seed: int
) -> None:
    result = detected("partial_correlation", "gain-g21", seed)
    assert load_flags(result) == {"g21"}
    # The lag-0 partial regression coefficient estimates k_true / k - 1 = +0.5; its
    # standard error on these windows is about 0.09 (white residual), tolerance 3 SE.
    assert result.elements["g21"].details["gain_error_rel"] == pytest.approx(0.5, abs=0.27)


@pytest.mark.parametrize("seed", SEEDS)
def test_tau_g21_g23_does_not_flag_g22(detected: Callable[..., DetectionResult], seed: int) -> None:
    assert "g22" not in detected("partial_correlation", "tau-g21-g23", seed).flagged


@pytest.mark.parametrize("seed", SEEDS)
def test_tau_g21_g23_keeps_g23_open_and_flags_nothing_outside_the_truth(
    detected: Callable[..., DetectionResult], seed: int
) -> None:
    """g21 and g23 respond to the one LOAD step almost alike (unique fraction about
    3e-4). g23 correlates well above 0.4, but one smooth step leaves few effective
    pairs once the partialled columns have taken their degrees of freedom: g23 stays
    open (never "ok"), and nothing outside the truth is flagged. Without that
    correction (``partial_dof = 0``) the bound is lower and g23 is flagged."""
    result = detected("partial_correlation", "tau-g21-g23", seed)
    assert load_flags(result) <= {"g21", "g23"}
    g23 = result.elements["g23"]
    assert g23.verdict != "ok" and g23.score is not None and g23.score > 0.6
    assert "g23" in load_flags(detected("partial_correlation", "tau-g21-g23", seed, partial_dof=0))


@pytest.mark.parametrize(
    ("scenario", "run", "expected"),
    [("nominal", "nominal", set()), ("tau-g21-g23", "mismatch", {"g21", "g23"}),
     ("gain-g21", "mismatch", {"g21"})],
)  # fmt: skip
def test_noise_free_replication_of_the_load_row(
    detected: Callable[..., DetectionResult], scenario: str, run: str, expected: set[str]
) -> None:
    result = detected("partial_correlation", scenario, 101, run, noise_scale=0.0)
    assert load_flags(result) == expected
    if scenario == "nominal":  # plant = model and no noise: the residual is zero
        assert result.flagged == [] and all(result.elements[n].score == 0.0 for n in LOAD_ROW)


# --- excitation -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "options"),
    [("partial_correlation", {}), ("partial_correlation", {"partialling": "oe"}),
     ("cross_correlation", {})],
)  # fmt: skip
def test_failed_excitation_gives_insufficient_excitation_everywhere(
    window: Callable[..., Window], name: str, options: dict[str, Any]
) -> None:
    result = build(name, options).detect(window("no-excitation", 101), excitation(MV_NAMES))
    assert result.flagged == []
    assert {v.verdict for v in result.elements.values()} == {"insufficient_excitation"}
    assert set(result.elements) == set(ELEMENT_NAMES)


def test_no_setpoint_change_is_insufficient_even_if_the_check_passes(
    window: Callable[..., Window],
) -> None:
    result = build("partial_correlation").detect(window("no-excitation", 101), excitation())
    assert {v.verdict for v in result.elements.values()} == {"insufficient_excitation"}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_a_failed_mv_makes_only_its_column_insufficient(
    window: Callable[..., Window], name: str
) -> None:
    result = build(name).detect(window("gain-g21", 101), excitation(("SFW",)))
    for element, verdict in result.elements.items():
        if element.endswith("3"):
            assert verdict.verdict == "insufficient_excitation" and verdict.score is None
        else:
            assert verdict.verdict in ("ok", "mismatch", "inconclusive")
            assert verdict.score is not None


# --- structure of every result ------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "options"),
    [("partial_correlation", {}), ("partial_correlation", {"partialling": "oe"}),
     ("cross_correlation", {}), ("cross_correlation", {"prewhiten": "ar"})],
)  # fmt: skip
@pytest.mark.parametrize("scenario", ["gain-g21", "nominal-disturbed"])
def test_every_element_is_reported_consistently(
    detected: Callable[..., DetectionResult], name: str, options: dict[str, Any], scenario: str
) -> None:
    result = detected(name, scenario, 101, **options)
    assert set(result.elements) == set(ELEMENT_NAMES) and result.score_meaning
    for element, v in result.elements.items():
        assert v.curve is not None and v.score is not None and v.bound is not None, element
        assert v.threshold is not None and v.lag_at_max is not None
        assert list(v.curve.lags) == list(range(1, 61))
        values, bound = np.asarray(v.curve.values), np.asarray(v.curve.bound)
        assert np.all(np.isfinite(bound)) and np.all(bound > 0.0)
        at = list(v.curve.lags).index(v.lag_at_max)
        assert v.score == pytest.approx(np.max(np.abs(values))) == abs(values[at])
        assert v.bound == pytest.approx(bound[at])
        flagged = v.score > v.threshold and v.score > v.bound
        powered = v.bound < v.threshold  # a material correlation would have been significant
        # partial_correlation ("model"): and a material gain error would reach the threshold
        seen = v.details.get("material_correlation", 1.0)
        powered = powered and seen > v.threshold
        # cross_correlation and "oe": their own test, rerun with a material gain error
        # added to the residual, must flag the element (``material_score``)
        refit = name == "cross_correlation" or options.get("partialling") == "oe"
        unseen = "would not have been flagged" in str(v.details.get("reason", ""))
        assert unseen <= (refit and powered and not flagged)
        expected = "mismatch" if flagged else "ok" if powered and not unseen else "inconclusive"
        assert v.verdict == expected, (element, v.details)
        if refit and v.verdict == "ok":
            assert v.details["material_score"] > v.threshold
        if name == "partial_correlation" and not options and v.verdict in ("ok", "inconclusive"):
            assert powered or "reason" in v.details or v.bound >= v.threshold
    json.dumps(result.as_dict())  # figures and details are JSON-ready


@pytest.mark.parametrize(
    ("name", "options"), [("cross_correlation", {}), ("partial_correlation", {"partialling": "oe"})]
)
def test_a_material_mismatch_the_test_cannot_see_is_not_called_ok(
    detected: Callable[..., DetectionResult], name: str, options: dict[str, Any]
) -> None:
    """These two tests miss the bundled mismatches; they must say they could not see
    them ("inconclusive"), not that the elements are fine (before: "ok" on all three)."""
    for scenario in ("gain-g21", "tau-g21-g23", "g11-multi"):
        result = detected(name, scenario, 101, **options)
        for element in load_scenario(scenario).mismatched_elements:
            v = result.elements[element]
            assert v.verdict != "ok", (scenario, element, v.details)
            if v.verdict == "inconclusive" and v.bound is not None and v.bound < v.threshold:
                assert "material gain error" in v.details["reason"]


def test_partial_correlation_reports_its_conditioning(
    detected: Callable[..., DetectionResult],
) -> None:
    figures = detected("partial_correlation", "gain-g21", 101).figures
    assert figures["ur_condition_number"] > 1.0
    assert set(figures["unique_fraction"]) == set(ELEMENT_NAMES)
    assert all(0.0 < u <= 1.0 for u in figures["unique_fraction"].values())
    # The collinear list is exactly the elements whose unique fraction is small.
    assert set(figures["collinear_elements"]) <= set(ELEMENT_NAMES)
    assert all(figures["unique_fraction"][n] < 1.0 for n in figures["collinear_elements"])


def test_literal_oe_partialling_absorbs_the_load_mismatch(
    window: Callable[..., Window], detected: Callable[..., DetectionResult]
) -> None:
    """Why the paper's method is ill-posed here: the OE of e_LOAD on the other MVs' u^r
    leaves only the measurement noise, so no LOAD-row mismatch is found."""
    win = window("tau-g21-g23", 101)
    ur, e_load = project_on_setpoints(win).ur, win.residuals[:, 1]
    noise = load_scenario("tau-g21-g23").noise_std(1.0)[1]
    fit = oe_fit.fit_oe(e_load, [ur[:, 1], ur[:, 2]])
    assert np.std(e_load) > 1.5 * noise and np.std(e_load - fit.yhat) < 1.1 * noise
    result = detected("partial_correlation", "tau-g21-g23", 101, partialling="oe")
    assert load_flags(result) == set()
    assert set(result.figures["oe_fit_percent"]) >= {"u:CFF", "e:g21"}


def test_warm_up_and_short_windows(window: Callable[..., Window]) -> None:
    win = window("gain-g21", 101)
    # The warm-up ends at the set-point step: the step still drives u^r (built on the whole
    # window), and the LOAD-row verdict stands.
    result = build("partial_correlation", {"warmup_samples": 360}).detect(win, excitation())
    assert result.figures["n_samples"] == win.n_samples - 360
    assert load_flags(result) == {"g21"}
    short = build("cross_correlation", {"warmup_samples": win.n_samples - 100})
    verdicts = short.detect(win, excitation()).elements.values()
    assert {v.verdict for v in verdicts} == {"insufficient_excitation"}


# --- the baseline ---------------------------------------------------------------------------


def test_cross_correlation_is_silent_on_a_zero_residual(
    detected: Callable[..., DetectionResult],
) -> None:
    result = detected("cross_correlation", "nominal", 101, "nominal", noise_scale=0.0)
    assert result.flagged == [] and all(v.score == 0.0 for v in result.elements.values())


# --- the bound on smooth signals -------------------------------------------------------------


def test_the_bound_never_exceeds_one_on_smooth_step_responses() -> None:
    """Two first-order responses to one step: Bartlett's plain 2.576 sqrt(Var) exceeds 1."""
    rng = np.random.default_rng(3)
    t = np.arange(1800.0)
    x = 1.0 - np.exp(-np.maximum(t - 360.0, 0.0) / 300.0) + 1e-3 * rng.normal(size=t.size)
    y = 1.0 - np.exp(-np.maximum(t - 360.0, 0.0) / 120.0)
    lags = range(1, 61)
    bound = cs.bartlett_bound(x, y, lags)
    assert np.all(bound > 0.0) and np.all(bound <= 1.0)
    # the variance behind it: the plain normal bound would be above 1 here
    rx, ry = cs.autocorrelation(x, 900), cs.autocorrelation(y, 900)
    w = 1.0 - np.arange(901) / 901.0
    var = float(w[0] * rx[0] * ry[0] + 2 * (w[1:] * rx[1:] * ry[1:]).sum()) * 1799 / 1800**2
    assert cs.Z99 * math.sqrt(var) > 1.0  # the plain bound: no correlation could pass it
    # the two responses correlate at 0.96: significant now, as one clean step allows
    assert abs(cs.lagged_correlation(x, y, [1])[0]) > bound[0]


def test_one_smooth_setpoint_step_shows_a_clear_mismatch(
    detected: Callable[..., DetectionResult],
) -> None:
    """gain-g21: one LOAD set-point step; partial_correlation flags g21 with a bound < 1."""
    result = detected("partial_correlation", "gain-g21", 101)
    g21 = result.elements["g21"]
    assert g21.verdict == "mismatch" and "g21" in result.flagged
    assert g21.score is not None and g21.bound is not None and g21.threshold is not None
    assert g21.score > g21.threshold and g21.score > g21.bound and g21.bound < 1.0
    for v in result.elements.values():
        assert v.bound is None or 0.0 < v.bound <= 1.0


def test_partial_correlation_bound_is_reproducible_and_at_most_one(
    window: Callable[..., Window],
) -> None:
    """``bound = "surrogate"``: the phases are seeded by the window's data, so the same
    window gives the same bounds; every bound lies in (0, 1], one value over the lags."""
    win = window("nominal-disturbed", 102)
    options = {"bound": "surrogate", "null_draws": 500}
    first = build("partial_correlation", options).detect(win, excitation())
    again = build("partial_correlation", options).detect(win, excitation())
    for name, v in first.elements.items():
        assert v.bound == again.elements[name].bound
        assert v.bound is not None and 0.0 < v.bound <= 1.0
        assert v.curve is not None and len(set(v.curve.bound)) == 1
    assert first.figures["bound"] == "surrogate" and first.figures["drift_knots_h"] == 1.0
    assert first.flagged == again.flagged


@pytest.mark.parametrize(("noise", "expected"), [(0.01, "ok"), (10.0, "inconclusive")])
def test_ok_only_when_a_material_gain_error_would_reach_the_threshold(
    noise: float, expected: str
) -> None:
    """A significant-looking "ok" stays "ok" only where a 10 % gain error of the
    element's contribution would correlate above 0.4 with it; under more noise it is
    "inconclusive" with the reason."""
    rng = np.random.default_rng(4)
    n = 1800
    x = step_response(n, 400, 100.0)
    eps_x = x - x.mean()
    eps_e = noise * 0.1 * rng.normal(size=n)
    ok = ElementVerdict("ok", 0.05, 0.1, 0.4)
    out = model_partialling.with_power(ok, x, eps_x, eps_e, movement=float(np.std(x)))
    assert out.verdict == expected
    assert (out.details["material_correlation"] > 0.4) == (expected == "ok")
    assert ("reason" in out.details) == (expected == "inconclusive")
