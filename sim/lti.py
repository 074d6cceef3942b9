"""Discrete-time forms of a :class:`~sim.model.ModelMatrix`.

Two forms of the same exact ZOH discretisation:

* :class:`StateSpace`, one state per element output plus a shift register of past MV
  values long enough for the longest delay. The MPC builds its predictions from it
  and the closed-loop plant steps it; :meth:`StateSpace.to_control` hands it to
  python-control.
* :func:`element_response`, one element's exact response from an explicit initial
  state (its output at sample 0 and the inputs before it, in the manner of
  python-control's ``forced_response(sys, T, U, X0)``) with its analytic derivatives
  by gain, pole and fractional delay: the one element simulator of the plant's
  residuals, the detector's sensitivities and the updaters' Jacobians.
* :func:`simulate_elements`, every element of a model through
  :func:`element_response`, used for residuals over a window.

All signals are deviations from the operating point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from sim.model import ModelMatrix

__all__ = [
    "ElementState",
    "StateSpace",
    "element_response",
    "element_response_and_delays",
    "element_responses_at_delays",
    "simulate_elements",
]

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
    ``n_hist`` lengthens the shift register (at least :func:`history_length`), so
    realisations of several models share one state layout (a plant that changes).
    """

    def __init__(self, model: ModelMatrix, n_hist: int | None = None) -> None:
        self.model = model
        n_cv, n_mv = model.shape
        self.n_hist = max(history_length(model), n_hist or 0)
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


@dataclass(frozen=True, init=False)
class _Forcing:
    """One element's forcing ``c1 u[n-d] + c2 u[n-d-1]`` (per unit gain) and the pieces
    its derivatives need, for delay ``th`` from the state ``past``."""

    p: float
    e_s: float
    dc1: float
    dc2: float
    um: FloatArray
    um1: FloatArray
    unit: FloatArray

    def __init__(
        self,
        a: float,
        th: float,
        u: FloatArray,
        past: FloatArray,
        T: float,
        shifted: dict[int, tuple[FloatArray, FloatArray]] | None = None,
    ) -> None:
        N = len(u)
        d = math.floor(th / T + 1e-12)
        tau = max(th - d * T, 0.0)
        s = T - tau
        if shifted is None or d not in shifted:
            hist = np.full(d + 1, past[-1] if len(past) else 0.0)
            m = min(d + 1, len(past))
            hist[d + 1 - m :] = past[:m][::-1]
            u_ext = np.concatenate([hist, u])  # u_ext[n + d + 1] = u[n]
            inputs = u_ext[1:N], u_ext[: N - 1]  # u[n-d], u[n-d-1] for n = 0..N-2
            if shifted is not None:  # shared by the forcings of one call
                shifted[d] = inputs
        else:
            inputs = shifted[d]
        um, um1 = inputs
        p = math.exp(-a * T)
        e_s = math.exp(-a * s)
        if a * T > 1e-6:
            c1 = -math.expm1(-a * s) / a
            c2 = -e_s * math.expm1(-a * tau) / a
            dc1 = (s * e_s - c1) / a
            dc2 = (T * p - s * e_s - c2) / a
        else:  # series in a: exact enough below a T = 1e-6 (near-integrators)
            c1, c2 = s - a * s * s / 2, tau - a * (T * T - s * s) / 2
            dc1, dc2 = -s * s / 2, -(T * T - s * s) / 2
        for name, value in (("p", p), ("e_s", e_s), ("dc1", dc1), ("dc2", dc2)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "um", um)
        object.__setattr__(self, "um1", um1)
        object.__setattr__(self, "unit", c1 * um + c2 * um1)


def element_responses_at_delays(
    k: float,
    a: float,
    delays: Sequence[float],
    u: FloatArray,
    y_init: float,
    past: FloatArray,
    T: float,
) -> FloatArray:
    """(len(delays), N) outputs of :func:`element_response` at each delay (h), in one
    ``lfilter`` (the pole is shared)."""
    return _responses(k, a, [_Forcing(a, th, u, past, T) for th in delays], len(u), y_init)


def _responses(k: float, a: float, forcings: list[_Forcing], N: int, y_init: float) -> FloatArray:
    """(len(forcings), N) outputs from ``y_init`` driven by each forcing (one ``lfilter``)."""
    out = np.empty((len(forcings), N))
    if N:
        out[:, 0] = y_init
    if N > 1:
        p = forcings[0].p
        F = np.vstack([f.unit for f in forcings]) * k
        zi = np.full((len(forcings), 1), p * y_init)
        out[:, 1:] = signal.lfilter([1.0], [1.0, -p], F, axis=1, zi=zi)[0]
    return out


def element_response(
    k: float,
    a: float,
    th: float,
    u: FloatArray,
    y_init: float,
    past: FloatArray,
    T: float,
    derivs: Sequence[str] = (),
    d_init: Sequence[float] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH response of ``k/(s+a) exp(-th s)`` from a given state, and its derivatives.

    ``y[n+1] = p y[n] + k (c1 u[n-d] + c2 u[n-d-1])`` with ``d = floor(th/T)`` and the
    fractional part of the delay in ``c1, c2``; the derivatives obey the same recursion
    driven by the forcing's derivative (one ``lfilter`` for all of them).

    Parameters
    ----------
    k, a, th : element parameters (CV unit/(MV unit h), 1/h, h).
    u : (N,) input deviations (MV units).
    y_init : the element's output at sample 0 (CV units).
    past : inputs before sample 0, ``past[m] = u[-1-m]``; older ones repeat the last
        (zeros when ``past`` is empty: at rest).
    T : sample time, h.
    derivs : names among ``"k", "a", "th"`` to differentiate by.
    d_init : derivatives of ``y_init`` by ``derivs`` (zeros if omitted: the state at
        sample 0 taken as given).

    Returns
    -------
    y : (N,) element output (CV units).
    D : (N, len(derivs)) ``dy/dparam``; by ``th`` the derivative within the delay's
        sample interval (the right derivative at a whole number of samples).
    """
    y, D, _ = element_response_and_delays(k, a, th, u, y_init, past, T, derivs, d_init)
    return y, D


def element_response_and_delays(
    k: float,
    a: float,
    th: float,
    u: FloatArray,
    y_init: float,
    past: FloatArray,
    T: float,
    derivs: Sequence[str] = (),
    d_init: Sequence[float] | None = None,
    delays: Sequence[float] = (),
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`element_response` and the outputs at other ``delays`` (h), as
    :func:`element_responses_at_delays` gives them: one ``lfilter`` for the outputs,
    one for the derivatives. Returns ``y``, ``D`` and the (len(delays), N) outputs."""
    N = len(u)
    shifted: dict[int, tuple[FloatArray, FloatArray]] = {}
    f = _Forcing(a, th, u, past, T, shifted)
    p, um, um1, unit = f.p, f.um, f.um1, f.unit
    if delays:
        others = [_Forcing(a, d, u, past, T, shifted) for d in delays]
        Y = _responses(k, a, [f, *others], N, y_init)
        y = Y[0]
    else:
        Y = np.empty((1, N))
        y = Y[0]
        if N:
            y[0] = y_init
        if N > 1:
            y[1:] = signal.lfilter([1.0], [1.0, -p], k * unit, zi=[p * y_init])[0]
    D = np.zeros((N, len(derivs)))
    if derivs and N:
        start = np.zeros(len(derivs)) if d_init is None else np.asarray(d_init, dtype=float)
        D[0] = start
    if derivs and N > 1:
        forcing = {
            "k": lambda: unit,
            "a": lambda: k * (f.dc1 * um + f.dc2 * um1) - T * p * y[:-1],
            "th": lambda: k * f.e_s * (um1 - um),
        }
        F = np.vstack([forcing[name]() for name in derivs])
        D[1:] = signal.lfilter([1.0], [1.0, -p], F, axis=1, zi=p * start[:, None])[0].T
    return y, D, Y[1:]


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
    out = np.empty((u.shape[0], n_cv, n_mv))
    T = model.sample_time_h
    n_past = initial.past_inputs.shape[1]
    past = np.zeros((n_mv, max(history_length(model), n_past)))  # older inputs: zero
    past[:, :n_past] = initial.past_inputs
    for i in range(n_cv):
        for j in range(n_mv):
            el = model.elements[i][j]
            y, _ = element_response(
                el.k, el.a, el.th, u[:, j], float(initial.outputs[i, j]),
                past[j], T,
            )  # fmt: skip
            out[:, i, j] = y
    return out
