"""The nonlinear milling circuit behind the linear plant's interface.

:class:`CircuitPlant` is stepped one 10 s sample at a time like
:class:`~sim.plant.LinearPlant`: the controller's MVs (CFF, MFS, SFW) are held over the
sample, MIW follows MFS at the paper's water/solids ratio and MFB is held. The
reported CVs are PSE (fraction), LOAD (fraction of the mill volume) and SLEV (m3),
plus the scenario's output disturbance and measurement noise, exactly as on the
linear plant.

Each sample is integrated by classical Runge-Kutta (order 4) in fixed sub-steps. At
the operating point the fastest mode is about -20 1/h, so a 10 s sample is 0.05 of a
time constant and two sub-steps keep the error per sample near 1e-9 of a state
(checked against a tight ``solve_ivp`` reference in ``tests/test_circuit_plant.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from sim.circuit import CircuitInputs, CircuitParameters, outputs, rhs
from sim.model import SAMPLE_TIME_H
from sim.operating_point import MFB_T_PER_H, MIW_PER_MFS, PAPER_OPERATING_POINT, OperatingPoint
from sim.plant import SignalTape

__all__ = ["CircuitPlant", "ParameterChange", "RestPoint", "rest_point"]

FloatArray = NDArray[np.float64]

SUBSTEPS = 2
"""Runge-Kutta sub-steps per sample."""


@dataclass(frozen=True)
class ParameterChange:
    """A circuit parameter moving from ``at_h`` on (h): a step to ``factor`` x nominal,
    or a drift of ``rate_per_h`` (fraction of nominal per hour) when that is non-zero."""

    at_h: float
    parameter: str
    factor: float = 1.0
    rate_per_h: float = 0.0

    def factor_at(self, t_h: float) -> float:
        """This change's multiplier at plant time ``t_h``."""
        if t_h < self.at_h - 1e-12:
            return 1.0
        if self.rate_per_h:
            return max(1.0 + self.rate_per_h * (t_h - self.at_h), 1e-3)
        return self.factor


def parameters_at(
    nominal: CircuitParameters, changes: Sequence[ParameterChange], t_h: float
) -> CircuitParameters:
    """``nominal`` with every change in force at ``t_h`` applied (factors multiply)."""
    factors: dict[str, float] = {}
    for c in changes:
        factors[c.parameter] = factors.get(c.parameter, 1.0) * c.factor_at(t_h)
    p = nominal
    for name, f in factors.items():
        if f != 1.0:
            p = p.scaled(name, f)
    return p


@dataclass(frozen=True)
class RestPoint:
    """The circuit at rest with its CVs at the operating point's values.

    ``u`` holds the MVs (CFF, MFS, SFW) that keep it there, ``x`` the states and ``y``
    the noise-free (PSE, LOAD, SLEV): the point a controller with integral action
    settles at.
    """

    x: FloatArray
    u: FloatArray
    y: FloatArray


def inputs(u: FloatArray, mfs_fed: float) -> CircuitInputs:
    """Circuit inputs from the controller's (CFF, MFS, SFW) and the ore reaching the
    mill (the feed conveyor delays MFS; MIW follows the ore that arrives)."""
    return CircuitInputs(
        MIW=MIW_PER_MFS * mfs_fed, MFS=mfs_fed, MFB=MFB_T_PER_H, SFW=float(u[2]), CFF=float(u[0])
    )


def rest_point(p: CircuitParameters, op: OperatingPoint = PAPER_OPERATING_POINT) -> RestPoint:
    """Solve the circuit's steady state with PSE, LOAD and SLEV at ``op.y0``.

    Eleven unknowns (eight states, three MVs) and eleven equations. Raises
    ``ValueError`` if no steady state is found near the operating point.
    """
    return _rest_point(p, tuple(float(v) for v in op.u0), tuple(float(v) for v in op.y0))


@lru_cache(maxsize=256)
def _rest_point(p: CircuitParameters, u0: tuple[float, ...], y0: tuple[float, ...]) -> RestPoint:
    scale = np.array(u0)
    guess = np.r_[8.53, 9.47, 3.54, 20.25, 6.75, 23.75, 6.25, 2.34, 1.0, 1.0, 1.0]

    def residual(z: FloatArray) -> FloatArray:
        u = z[8:] * scale
        held = inputs(u, float(u[1]))
        out = outputs(z[:8], held, p)
        cv = np.array([out["PSE"], out["LOAD"], out["SLEV"]]) - np.array(y0)
        return np.r_[rhs(z[:8], held, p), 100.0 * cv[:2], cv[2]]

    fit = least_squares(residual, guess, bounds=(1e-4, 5e3), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    if np.max(np.abs(fit.fun)) > 1e-7:
        raise ValueError(f"the circuit has no steady state at the operating point with {p}")
    u = fit.x[8:] * scale
    out = outputs(fit.x[:8], inputs(u, float(u[1])), p)
    return RestPoint(x=fit.x[:8], u=u, y=np.array([out["PSE"], out["LOAD"], out["SLEV"]]))


def rk4_sample(x: FloatArray, u: CircuitInputs, p: CircuitParameters, dt_h: float) -> FloatArray:
    """Advance ``x`` over ``dt_h`` hours with ``u`` held (classical RK4, sub-stepped)."""
    h = dt_h / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = rhs(x, u, p)
        k2 = rhs(x + 0.5 * h * k1, u, p)
        k3 = rhs(x + 0.5 * h * k2, u, p)
        k4 = rhs(x + h * k3, u, p)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


class CircuitPlant:
    """The milling circuit stepped one sample at a time, starting at rest.

    Parameters
    ----------
    nominal : CircuitParameters
        The circuit before any change.
    operating_point : OperatingPoint
        The controller's operating point; the plant starts at rest there (CFF solved).
    noise, disturbance : (N, n_cv) arrays
        Measurement noise and output disturbance per sample (CV units), as on
        :class:`~sim.plant.LinearPlant`.
    changes : parameter changes over time (the scenario's ``[[plant.change]]``).
    sample_time_h : the sample time T, h.
    """

    def __init__(
        self,
        nominal: CircuitParameters,
        operating_point: OperatingPoint,
        noise: FloatArray,
        disturbance: FloatArray,
        changes: Sequence[ParameterChange] = (),
        sample_time_h: float = SAMPLE_TIME_H,
    ) -> None:
        self.tape = SignalTape(noise, disturbance)
        self.nominal = nominal
        self.op = operating_point
        self.changes = tuple(changes)
        self.T = sample_time_h
        rest = rest_point(nominal, operating_point)
        self.x = rest.x.copy()
        self.n = 0
        mfs0 = float(rest.u[1])
        self._feed = [mfs0] * round(nominal.mfs_delay_h / sample_time_h)
        # PSE of samples n-d .. n; the analyser reports the oldest.
        self._pse = [float(rest.y[0])] * (round(nominal.pse_delay_h / sample_time_h) + 1)
        self._params = parameters_at(nominal, self.changes, 0.0)
        self._y = rest.y.copy()

    @property
    def n_samples(self) -> int:
        """Samples the plant holds noise and disturbances for (counted from sample 0)."""
        return self.tape.end

    def extend(self, noise: FloatArray, disturbance: FloatArray) -> None:
        """Append noise and disturbance for the samples after :attr:`n_samples`."""
        self.tape.extend(noise, disturbance, self.n)

    @property
    def parameters(self) -> CircuitParameters:
        """The circuit's parameters in force at the current sample."""
        return self._params

    def true_output(self) -> FloatArray:
        """Noise-free output at the current sample (absolute, CV units)."""
        return self._y + self.tape.disturbance_at(self.n)

    def current_noise(self) -> FloatArray:
        """The measurement noise of the current sample (CV units)."""
        return self.tape.noise_at(self.n)

    def measure(self) -> FloatArray:
        """The measurement at the current sample: true output plus white noise."""
        return self.true_output() + self.current_noise()

    def apply(self, u: FloatArray) -> None:
        """Hold the absolute MVs ``u`` (CFF, MFS, SFW) for one sample and advance."""
        u = np.asarray(u, dtype=float)
        if self._feed:
            self._feed.append(float(u[1]))
            fed = self._feed.pop(0)
        else:
            fed = float(u[1])
        p = self._params
        held = inputs(u, fed)
        try:
            x = rk4_sample(self.x, held, p, self.T)
            out = outputs(x, held, p)
        except (ArithmeticError, ValueError):  # the circuit left its physical range
            x = np.full_like(self.x, math.nan)
            out = {"PSE": math.nan, "LOAD": math.nan, "SLEV": math.nan}
        self._pse.append(out["PSE"])
        self._pse.pop(0)
        self.x = x
        self.n += 1
        self._y = np.array([self._pse[0], out["LOAD"], out["SLEV"]])
        if self.changes:
            self._params = parameters_at(self.nominal, self.changes, self.n * self.T)
