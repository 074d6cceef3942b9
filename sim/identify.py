"""Step tests on the circuit and a fit of the paper's 3x3 model structure.

The tests are open loop, from the circuit at rest at the operating point: each MV in
turn is stepped up and, in a separate run, down by the same amount and held for
:data:`TEST_DURATION_H`, the others at rest. Half the difference of the two runs per
unit step is the step response of the circuit's local linear model (the even,
quadratic part of the nonlinearity cancels). Each element is then fitted by least
squares in the paper's form: ``k / (s + a) exp(-th s)`` on the PSE row, over the
whole test, and the near-integrator ``k / (s + 1e-6) exp(-th s)`` on the LOAD and SLEV
rows (the paper's eq. 16-17, with a dead time on every element) over the test's first
:data:`INTEGRATING_FIT_H` only (a variant: the circuit's ramps bend as the mill
regulates itself and the sump's water comes back through the cyclone, and the fit
takes the slope of the time scale the MPC and the monitor's windows act on).

With measurement noise the standard errors are the least-squares ones (noise-level
from the residuals); noise-free, they measure only how far the circuit's response is
from the fitted structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from sim.circuit import CircuitParameters
from sim.circuit_plant import CircuitPlant, rest_point
from sim.model import ELEMENT_NAMES, SAMPLE_TIME_H, Element, ModelMatrix, paper_model
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint

__all__ = [
    "INTEGRATING_FIT_H",
    "STEP_SIZES",
    "TEST_DURATION_H",
    "Identified",
    "StepResponses",
    "fit_model",
    "identify",
    "step_responses",
]

FloatArray = NDArray[np.float64]

MAX_DELAY_H = 0.1
"""Upper bound of a fitted dead time, h (36 samples; the paper's largest is 0.064 h).
A longer fitted delay would stand for a lag or an inverse response, and makes the MPC's
prediction model grow with it."""
TEST_DURATION_H = 4.0
"""Length of each step test, h (over twice the slowest PSE-row time constant)."""
STEP_SIZES = np.array([2.0, 1.0, 2.0])
"""Step per MV (CFF m3/h, MFS t/h, SFW m3/h): about 1% of the nominal flows."""
INTEGRATING_FIT_H = 1.0
"""Part of each step test the LOAD and SLEV rows are fitted over, h: the first hour,
within the MPC's 2.2 h prediction horizon. Fitted over the whole 4 h instead, the
ramps' average slope is that of the bent tail (g33 0.65 against 0.87, g22 1.6e-3
against 2.8e-3), and the monitor flags the model on most nominal windows."""
NEAR_INTEGRATOR = 1e-6
"""The pole of the LOAD and SLEV rows, 1/h, as in the paper's eq. 17."""


@dataclass(frozen=True)
class StepResponses:
    """Unit step responses, ``r[i, j, n]`` of CV ``i`` to MV ``j`` at ``t_h[n]``."""

    t_h: FloatArray
    r: FloatArray
    noise_std: FloatArray


def _run(
    params: CircuitParameters,
    op: OperatingPoint,
    u: FloatArray,
    n: int,
    noise: FloatArray,
) -> FloatArray:
    zeros = np.zeros_like(noise)
    plant = CircuitPlant(params, op, noise, zeros)
    y = np.empty((n, 3))
    for m in range(n):
        y[m] = plant.measure()
        plant.apply(u)
    return y


def step_responses(
    params: CircuitParameters,
    op: OperatingPoint = PAPER_OPERATING_POINT,
    *,
    noise_std: FloatArray | None = None,
    rng: np.random.Generator | None = None,
    duration_h: float = TEST_DURATION_H,
    sample_time_h: float = SAMPLE_TIME_H,
) -> StepResponses:
    """Run the six open-loop step tests (each MV up, then down) on the circuit."""
    n = round(duration_h / sample_time_h) + 1
    std = np.zeros(3) if noise_std is None else np.asarray(noise_std, dtype=float)
    if np.any(std > 0) and rng is None:
        raise ValueError("step tests with noise need an explicit generator")
    rest = rest_point(params, op)
    u_rest = rest.u
    r = np.empty((3, 3, n))
    for j in range(3):
        runs = []
        for sign in (1.0, -1.0):
            u = u_rest.copy()
            u[j] += sign * STEP_SIZES[j]
            noise = np.zeros((n, 3)) if rng is None else rng.normal(size=(n, 3)) * std
            runs.append(_run(params, op, u, n, noise))
        r[:, j, :] = ((runs[0] - runs[1]) / (2.0 * STEP_SIZES[j])).T
    t_h: FloatArray = np.arange(n, dtype=np.float64) * sample_time_h
    return StepResponses(t_h=t_h, r=r, noise_std=std)


def element_step(t_h: FloatArray, k: float, a: float, th: float) -> FloatArray:
    """Unit step response of ``k / (s + a) exp(-th s)`` at ``t_h`` (step at 0)."""
    after = np.clip(t_h - th, 0.0, None)
    out: FloatArray = -(k / a) * np.expm1(-a * after)
    return out


@dataclass(frozen=True)
class Identified:
    """The fitted model with each parameter's standard error (same units)."""

    model: ModelMatrix
    se: dict[str, dict[str, float]]
    rms: dict[str, float]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: ``elements`` (with ``se`` and fit ``rms``) and ``paper``."""
        elements = {}
        for name, e in self.model.items():
            elements[name] = {**e.as_dict(), "se": self.se[name], "rms": self.rms[name]}
        return {
            "sample_time_h": self.model.sample_time_h,
            "cv": list(self.model.cv_names),
            "mv": list(self.model.mv_names),
            "elements": elements,
            "paper": {n: e.as_dict() for n, e in paper_model().items()},
            "test": {
                "kind": "open loop, each MV stepped up and down from rest",
                "duration_h": TEST_DURATION_H,
                "integrating_fit_h": INTEGRATING_FIT_H,
                "step_sizes": dict(zip(self.model.mv_names, STEP_SIZES.tolist(), strict=True)),
            },
        }


def _fit_element(
    t: FloatArray, y: FloatArray, integrating: bool
) -> tuple[Element, dict[str, float], float]:
    late = t[-1] / 2
    slope = (y[-1] - y[np.searchsorted(t, late)]) / (t[-1] - late)
    if integrating:
        th0 = max(float(t[-1] - y[-1] / slope), 0.0) if slope else 0.0

        def model(z: FloatArray) -> FloatArray:
            return element_step(t, z[0], NEAR_INTEGRATOR, z[1])

        z0 = np.array([slope or 1e-6, min(th0, MAX_DELAY_H)])
        lower, upper = np.array([-np.inf, 0.0]), np.array([np.inf, MAX_DELAY_H])
    else:
        gain = float(y[-1]) or 1e-6
        a0 = 1.0

        def model(z: FloatArray) -> FloatArray:
            return element_step(t, z[0], z[1], z[2])

        z0 = np.array([gain * a0, a0, 0.01])
        lower, upper = np.array([-np.inf, 1e-3, 0.0]), np.array([np.inf, 100.0, MAX_DELAY_H])
    scale = float(np.max(np.abs(y))) or 1.0
    fit = least_squares(
        lambda z: (model(z) - y) / scale,
        z0,
        bounds=(lower, upper),
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
        gtol=1e-12,
    )
    resid = fit.fun * scale
    dof = max(len(y) - len(z0), 1)
    s2 = float(resid @ resid) / dof
    J = fit.jac * scale
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        se = np.full(len(z0), math.inf)
    rms = math.sqrt(float(resid @ resid) / len(y))
    if integrating:
        k, th = (float(v) for v in fit.x)
        return (
            Element(k, NEAR_INTEGRATOR, th),
            {"k": float(se[0]), "a": 0.0, "th": float(se[1])},
            rms,
        )
    k, a, th = (float(v) for v in fit.x)
    return Element(k, a, th), {"k": float(se[0]), "a": float(se[1]), "th": float(se[2])}, rms


def fit_model(responses: StepResponses, integrating_fit_h: float = INTEGRATING_FIT_H) -> Identified:
    """Fit every element of the paper's structure to the unit step responses (the LOAD
    and SLEV rows over their first ``integrating_fit_h`` hours)."""
    rows: list[list[Element]] = [[], [], []]
    se: dict[str, dict[str, float]] = {}
    rms: dict[str, float] = {}
    short = responses.t_h <= integrating_fit_h + 1e-9
    for name in ELEMENT_NAMES:
        i, j = int(name[1]) - 1, int(name[2]) - 1
        keep = short if i > 0 else np.ones_like(short)
        element, errors, misfit = _fit_element(
            responses.t_h[keep], responses.r[i, j][keep], integrating=i > 0
        )
        rows[i].append(element)
        se[name], rms[name] = errors, misfit
    model = ModelMatrix(elements=tuple(tuple(r) for r in rows))
    return Identified(model=model, se=se, rms=rms)


def identify(
    params: CircuitParameters,
    op: OperatingPoint = PAPER_OPERATING_POINT,
    *,
    noise_std: FloatArray | None = None,
    rng: np.random.Generator | None = None,
) -> Identified:
    """Step-test the circuit at ``op`` and fit the 3x3 model (noise-free by default)."""
    return fit_model(step_responses(params, op, noise_std=noise_std, rng=rng))
