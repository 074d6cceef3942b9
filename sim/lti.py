"""Discrete-time forms of a :class:`~sim.model.ModelMatrix`.

Two forms of the same exact ZOH discretisation:

* :class:`StateSpace`, one state per element output plus a shift register of past MV
  values long enough for the longest delay. The MPC builds its predictions from it
  and the closed-loop plant steps it; :meth:`StateSpace.to_control` hands it to
  python-control.
* :func:`simulate_elements`, a vectorised open-loop simulation (one ``lfilter`` per
  element) from an explicit initial condition, used for residuals over a window.

All signals are deviations from the operating point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from sim.model import ModelMatrix

__all__ = ["ElementState", "StateSpace", "simulate_elements"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ElementState:
    """The state of every element at one instant: what a simulation needs to continue.

    Attributes
    ----------
    outputs : (n_cv, n_mv) array
        Each element's output contribution ``y_ij[n]`` (CV units, deviation).
    past_inputs : (n_mv, n_hist) array
        ``past_inputs[j, m] = u_j[n - 1 - m]`` (MV units, deviation).
    """

    outputs: FloatArray
    past_inputs: FloatArray

    @classmethod
    def zeros(cls, model: ModelMatrix) -> ElementState:
        n_cv, n_mv = model.shape
        return cls(np.zeros((n_cv, n_mv)), np.zeros((n_mv, history_length(model))))


def history_length(model: ModelMatrix) -> int:
    """Number of past MV samples an element needs: ``max(d) + 1``."""
    return max(e.d for row in model.discretised() for e in row) + 1


class StateSpace:
    """State-space realisation ``x[n+1] = A x[n] + B u[n]``, ``y[n] = C x[n]``.

    State layout: the ``n_cv * n_mv`` element outputs (row-major, ``g11, g12, ...``),
    then for each MV ``j`` its past values ``u_j[n-1], ..., u_j[n-n_hist]``.
    There is no direct feedthrough: every element has at least one sample of lag.
    """

    def __init__(self, model: ModelMatrix) -> None:
        self.model = model
        n_cv, n_mv = model.shape
        self.n_hist = history_length(model)
        n_el = n_cv * n_mv
        n = n_el + n_mv * self.n_hist
        A = np.zeros((n, n))
        B = np.zeros((n, n_mv))
        C = np.zeros((n_cv, n))
        for i, row in enumerate(model.discretised()):
            for j, el in enumerate(row):
                s = i * n_mv + j
                A[s, s] = el.p
                C[i, s] = 1.0
                # u[n-d] and u[n-d-1]: index -1 means "the current input" u[n].
                for coef, lag in ((el.b1, el.d), (el.b2, el.d + 1)):
                    if lag == 0:
                        B[s, j] += coef
                    else:
                        A[s, self.hist_index(j, lag - 1)] += coef
        for j in range(n_mv):
            B[self.hist_index(j, 0), j] = 1.0
            for m in range(1, self.n_hist):
                A[self.hist_index(j, m), self.hist_index(j, m - 1)] = 1.0
        self.A, self.B, self.C = A, B, C
        self.n_states = n

    def hist_index(self, mv: int, m: int) -> int:
        """State index holding ``u_mv[n - 1 - m]``."""
        n_cv, n_mv = self.model.shape
        return n_cv * n_mv + mv * self.n_hist + m

    def state_from(self, state: ElementState) -> FloatArray:
        """Pack an :class:`ElementState` into a state vector."""
        n_cv, n_mv = self.model.shape
        x = np.zeros(self.n_states)
        x[: n_cv * n_mv] = state.outputs.reshape(-1)
        hist = np.zeros((n_mv, self.n_hist))
        m = min(self.n_hist, state.past_inputs.shape[1])
        hist[:, :m] = state.past_inputs[:, :m]
        x[n_cv * n_mv :] = hist.reshape(-1)
        return x

    def element_state(self, x: FloatArray) -> ElementState:
        """Unpack a state vector into an :class:`ElementState`."""
        n_cv, n_mv = self.model.shape
        return ElementState(
            x[: n_cv * n_mv].reshape(n_cv, n_mv).copy(),
            x[n_cv * n_mv :].reshape(n_mv, self.n_hist).copy(),
        )

    def to_control(self):  # type: ignore[no-untyped-def]
        """The realisation as a python-control discrete ``StateSpace`` (dt in hours)."""
        import control

        n_cv, n_mv = self.model.shape
        return control.ss(
            self.A,
            self.B,
            self.C,
            np.zeros((n_cv, n_mv)),
            dt=self.model.sample_time_h,
            inputs=list(self.model.mv_names),
            outputs=list(self.model.cv_names),
        )


def simulate_elements(
    model: ModelMatrix, u: FloatArray, initial: ElementState | None = None
) -> FloatArray:
    """Open-loop response of every element to an MV sequence.

    Parameters
    ----------
    model : ModelMatrix
        The model to simulate.
    u : (N, n_mv) array
        MV deviations ``u[0..N-1]`` (MV units).
    initial : ElementState, optional
        Element outputs at sample 0 and the inputs before it; zeros if omitted.

    Returns
    -------
    (N, n_cv, n_mv) array
        ``y_ij[n]`` for ``n = 0..N-1`` (CV units); sum over the last axis for the CVs.
    """
    u = np.asarray(u, dtype=float)
    n_cv, n_mv = model.shape
    if u.ndim != 2 or u.shape[1] != n_mv:
        raise ValueError(f"u must have shape (N, {n_mv}), got {u.shape}")
    initial = initial or ElementState.zeros(model)
    N = u.shape[0]
    out = np.empty((N, n_cv, n_mv))
    if N == 0:
        return out
    n_past = initial.past_inputs.shape[1]
    for i, row in enumerate(model.discretised()):
        for j, el in enumerate(row):
            need = el.d + 1
            past = np.zeros(need)  # oldest first: u[-need], ..., u[-1]
            m = min(need, n_past)
            past[need - m :] = initial.past_inputs[j, :m][::-1]
            u_ext = np.concatenate([past, u[:, j]])  # u_ext[n + need] = u[n]
            # v[n] = b1 u[n-d] + b2 u[n-d-1] for n = 0..N-2, so y[n+1] = p y[n] + v[n].
            n = np.arange(N - 1)
            v = el.b1 * u_ext[n - el.d + need] + el.b2 * u_ext[n - el.d - 1 + need]
            y0 = initial.outputs[i, j]
            out[0, i, j] = y0
            if N > 1:
                out[1:, i, j] = signal.lfilter([1.0], [1.0, -el.p], v, zi=[el.p * y0])[0]
    return out
