"""The element updaters ``sqp`` and ``closed_loop_id``.

Windows are the study's own mismatch runs (``tests/updater_fixtures.py``), simulated once
per module and cached; every test computes the figures it asserts on. How the updaters
behave (hints, validation, short windows, the report) is in
``tests/test_updaters_behaviour.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from scipy.signal import lfilter

from monitor.errors import ConfigError
from monitor.types import Updater, UpdaterSpec
from plugins import closed_loop_id, sqp
from plugins.element_fit import hac_covariance
from sim.model import paper_model
from tests.updater_fixtures import (
    CASES,
    FACTORIES,
    NOISE_FREE_TOL,
    PAPER_TRUTH,
    SEEDS,
    UPDATERS,
    T,
    free_parameters,
)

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
