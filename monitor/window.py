"""The analysis window: aligned MV, CV and set-point samples with the model in force.

A window is what every detector and updater receives (with the model, never the
scenario or its truth). It carries the controller model's state at its first sample,
so the open-loop residual ``e = y - yhat`` is right even when the window starts in
the middle of a transient.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from sim.closed_loop import Trajectory
from sim.lti import ElementState, simulate_elements
from sim.model import ModelMatrix
from sim.operating_point import OperatingPoint

__all__ = ["Window"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Window:
    """Aligned samples of one plant, in model units.

    Attributes
    ----------
    t_h : (N,) plant time of each sample, h.
    u : (N, n_mv) MVs applied over ``[t_n, t_n+1)`` (absolute).
    y : (N, n_cv) measured CVs at ``t_n`` (absolute).
    r : (N, n_cv) set-points in force at ``t_n`` (absolute).
    model : the controller's model in force over the window.
    initial_state : the model's element state at ``t_0`` (deviations).
    u0, y0 : the operating point the model's deviations are taken from.
    """

    t_h: FloatArray
    u: FloatArray
    y: FloatArray
    r: FloatArray
    model: ModelMatrix
    initial_state: ElementState
    u0: FloatArray
    y0: FloatArray

    def __post_init__(self) -> None:
        n = len(self.t_h)
        n_cv, n_mv = self.model.shape
        for name, arr, width in (("u", self.u, n_mv), ("y", self.y, n_cv), ("r", self.r, n_cv)):
            if arr.shape != (n, width):
                raise ValueError(f"window {name} must have shape ({n}, {width}), got {arr.shape}")

    @classmethod
    def from_trajectory(
        cls, trajectory: Trajectory, model: ModelMatrix, op: OperatingPoint
    ) -> Window:
        """A window over a whole closed-loop run that started at rest."""
        return cls(
            t_h=trajectory.t_h,
            u=trajectory.u,
            y=trajectory.y,
            r=trajectory.r,
            model=model,
            initial_state=ElementState.zeros(model),
            u0=op.u0,
            y0=op.y0,
        )

    @property
    def n_samples(self) -> int:
        return len(self.t_h)

    @property
    def sample_time_h(self) -> float:
        return self.model.sample_time_h

    @cached_property
    def du(self) -> FloatArray:
        """MV deviations from the operating point."""
        du: FloatArray = self.u - self.u0
        return du

    @cached_property
    def element_outputs(self) -> FloatArray:
        """(N, n_cv, n_mv) open-loop contribution of each model element (deviation)."""
        return simulate_elements(self.model, self.du, self.initial_state)

    @cached_property
    def yhat(self) -> FloatArray:
        """(N, n_cv) the model's open-loop output for the measured MVs (absolute)."""
        yhat: FloatArray = self.y0 + self.element_outputs.sum(axis=2)
        return yhat

    @cached_property
    def residuals(self) -> FloatArray:
        """(N, n_cv) ``e = y - yhat``: measured minus open-loop model output."""
        e: FloatArray = self.y - self.yhat
        return e

    def state_at(self, n: int) -> ElementState:
        """The model's element state at sample ``n`` of this window."""
        if not 0 <= n <= self.n_samples:
            raise IndexError(f"sample {n} outside the window (0..{self.n_samples})")
        n_hist = self.initial_state.past_inputs.shape[1]
        outputs = self.element_outputs[n] if n < self.n_samples else None
        if outputs is None:
            ext = simulate_elements(
                self.model, np.vstack([self.du, self.du[-1:]]), self.initial_state
            )
            outputs = ext[n]
        past = np.concatenate([self.du[:n][::-1].T, self.initial_state.past_inputs], axis=1)
        return ElementState(outputs.copy(), past[:, :n_hist].copy())

    def slice(self, start: int, stop: int | None = None) -> Window:
        """Samples ``start:stop`` as a window of their own, with the right initial state."""
        stop = self.n_samples if stop is None else stop
        if not 0 <= start < stop <= self.n_samples:
            raise IndexError(f"bad slice {start}:{stop} of a {self.n_samples}-sample window")
        return Window(
            t_h=self.t_h[start:stop],
            u=self.u[start:stop],
            y=self.y[start:stop],
            r=self.r[start:stop],
            model=self.model,
            initial_state=self.state_at(start),
            u0=self.u0,
            y0=self.y0,
        )
