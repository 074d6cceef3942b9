"""Exact ZOH discretisation with fractional delays.

Reference: the continuous step response of ``k/(s+a) exp(-th s)``,

    y(t) = (k/a) (1 - exp(-a (t - th)))   for t >= th,   0 before,

sampled at ``t = nT``. Timing convention: the input ``u[n]`` is held on
``[nT, (n+1)T)`` and ``y[n]`` is the output at ``t = nT``; a unit step applied from
``n = 0`` is therefore exactly the continuous unit step from ``t = 0``, and a
zero-order-hold discretisation must reproduce ``y(nT)`` to rounding error.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from sim.lti import (
    ElementState,
    StateSpace,
    element_response,
    history_length,
    simulate_elements,
)
from sim.model import SAMPLE_TIME_H, Element, ModelMatrix, element_index, paper_model

T = SAMPLE_TIME_H
N = 2000  # 5.6 h: covers every transient of the paper's model several times over
REL_TOL = 1e-9  # max |error| <= REL_TOL * max |y| (the brief's bound)


def closed_form(el: Element, t: np.ndarray) -> np.ndarray:
    """Continuous step response of ``k/(s+a) exp(-th s)`` at times ``t`` (h)."""
    s = np.maximum(t - el.th, 0.0)
    # -expm1 keeps full precision on the near-integrators (a t ~ 1e-6).
    y = el.k * s if el.a == 0.0 else -(el.k / el.a) * np.expm1(-el.a * s)
    return np.where(t >= el.th, y, 0.0)


def _paper_cases() -> list:
    return [pytest.param(name, el, id=name) for name, el in paper_model().items()]


# (position in the model, element): the paper's nine, the g11-multi plant element and
# extra fractional / whole / zero delays on fast poles, near-integrators and an integrator.
CASES = [
    *_paper_cases(),
    pytest.param("g11", Element(-2.4e-4 * 1.2, 0.5882 * 0.8, 0.0111 * 1.1), id="g11-multi"),
    pytest.param("g11", Element(-2.4e-4, 0.5882, 0.5 * T), id="g11-delay-0.5T"),
    pytest.param("g11", Element(-2.4e-4, 0.5882, 0.999 * T), id="g11-delay-0.999T"),
    pytest.param("g12", Element(-5.99e-4, 1.353, 7.3 * T), id="g12-delay-7.3T"),
    pytest.param("g13", Element(1.45e-3, 2.216, 3.0 * T), id="g13-delay-whole-3T"),
    pytest.param("g21", Element(7.15e-4, 1e-6, 2.75 * T), id="g21-near-integrator-delay-2.75T"),
    pytest.param("g33", Element(0.774, 0.0, 0.4 * T), id="g33-pure-integrator-delay-0.4T"),
    pytest.param("g31", Element(-0.60, 5.0, 0.0), id="g31-fast-pole-no-delay"),
]


def _model_with(position: str, el: Element) -> ModelMatrix:
    model = paper_model()
    return model if model[position] == el else model.with_element(position, el)


def _unit_step_on(j: int, n_mv: int = 3) -> np.ndarray:
    u = np.zeros((N, n_mv))
    u[:, j] = 1.0
    return u


def _assert_matches(actual: np.ndarray, reference: np.ndarray, what: str) -> None:
    scale = np.max(np.abs(reference))
    assert scale > 0.0
    err = np.max(np.abs(actual - reference))
    assert err <= REL_TOL * scale, f"{what}: max error {err:.3e} > {REL_TOL:g} * {scale:.3e}"


def test_g11_multi_delay_is_fractional() -> None:
    """The g11-multi case really exercises a fractional delay (4.396 samples)."""
    th = 0.0111 * 1.1
    assert th / T == pytest.approx(4.3956, abs=1e-4)
    d = Element(-2.88e-4, 0.47056, th).discretise(T)
    assert d.d == 4
    assert d.b1 != 0.0 and d.b2 != 0.0


@pytest.mark.parametrize(("position", "el"), CASES)
def test_simulate_elements_step_matches_closed_form(position: str, el: Element) -> None:
    model = _model_with(position, el)
    i, j = element_index(position)
    t = np.arange(N) * T
    y = simulate_elements(model, _unit_step_on(j))
    _assert_matches(y[:, i, j], closed_form(el, t), f"simulate_elements {position}")
    # The output at t = 0 and at every sample before the delay has elapsed is exactly 0.
    assert np.all(y[t < el.th, i, j] == 0.0) and y[0, i, j] == 0.0


@pytest.mark.parametrize(("position", "el"), CASES)
def test_state_space_step_matches_closed_form(position: str, el: Element) -> None:
    model = _model_with(position, el)
    i, j = element_index(position)
    ss = StateSpace(model)
    u = _unit_step_on(j)
    x = np.zeros(ss.n_states)
    y = np.empty(N)
    for n in range(N):
        y[n] = (ss.C @ x)[i]  # y[n] at t = nT, before u[n] acts
        x = ss.A @ x + ss.B @ u[n]
    _assert_matches(y, closed_form(el, np.arange(N) * T), f"StateSpace {position}")


@pytest.mark.parametrize(("position", "el"), CASES)
def test_python_control_discrete_response_matches_closed_form(position: str, el: Element) -> None:
    model = _model_with(position, el)
    i, j = element_index(position)
    sysd = StateSpace(model).to_control()
    assert sysd.dt == pytest.approx(T)
    t = np.arange(N) * T
    resp = control.forced_response(sysd, timepts=t, inputs=_unit_step_on(j).T)
    y = np.asarray(resp.outputs)[i]
    _assert_matches(y, closed_form(el, t), f"control.forced_response (discrete) {position}")


def _continuous_undelayed_at_shifted_times(el: Element) -> np.ndarray:
    """python-control's continuous step response of ``k/(s+a)`` at ``nT - th`` (0 if < 0).

    ``forced_response`` needs equally spaced times that start where the initial state
    is given, and the shifted grid ``nT - th`` starts at ``t0 = ceil(th/T) T - th``,
    generally not 0. So: integrate from 0 to ``t0`` (two points), then from ``t0`` on
    the uniform grid with that state. The transfer function is converted to state
    space first so that its states (and initial state) are well defined. For a
    constant input python-control integrates exactly (matrix exponential), so the
    brief's 1e-9 bound needs no loosening.
    """
    sys = control.ss(control.tf(el.k, [1.0, el.a]))
    n0 = math.ceil(el.th / T - 1e-12)  # first sample with nT >= th
    t0 = n0 * T - el.th
    if t0 > 1e-15:
        first = control.forced_response(
            sys, timepts=[0.0, t0], inputs=[1.0, 1.0], return_states=True
        )
        x0 = np.asarray(first.states)[:, -1]
    else:
        t0, x0 = 0.0, np.zeros(sys.nstates)
    tp = t0 + np.arange(N - n0) * T
    rest = control.forced_response(
        sys, timepts=tp, inputs=np.ones(N - n0), initial_state=x0, return_states=True
    )
    return np.concatenate([np.zeros(n0), np.asarray(rest.outputs).reshape(-1)])


@pytest.mark.parametrize(("position", "el"), CASES)
def test_agrees_with_python_control_continuous_response(position: str, el: Element) -> None:
    model = _model_with(position, el)
    i, j = element_index(position)
    y_cont = _continuous_undelayed_at_shifted_times(el)
    # The reference itself agrees with the closed form (guards the two-stage construction).
    _assert_matches(
        y_cont, closed_form(el, np.arange(N) * T), f"python-control continuous {position}"
    )
    y = simulate_elements(model, _unit_step_on(j))[:, i, j]
    _assert_matches(y, y_cont, f"simulate_elements vs python-control continuous {position}")


@pytest.mark.parametrize(
    ("k", "a", "th"),
    [
        pytest.param(7.15e-4, 1e-6, 0.0, id="near-integrator-no-delay"),
        pytest.param(-0.60, 1e-6, 0.3 * T, id="near-integrator-delay-0.3T"),
    ],
)
def test_near_integrator_coefficients_keep_full_precision(k: float, a: float, th: float) -> None:
    """b1, b2 against their Taylor series in a: catches 1 - exp(x) instead of expm1."""
    d = Element(k, a, th).discretise(T)
    tau = th - d.d * T

    def series(x: float) -> float:  # (1 - exp(-a x)) / a to O(a^3 x^4)
        return x * (1 - a * x / 2 + (a * x) ** 2 / 6)

    b1 = k * series(T - tau)
    b2 = k * math.exp(-a * (T - tau)) * series(tau)
    assert d.b1 == pytest.approx(b1, rel=1e-14, abs=0.0)
    assert d.b2 == pytest.approx(b2, rel=1e-14, abs=1e-300)
    assert d.p == pytest.approx(math.exp(-a * T), rel=1e-15)


def _models_for_restart() -> list:
    base = paper_model()
    return [
        pytest.param(base, id="paper"),
        pytest.param(
            base.with_element("g11", Element(-2.88e-4, 0.47056, 0.01221)), id="g11-multi-plant"
        ),
        pytest.param(
            base.with_elements(
                {"g21": Element(7.15e-4, 1e-6, 2.75 * T), "g33": Element(0.774, 0.0, 0.4 * T)}
            ),
            id="delayed-integrators",
        ),
    ]


@pytest.mark.parametrize("model", _models_for_restart())
@pytest.mark.parametrize("extra_history", [0, 7], ids=["exact-history", "longer-history"])
def test_restart_from_mid_transient_state(model: ModelMatrix, extra_history: int) -> None:
    rng = np.random.default_rng(20240611)
    n_split, n_total = 100, 400
    u = rng.normal(size=(n_total, 3)) * np.array([10.0, 5.0, 20.0])
    full = simulate_elements(model, u)
    n_hist = history_length(model) + extra_history
    past = np.array([[u[n_split - 1 - m, j] for m in range(n_hist)] for j in range(3)])
    state = ElementState(outputs=full[n_split].copy(), past_inputs=past)
    cont = simulate_elements(model, u[n_split:], state)
    scale = np.max(np.abs(full))
    assert np.max(np.abs(cont - full[n_split:])) <= 1e-12 * scale
    # The same state reached by stepping the StateSpace continues identically too.
    ss = StateSpace(model)
    x = np.zeros(ss.n_states)
    for n in range(n_split):
        x = ss.A @ x + ss.B @ u[n]
    cont_ss = simulate_elements(model, u[n_split:], ss.element_state(x))
    assert np.max(np.abs(cont_ss - full[n_split:])) <= 1e-12 * scale


@pytest.mark.parametrize("model", _models_for_restart())
def test_state_space_stepping_equals_simulate_elements(model: ModelMatrix) -> None:
    rng = np.random.default_rng(7)
    n_total = 600
    u = rng.normal(size=(n_total, 3)) * np.array([10.0, 5.0, 20.0])
    # Start from a non-trivial state: random element outputs and a random input history.
    n_hist = history_length(model)
    initial = ElementState(
        outputs=rng.normal(size=(3, 3)) * 1e-2, past_inputs=rng.normal(size=(3, n_hist)) * 10.0
    )
    ref = simulate_elements(model, u, initial)
    ss = StateSpace(model)
    x = ss.state_from(initial)
    outs = np.empty((n_total, 3, 3))
    ys = np.empty((n_total, 3))
    for n in range(n_total):
        outs[n] = ss.element_state(x).outputs
        ys[n] = ss.C @ x
        x = ss.A @ x + ss.B @ u[n]
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(outs - ref)) <= 1e-12 * scale
    assert np.max(np.abs(ys - ref.sum(axis=2))) <= 1e-12 * scale
    # python-control's simulation of the exported realisation agrees as well.
    resp = control.forced_response(
        ss.to_control(),
        timepts=np.arange(n_total) * T,
        inputs=u.T,
        initial_state=ss.state_from(initial),
    )
    assert np.max(np.abs(np.asarray(resp.outputs).T - ref.sum(axis=2))) <= 1e-12 * scale


# --- element_response: one element from a given state, with its derivatives ------------


@pytest.mark.parametrize("th", [0.0, 0.0111, 0.01221, 0.0639, 3 * T])
def test_element_response_is_the_exact_simulation(th):
    rng = np.random.default_rng(7)
    el = Element(-2.4e-4, 0.5882, th)
    model = paper_model().with_element("g11", el)
    u = np.cumsum(rng.normal(size=(600, 3)), axis=0)
    past = rng.normal(size=(3, 30))
    state = ElementState(rng.normal(size=(3, 3)) * 1e-3, past)
    ref = simulate_elements(model, u, state)[:, 0, 0]
    y, _ = element_response(el.k, el.a, el.th, u[:, 0], state.outputs[0, 0], past[0], T)
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-12 * np.max(np.abs(ref)))


@pytest.mark.parametrize(("a", "th"), [(0.5882, 0.01221), (2.216, 0.0639), (1e-6, 0.0)])
def test_element_response_derivatives_match_finite_differences(a, th):
    rng = np.random.default_rng(3)
    u, past = np.cumsum(rng.normal(size=800)), rng.normal(size=30)
    base = {"k": -2.4e-4, "a": a, "th": th}

    def resp(**changes: float) -> np.ndarray:
        return element_response(**{**base, **changes}, u=u, y_init=1e-4, past=past, T=T)[0]

    _, D = element_response(**base, u=u, y_init=1e-4, past=past, T=T, derivs=("k", "a", "th"))
    h_k, h_a, h_th = 1e-9, 1e-6 * max(a, 1.0), 1e-9
    fds = [
        (resp(k=base["k"] + h_k) - resp(k=base["k"] - h_k)) / (2 * h_k),
        (resp(a=a + h_a) - resp(a=a - h_a)) / (2 * h_a),
        (resp(th=th + h_th) - resp()) / h_th,  # one-sided: stays inside the sample interval
    ]
    for col, fd in enumerate(fds):
        np.testing.assert_allclose(D[:, col], fd, rtol=1e-4, atol=1e-5 * np.max(np.abs(fd)))


def test_element_response_is_continuous_across_whole_sample_delays():
    u = np.ones(200)
    ys = [element_response(1.0, 0.5, th, u, 0.0, np.zeros(0), T)[0] for th in
          (4 * T - 1e-12, 4 * T, 4 * T + 1e-12)]  # fmt: skip
    assert np.max(np.abs(ys[0] - ys[2])) < 1e-9 * np.max(np.abs(ys[1]))
