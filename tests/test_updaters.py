"""The element updaters ``sqp`` and ``closed_loop_id``.

Windows are the study's own: the mismatch run of a scenario (plant = the scenario's
perturbed model, controller = the paper's model), with the randomness the study uses
(``SeedSequence(seed).spawn(3)``, stream 1 for the mismatch run). They are simulated
once per module and cached; every test computes the figures it asserts on.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import tomllib
from collections.abc import Callable
from typing import Any

import jsonschema
import numpy as np
import pytest
from scipy import stats
from scipy.signal import lfilter

from monitor.config import Config
from monitor.errors import ConfigError
from monitor.report import report_schema
from monitor.study import simulate_run
from monitor.types import Updater, UpdateResult, UpdaterSpec
from monitor.window import Window
from plugins import closed_loop_id, sqp
from plugins.element_fit import hac_covariance
from sim.model import SAMPLE_TIME_H, ModelMatrix, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from sim.scenario import Scenario, load_scenario, parse_scenario

T = SAMPLE_TIME_H
SEEDS = (101, 102, 103, 104, 105)
UPDATERS = ("sqp", "closed_loop_id")
FACTORIES: dict[str, Callable[..., Updater]] = {
    "sqp": sqp.SqpUpdater,
    "closed_loop_id": closed_loop_id.ClosedLoopIdUpdater,
}
CASES = {"gain-g21": ["g21"], "tau-g21-g23": ["g21", "g23"], "g11-multi": ["g11"]}
# The true plant parameters the updaters must recover.
PAPER_TRUTH = {
    ("gain-g21", "g21", "k"): 1.0725e-3,
    ("tau-g21-g23", "g21", "k"): 5.500e-4,
    ("tau-g21-g23", "g23", "k"): -1.0692e-3,
    ("g11-multi", "g11", "k"): -2.88e-4,
    ("g11-multi", "g11", "a"): 0.47056,
    ("g11-multi", "g11", "th"): 0.01221,
}
NOISE_FREE_TOL = {"k": 0.005, "a": 0.005, "th": 0.02}
RANDOM_WALK_SCENARIO = """
name = "gain-g21-load-walk"
duration_h = 5.0
seed = 101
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
kind = "random_walk"
size = 0.005
"""


def mismatch_window(
    scenario: Scenario, config: Config, seed: int, noise_scale: float
) -> tuple[Window, ModelMatrix]:
    """The study's mismatch-run window and the true plant (mirrors monitor.study)."""
    model = paper_model()
    plant = scenario.plant_model(model)
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]
    traj = simulate_run(scenario, plant, model, config, streams[1], noise_scale=noise_scale)
    return Window.from_trajectory(traj, model, PAPER_OPERATING_POINT), plant


@pytest.fixture(scope="module")
def window(config: Config) -> Callable[..., tuple[Window, ModelMatrix]]:
    """``window(scenario, seed, noise_scale)``: cached (window, true plant)."""
    cache: dict[tuple[str, int, float], tuple[Window, ModelMatrix]] = {}

    def get(name: str, seed: int = 101, noise_scale: float = 1.0) -> tuple[Window, ModelMatrix]:
        key = (name, seed, noise_scale)
        if key not in cache:
            scenario = (
                parse_scenario(tomllib.loads(RANDOM_WALK_SCENARIO), "<test>")
                if name == "gain-g21-load-walk"
                else load_scenario(name)
            )
            cache[key] = mismatch_window(scenario, config, seed, noise_scale)
        return cache[key]

    return get


@pytest.fixture(scope="module")
def update(window: Callable[..., tuple[Window, ModelMatrix]]) -> Callable[..., Any]:
    """``update(updater, scenario, seed, noise_scale, flagged)``: cached result and time."""
    cache: dict[tuple[Any, ...], tuple[UpdateResult, float]] = {}
    updaters = {name: factory({}) for name, factory in FACTORIES.items()}

    def get(
        updater: str, name: str, seed: int = 101, noise_scale: float = 1.0, flagged: Any = None
    ) -> tuple[UpdateResult, float]:
        flagged = tuple(flagged or CASES[name])
        key = (updater, name, seed, noise_scale, flagged)
        if key not in cache:
            w, _ = window(name, seed, noise_scale)
            t0 = time.perf_counter()
            result = updaters[updater].update(w, list(flagged))
            cache[key] = (result, time.perf_counter() - t0)
        return cache[key]

    return get


def free_parameters(result: UpdateResult) -> list[tuple[str, str, float, float]]:
    """(element, parameter, estimate, se) of every estimated parameter."""
    out = []
    for name, est in result.elements.items():
        for p in ("k", "a", "th"):
            se = est.se[p]
            if se is not None:
                out.append((name, p, float(getattr(est, p)), float(se)))
    return out


# --- plugin contract -----------------------------------------------------------------


@pytest.mark.parametrize("module", [sqp, closed_loop_id], ids=UPDATERS)
def test_modules_register_an_updater_spec(module):
    specs: list[UpdaterSpec] = []
    module.mpm_register_updaters(register=specs.append)
    assert [s.name for s in specs] == [module.NAME]
    updater = specs[0].factory({})
    assert isinstance(updater, Updater)
    assert updater.name == module.NAME


@pytest.mark.parametrize("name", UPDATERS)
def test_unknown_or_bad_options_raise_config_error_naming_the_key(name):
    with pytest.raises(ConfigError, match="holdout_fractoin"):
        FACTORIES[name]({"holdout_fractoin": 0.2})
    with pytest.raises(ConfigError, match="fit_delay"):
        FACTORIES[name]({"fit_delay": "sometimes"})
    with pytest.raises(ConfigError, match="holdout_fraction"):
        FACTORIES[name]({"holdout_fraction": 0.9})
    FACTORIES[name]({"holdout_fraction": 0.2, "hac_lags": 12, "noise_model": "white"})


# --- noise-free recovery (the paper's replication) ---------------------------------------


@pytest.mark.parametrize("updater", UPDATERS)
@pytest.mark.parametrize("scenario", list(CASES))
def test_noise_free_recovery_meets_the_targets(update, window, updater, scenario):
    result, _ = update(updater, scenario, 101, 0.0)
    _, plant = window(scenario, 101, 0.0)
    assert set(result.elements) == set(CASES[scenario])
    checked = 0
    for (sc, name, p), paper_value in PAPER_TRUTH.items():
        if sc != scenario:
            continue
        truth = getattr(plant[name], p)
        assert truth == pytest.approx(paper_value, rel=1e-3)  # the scenario is the paper's
        estimate = getattr(result.elements[name], p)
        assert abs(estimate / truth - 1) <= NOISE_FREE_TOL[p], (name, p, estimate, truth)
        checked += 1
    assert checked == len({k for k in PAPER_TRUTH if k[0] == scenario})
    assert result.objective_after < 1e-6 * result.objective_before


@pytest.mark.parametrize("updater", UPDATERS)
@pytest.mark.parametrize("noise_model", ["auto", "white"])
@pytest.mark.parametrize("start_samples", [1.5, 8.0])
def test_the_delay_is_found_from_a_start_several_samples_away(
    window, updater, noise_model, start_samples
):
    """The objective has slope jumps at whole samples (4.396 T is the truth here). With
    the white noise model the estimator starts from the hint itself (for ``sqp``: the
    SLSQP search over sample intervals)."""
    w, plant = window("g11-multi", 101, 0.0)
    hints = {"g11": {"th": start_samples * T}}
    updater_ = FACTORIES[updater]({"noise_model": noise_model})
    est = updater_.update(w, ["g11"], hints=hints).elements["g11"]
    for p in ("k", "a", "th"):
        assert abs(getattr(est, p) / getattr(plant["g11"], p) - 1) <= NOISE_FREE_TOL[p]


@pytest.mark.parametrize("updater", UPDATERS)
def test_near_integrator_poles_are_held_with_no_standard_error(update, updater):
    result, _ = update(updater, "tau-g21-g23", 101, 1.0)
    model = paper_model()
    for name in ("g21", "g23"):
        est = result.elements[name]
        assert est.a == model[name].a and est.th == model[name].th
        assert set(est.held) == {"a", "th"}
        assert est.se["a"] is None and est.se["th"] is None and est.se["k"] > 0
        assert est.k * model[name].k > 0  # the paper's sign constraint
    g11 = update(updater, "g11-multi", 101, 1.0)[0].elements["g11"]
    assert g11.held == () and all(g11.se[p] is not None for p in ("k", "a", "th"))


# --- bundled noise, seeds 101-105 --------------------------------------------------------


@pytest.mark.parametrize("updater", UPDATERS)
@pytest.mark.parametrize("scenario", list(CASES))
def test_truth_within_three_standard_errors_in_four_of_five_seeds(
    update, window, updater, scenario
):
    hits: dict[tuple[str, str], int] = {}
    for seed in SEEDS:
        result, _ = update(updater, scenario, seed, 1.0)
        _, plant = window(scenario, seed, 1.0)
        for name, p, estimate, se in free_parameters(result):
            inside = abs(estimate - getattr(plant[name], p)) <= 3 * se
            hits[(name, p)] = hits.get((name, p), 0) + int(inside)
    assert len(hits) == sum(3 if n == "g11" else 1 for n in CASES[scenario])
    assert all(v >= 4 for v in hits.values()), hits
    # No level or drift where the residual is white: the data choose none (BIC charges
    # about a 1 % chance per window of a spurious one; one of five is tolerated).
    drifting = 0
    for seed in SEEDS:
        rows = update(updater, scenario, seed, 1.0)[0].details["rows"]
        drifting += any(row["noise_model"]["deterministic"] for row in rows.values())
    assert drifting <= 1


@pytest.mark.parametrize("updater", UPDATERS)
def test_a_well_identified_delay_keeps_about_its_local_standard_error(update, updater):
    """On g11-multi (bundled noise) the delay's profile is sharp and nearly quadratic:
    its regions stay within a few samples, the element is clearly significant, and
    the reported se stays near the local (sandwich) one (the profile only widens it
    where the data leave the delay open: ``tests/test_updaters_drift.py``)."""
    for seed in SEEDS:
        result, _ = update(updater, "g11-multi", seed, 1.0)
        profile = result.details["rows"]["PSE"]["delay_profile"]["g11.th"]
        se = result.elements["g11"].se["th"]
        assert se is not None and profile["local_se_h"] <= se <= 1.6 * profile["local_se_h"]
        lo, hi = profile["regions_h"]["3"]
        assert hi - lo < 10 * se, profile
        assert profile["element_deviance"] > 100, profile


# Each (updater, element, parameter) is one check; 12 in all (2 x (1 + 2 + 3)).
N_SPREAD_CHECKS = 12
ALPHA = 0.01 / N_SPREAD_CHECKS  # Bonferroni: 1 % family-wise false-failure rate


@pytest.mark.parametrize("updater", UPDATERS)
@pytest.mark.parametrize("scenario", list(CASES))
def test_reported_standard_errors_match_the_spread_over_seeds(update, window, updater, scenario):
    """If the reported se is the estimator's true standard deviation sigma, then over
    n = 5 seeds (a) the sample variance obeys (n-1) s^2 / sigma^2 ~ chi2(n-1), and
    (b) with the truth known, sum_i ((est_i - truth)/se_i)^2 ~ chi2(n), which also
    catches bias. Both are checked at the two-sided chi-square quantiles of level
    ALPHA (Bonferroni over the checks): for n = 5, s / se must lie in about
    [0.12, 2.25] -- five samples cannot pin the spread down tighter than that, so
    any fixed "factor of 3" would be either too loose above or too tight below.
    """
    n = len(SEEDS)
    rows: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
    for seed in SEEDS:
        result, _ = update(updater, scenario, seed, 1.0)
        _, plant = window(scenario, seed, 1.0)
        for name, p, estimate, se in free_parameters(result):
            rows.setdefault((name, p), []).append((estimate, se, getattr(plant[name], p)))
    lo_s = math.sqrt(stats.chi2.ppf(ALPHA / 2, n - 1) / (n - 1))
    hi_s = math.sqrt(stats.chi2.ppf(1 - ALPHA / 2, n - 1) / (n - 1))
    lo_z, hi_z = stats.chi2.ppf(ALPHA / 2, n), stats.chi2.ppf(1 - ALPHA / 2, n)
    for key, values in rows.items():
        est, se, truth = (np.array(v) for v in zip(*values, strict=True))
        ratio = float(np.std(est, ddof=1) / np.median(se))
        assert lo_s <= ratio <= hi_s, (key, ratio, lo_s, hi_s)
        z2 = float(np.sum(((est - truth) / se) ** 2))
        assert lo_z <= z2 <= hi_z, (key, z2, lo_z, hi_z)


def signal_ar1(w: np.ndarray, rho: float) -> np.ndarray:
    """``w`` through ``1 / (1 - rho q^-1)``."""
    return np.asarray(lfilter([1.0], [1.0, -rho], w))


def test_hac_covariance_is_honest_for_autocorrelated_residuals():
    """Regression on a smooth regressor with AR(1) errors (rho 0.8): White's se is
    too small by about sqrt((1 + rho^2) / (1 - rho^2)) ~ 2; the HAC se is right."""
    rng = np.random.default_rng(20260101)
    N, reps, rho = 1800, 300, 0.8
    x = signal_ar1(rng.normal(size=N), 0.9)
    est, se_hac, se_white = [], [], []
    for _ in range(reps):
        e = signal_ar1(rng.normal(size=N), rho)
        beta = float(x @ e / (x @ x))
        g = (x * (e - beta * x))[:, None]
        est.append(beta)
        se_hac.append(math.sqrt(hac_covariance(g)[0][0, 0]) / float(x @ x))
        se_white.append(math.sqrt(hac_covariance(g, 0, False)[0][0, 0]) / float(x @ x))
    sd = float(np.std(est))
    assert 0.8 <= np.median(se_hac) / sd <= 1.25
    assert np.median(se_white) / sd < 0.6


@pytest.mark.parametrize("updater", UPDATERS)
def test_standard_errors_stay_honest_with_a_random_walk_load_disturbance(update, window, updater):
    """A LOAD random walk fed back by the MPC: a least-squares gain of the integrating
    element against it is a spurious regression (se far too small) unless the noise
    model takes the walk out; the default one does, a white one does not."""
    white = FACTORIES[updater]({"noise_model": "white"})
    z_auto, z_white = [], []
    for seed in SEEDS:
        result, _ = update(updater, "gain-g21-load-walk", seed, 1.0, ["g21"])
        w, plant = window("gain-g21-load-walk", seed, 1.0)
        truth = plant["g21"].k
        est = result.elements["g21"]
        z_auto.append((est.k - truth) / est.se["k"])
        assert result.details["rows"]["LOAD"]["noise_model"]["c"] < 1.0
        plain = white.update(w, ["g21"]).elements["g21"]
        z_white.append((plain.k - truth) / plain.se["k"])
    assert sum(abs(z) <= 3 for z in z_auto) >= 4, z_auto
    assert float(np.sum(np.square(z_auto))) <= stats.chi2.ppf(1 - ALPHA / 2, len(SEEDS))
    assert float(np.sqrt(np.mean(np.square(z_white)))) > 3, z_white  # what the model fixes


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
    result = sqp.SqpUpdater({}).update(w.slice(0, samples), ["g21"])
    est = result.elements["g21"]
    assert math.isfinite(est.k) and est.k * paper_model()["g21"].k > 0
    assert result.validation["improvement"] == {}


def test_closed_loop_id_needs_a_set_point_change(window):
    w, _ = window("no-excitation", 101, 1.0)
    result = closed_loop_id.ClosedLoopIdUpdater({}).update(w, ["g21"])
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
