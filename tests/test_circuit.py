"""The nonlinear milling circuit: steady states, integration accuracy, identification."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from sim.circuit import LE_ROUX_2013, PAPER_POINT_DERIVED, CircuitInputs, outputs, rhs
from sim.circuit_plant import CircuitPlant, ParameterChange, inputs, rest_point
from sim.identify import identify
from sim.model import SAMPLE_TIME_H, paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP

# The paper's nomenclature table: mill states (m3) and CVs at the nominal inputs.
PAPER_STATES = np.array([8.53, 9.47, 3.54, 20.25, 6.75])
PAPER_CVS = np.array([0.80, 0.45, 30.0])


def test_derived_set_rests_at_the_paper_point_with_the_nominal_inputs() -> None:
    # The circuit at rest with MFS 100 and SFW 267 held and CFF solved so SLEV = 30.
    u0 = OP.u0

    def residual(z: np.ndarray) -> np.ndarray:
        held = inputs(np.array([z[8], u0[1], u0[2]]), u0[1])
        return np.r_[
            rhs(z[:8], held, PAPER_POINT_DERIVED),
            outputs(z[:8], held, PAPER_POINT_DERIVED)["SLEV"] - 30.0,
        ]

    z0 = np.r_[PAPER_STATES, 23.75, 6.25, 2.34, 442.0]
    fit = least_squares(residual, z0, bounds=(1e-4, 5e3), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    assert np.max(np.abs(fit.fun)) < 1e-8
    held = inputs(np.array([fit.x[8], u0[1], u0[2]]), u0[1])
    out = outputs(fit.x[:8], held, PAPER_POINT_DERIVED)
    np.testing.assert_allclose(fit.x[:5], PAPER_STATES, rtol=0.01)
    np.testing.assert_allclose([out["PSE"], out["LOAD"], out["SLEV"]], PAPER_CVS, rtol=0.01)
    assert fit.x[8] == pytest.approx(442.0, rel=0.01)


def test_published_set_reproduces_the_published_survey_point() -> None:
    # Le Roux et al. (2013) survey 3: P_mill 1183 kW, PSE 0.67, sump volume 5.99 m3.
    u = dict(MIW=4.64, MFS=65.2, MFB=5.69, SFW=140.5)

    def residual(z: np.ndarray) -> np.ndarray:
        held = CircuitInputs(CFF=z[8], **u)
        return np.r_[
            rhs(z[:8], held, LE_ROUX_2013), outputs(z[:8], held, LE_ROUX_2013)["SLEV"] - 5.99
        ]

    z0 = np.array([4.85, 4.90, 1.09, 1.82, 8.51, 4.11, 1.88, 0.42, 374.0])
    fit = least_squares(residual, z0, bounds=(1e-4, 5e3), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    out = outputs(fit.x[:8], CircuitInputs(CFF=fit.x[8], **u), LE_ROUX_2013)
    assert out["P_mill"] == pytest.approx(1183.0, rel=0.005)
    assert out["PSE"] == pytest.approx(0.67, abs=0.005)
    assert out["CFD"] == pytest.approx(1.6863, rel=0.001)


def test_rest_point_holds_the_cvs_and_the_plant_stays_there() -> None:
    rest = rest_point(PAPER_POINT_DERIVED, OP)
    np.testing.assert_allclose(rest.y, OP.y0, atol=1e-9)
    zeros = np.zeros((361, 3))
    plant = CircuitPlant(PAPER_POINT_DERIVED, OP, zeros, zeros)
    for _ in range(360):
        plant.apply(rest.u)
    np.testing.assert_allclose(plant.true_output(), OP.y0, atol=1e-7)


def test_sampled_integration_matches_a_tight_reference_solve() -> None:
    # MVs moved every 10 min for 2 h; the RK4 plant against LSODA at rtol 1e-11 with
    # the same held inputs (delays off so both see the same input).
    p = PAPER_POINT_DERIVED.scaled("pse_delay_h", 0.0).scaled("mfs_delay_h", 0.0)
    rest = rest_point(p, OP)
    rng = np.random.default_rng(5)
    n = 720
    moves = rest.u + rng.uniform(-1, 1, size=(n // 60, 3)) * np.array([20.0, 8.0, 20.0])
    u = np.repeat(moves, 60, axis=0)
    zeros = np.zeros((n + 1, 3))
    plant = CircuitPlant(p, OP, zeros, zeros)
    x_ref = rest.x.copy()
    worst = 0.0
    for m in range(n):
        held = inputs(u[m], float(u[m, 1]))
        sol = solve_ivp(
            lambda _t, x, h=held: rhs(x, h, p), (0.0, SAMPLE_TIME_H), x_ref,
            method="LSODA", rtol=1e-11, atol=1e-12,
        )  # fmt: skip
        x_ref = sol.y[:, -1]
        plant.apply(u[m])
        worst = max(worst, float(np.max(np.abs(plant.x - x_ref))))
    # The states are of order 10 m3; RK4's error over 720 samples stays below 1e-7 m3.
    assert worst < 1e-7


def test_a_parameter_step_takes_effect_at_its_time_and_a_drift_grows() -> None:
    step = ParameterChange(at_h=0.5, parameter="phi_f", factor=1.2)
    drift = ParameterChange(at_h=1.0, parameter="phi_f", rate_per_h=-0.1)
    assert step.factor_at(0.49) == 1.0 and step.factor_at(0.5) == 1.2
    assert drift.factor_at(3.0) == pytest.approx(0.8)
    zeros = np.zeros((400, 3))
    plant = CircuitPlant(PAPER_POINT_DERIVED, OP, zeros, zeros, (step,))
    rest = rest_point(PAPER_POINT_DERIVED, OP)
    for _ in range(179):
        plant.apply(rest.u)
    assert plant.parameters.phi_f == PAPER_POINT_DERIVED.phi_f
    plant.apply(rest.u)
    assert plant.parameters.phi_f == pytest.approx(1.2 * PAPER_POINT_DERIVED.phi_f)


@pytest.fixture(scope="module")
def identified() -> dict[str, tuple[float, float, float]]:
    model = identify(PAPER_POINT_DERIVED).model
    return {n: (e.k, e.a, e.th) for n, e in model.items()}


# Factor within which the identified static gain (PSE row) or ramp rate (LOAD, SLEV
# rows) matches the paper's eq. 16-17, per element; g32 is the exception listed in
# the circuit page: the circuit's mass balance sends every t/h of ore through the sump.
GAIN_FACTOR = {"g11": 1.4, "g12": 4.5, "g13": 1.3, "g21": 2.3, "g22": 2.7, "g23": 1.2,
               "g31": 1.4, "g33": 1.2}  # fmt: skip


def test_identified_signs_are_the_papers(identified: dict[str, tuple[float, float, float]]) -> None:
    paper = paper_model()
    for name, (k, _a, _th) in identified.items():
        assert np.sign(k) == np.sign(paper[name].k), name


@pytest.mark.parametrize("name", sorted(GAIN_FACTOR))
def test_identified_gains_are_within_the_stated_factor(
    identified: dict[str, tuple[float, float, float]], name: str
) -> None:
    paper = paper_model()[name]
    k, a, _ = identified[name]
    ratio = (k / a) / (paper.k / paper.a)
    assert 1 / GAIN_FACTOR[name] <= ratio <= GAIN_FACTOR[name]


def test_identified_pse_row_time_constants_within_a_factor_of_three(
    identified: dict[str, tuple[float, float, float]],
) -> None:
    paper = paper_model()
    for name in ("g11", "g12", "g13"):
        ratio = identified[name][1] / paper[name].a
        assert 1 / 3 <= ratio <= 3, name
    # The MFS dead time is the feed conveyor's plus the analyser's, as in eq. 16.
    assert identified["g12"][2] == pytest.approx(paper["g12"].th, rel=0.3)


def test_integrating_rows_take_the_slope_of_the_first_hour() -> None:
    """A ramp that bends after the first hour (as the sump's, when the water comes
    back) is fitted by its first hour's slope; the PSE row uses the whole test."""
    from sim.identify import INTEGRATING_FIT_H, StepResponses, element_step, fit_model

    t = np.arange(0.0, 4.0 + 1e-9, 10 / 3600)
    bent = np.where(t <= 1.0, 2.0 * t, 2.0 + 1.0 * (t - 1.0))
    first_order = element_step(t, 0.3, 0.5, 0.05)
    r = np.empty((3, 3, len(t)))
    r[0] = first_order
    r[1:] = bent
    responses = StepResponses(t_h=t, r=r, noise_std=np.zeros(3))
    fitted = fit_model(responses)
    assert INTEGRATING_FIT_H == 1.0
    for name in ("g21", "g22", "g23", "g31", "g32", "g33"):
        assert fitted.model[name].k == pytest.approx(2.0, rel=1e-3), name
    assert fitted.model["g11"].k == pytest.approx(0.3, rel=1e-3)
    assert fitted.model["g11"].a == pytest.approx(0.5, rel=1e-3)
    # Over the whole test the same ramp averages the bent tail in.
    assert fit_model(responses, integrating_fit_h=4.0).model["g33"].k < 1.6
