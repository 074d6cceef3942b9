"""The simulated plant: a (perturbed) model matrix plus noise and disturbances.

The plant keeps its true noise-free output separately from what it reports, so a
study can judge CV bounds on the noise-free signal while the
controller and the monitor see only the measurement. A study hands it the noise and
disturbances of a fixed run; the live simulator appends them chunk by chunk
(:meth:`LinearPlant.extend`) and runs for as long as it is asked to.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from sim.lti import StateSpace, history_length
from sim.model import ModelMatrix
from sim.operating_point import OperatingPoint

__all__ = ["LinearPlant", "SignalTape"]

FloatArray = NDArray[np.float64]


class SignalTape:
    """The measurement noise and output disturbance of the samples a plant has ahead.

    A study hands a plant the rows of a whole run; the live simulator appends them chunk
    by chunk (:meth:`extend`), and the rows of samples already passed are dropped, so
    memory stays bounded on an indefinite run. Both plants keep theirs here.

    Parameters
    ----------
    noise : (N, n_cv) array
        White measurement noise added to sample ``n`` (CV units).
    disturbance : (N, n_cv) array
        Unmeasured output disturbance at sample ``n`` (CV units).
    """

    def __init__(self, noise: FloatArray, disturbance: FloatArray) -> None:
        if noise.shape != disturbance.shape:
            raise ValueError("noise and disturbance must have the same shape (N, n_cv)")
        self.noise = noise
        self.disturbance = disturbance
        self.first = 0  # sample index of row 0

    @property
    def end(self) -> int:
        """Samples held, counted from sample 0."""
        return self.first + int(self.noise.shape[0])

    def extend(self, noise: FloatArray, disturbance: FloatArray, now: int) -> None:
        """Append the rows of the samples after :attr:`end`, dropping those before ``now``."""
        if noise.shape != disturbance.shape or noise.shape[1:] != self.noise.shape[1:]:
            raise ValueError("noise and disturbance chunks must both be (k, n_cv)")
        keep = now - self.first
        self.noise = np.concatenate([self.noise[keep:], noise])
        self.disturbance = np.concatenate([self.disturbance[keep:], disturbance])
        self.first = now

    def noise_at(self, n: int) -> FloatArray:
        """The measurement noise of sample ``n`` (CV units)."""
        return self.noise[n - self.first]

    def disturbance_at(self, n: int) -> FloatArray:
        """The output disturbance at sample ``n`` (CV units)."""
        return self.disturbance[n - self.first]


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
    changes : ``(n, model)`` pairs in time order
        The plant becomes ``model`` for the steps from sample ``n`` on (a mismatch that
        appears during the run); the state (element outputs and past MVs) carries
        over, since every realisation shares one state layout.
    """

    def __init__(
        self,
        model: ModelMatrix,
        operating_point: OperatingPoint,
        noise: FloatArray,
        disturbance: FloatArray,
        changes: Sequence[tuple[int, ModelMatrix]] = (),
    ) -> None:
        self.tape = SignalTape(noise, disturbance)
        self.model = model
        self.op = operating_point
        n_hist = max(history_length(m) for m in [model, *(m for _, m in changes)])
        self.ss = StateSpace(model, n_hist)
        self._later = [(n, StateSpace(m, n_hist)) for n, m in sorted(changes, key=lambda c: c[0])]
        self.x = np.zeros(self.ss.n_states)
        self.n = 0

    @property
    def n_samples(self) -> int:
        """Samples the plant holds noise and disturbances for (counted from sample 0)."""
        return self.tape.end

    def extend(self, noise: FloatArray, disturbance: FloatArray) -> None:
        """Append the noise and disturbance of the samples after :attr:`n_samples`."""
        self.tape.extend(noise, disturbance, self.n)

    def true_output(self) -> FloatArray:
        """Noise-free output at the current sample (absolute, CV units)."""
        return self.op.y0 + self.ss.C @ self.x + self.tape.disturbance_at(self.n)

    def current_noise(self) -> FloatArray:
        """The measurement noise of the current sample (CV units)."""
        return self.tape.noise_at(self.n)

    def measure(self) -> FloatArray:
        """The measurement at the current sample: true output plus white noise."""
        return self.true_output() + self.current_noise()

    def apply(self, u: FloatArray) -> None:
        """Hold the absolute MVs ``u`` for one sample and advance."""
        while self._later and self._later[0][0] <= self.n:
            self.ss = self._later.pop(0)[1]
            self.model = self.ss.model
        self.x = self.ss.A @ self.x + self.ss.B @ (np.asarray(u, float) - self.op.u0)
        self.n += 1
