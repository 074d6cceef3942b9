"""The simulated plant: a (perturbed) model matrix plus noise and disturbances.

The plant keeps its true noise-free output separately from what it reports, so a
study can judge CV bounds on the noise-free signal (SPEC section 2) while the
controller and the monitor see only the measurement.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.lti import StateSpace
from sim.model import ModelMatrix
from sim.operating_point import OperatingPoint

__all__ = ["LinearPlant"]

FloatArray = NDArray[np.float64]


class LinearPlant:
    """A linear plant stepped one sample at a time, starting at the operating point.

    Parameters
    ----------
    model : ModelMatrix
        The true plant (the controller's model with the scenario's mismatches).
    operating_point : OperatingPoint
        Where the plant sits at rest; signals are absolute, in model units.
    noise : (N, n_cv) array
        White measurement noise added to sample ``n`` (CV units).
    disturbance : (N, n_cv) array
        Unmeasured output disturbance at sample ``n`` (CV units); part of the true output.
    """

    def __init__(
        self,
        model: ModelMatrix,
        operating_point: OperatingPoint,
        noise: FloatArray,
        disturbance: FloatArray,
    ) -> None:
        if noise.shape != disturbance.shape:
            raise ValueError("noise and disturbance must have the same shape (N, n_cv)")
        self.model = model
        self.op = operating_point
        self.ss = StateSpace(model)
        self.noise = noise
        self.disturbance = disturbance
        self.x = np.zeros(self.ss.n_states)
        self.n = 0

    @property
    def n_samples(self) -> int:
        return int(self.noise.shape[0])

    def true_output(self) -> FloatArray:
        """Noise-free output at the current sample (absolute, CV units)."""
        return self.op.y0 + self.ss.C @ self.x + self.disturbance[self.n]

    def measure(self) -> FloatArray:
        """The measurement at the current sample: true output plus white noise."""
        return self.true_output() + self.noise[self.n]

    def apply(self, u: FloatArray) -> None:
        """Hold the absolute MVs ``u`` for one sample and advance."""
        self.x = self.ss.A @ self.x + self.ss.B @ (np.asarray(u, float) - self.op.u0)
        self.n += 1
