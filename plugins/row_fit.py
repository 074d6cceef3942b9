"""The residual of one CV row as a function of its flagged elements' parameters.

Used by both element updaters through :mod:`plugins.element_fit`:

* :func:`element_response`: a candidate ``k/(s+a) exp(-th s)`` simulated with the exact
  zero-order hold with a fractional delay, and its exact derivatives (``lfilter``).
* :class:`RowFit`: the residual ``e = y_j - y0_j - sum_l g_jl u_l`` of one row
  (unflagged elements at the model, flagged ones at the candidate, from the window's
  initial state), its Jacobian, the scaled free parameters and bounds, and the noise
  model's two parts: the prefilter (inverse ARIMA model) and the deterministic
  nuisance columns (level, drift), projected out after prefiltering so that the
  element parameters are estimated jointly with them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from monitor.window import Window
from plugins.noise_model import apply_prefilter, lsq
from sim.model import Element, element_index

__all__ = ["FloatArray", "Param", "RowFit", "element_response"]

FloatArray = NDArray[np.float64]


def element_response(
    k: float,
    a: float,
    th: float,
    u: FloatArray,
    y_init: float,
    past: FloatArray,
    T: float,
    derivs: Sequence[str] = (),
) -> tuple[FloatArray, FloatArray]:
    """Exact ZOH response of ``k/(s+a) exp(-th s)`` and its parameter derivatives.

    Parameters
    ----------
    k, a, th : element parameters (CV unit/(MV unit h), 1/h, h).
    u : (N,) input deviations (MV units).
    y_init : the element's output at sample 0 (CV units).
    past : inputs before the window, ``past[m] = u[-1-m]``; older ones repeat the last.
    T : sample time, h.
    derivs : names among ``"k", "a", "th"`` to differentiate by.

    Returns
    -------
    y : (N,) element output (CV units).
    D : (N, len(derivs)) ``dy/dparam`` (at a fixed integer delay part ``floor(th/T)``).
    """
    N = len(u)
    d = math.floor(th / T + 1e-12)
    tau = max(th - d * T, 0.0)
    s = T - tau
    hist = np.full(d + 1, past[-1] if len(past) else 0.0)
    m = min(d + 1, len(past))
    hist[d + 1 - m :] = past[:m][::-1]
    u_ext = np.concatenate([hist, u])  # u_ext[n + d + 1] = u[n]
    um, um1 = u_ext[1:N], u_ext[: N - 1]  # u[n-d], u[n-d-1] for n = 0..N-2
    p = math.exp(-a * T)
    if a * T > 1e-6:
        e_s = math.exp(-a * s)
        c1 = -math.expm1(-a * s) / a
        c2 = -e_s * math.expm1(-a * tau) / a
        dc1 = (s * e_s - c1) / a
        dc2 = (T * p - s * e_s - c2) / a
    else:  # series in a: exact enough below a T = 1e-6 (near-integrators)
        e_s = math.exp(-a * s)
        c1, c2 = s - a * s * s / 2, tau - a * (T * T - s * s) / 2
        dc1, dc2 = -s * s / 2, -(T * T - s * s) / 2
    unit = c1 * um + c2 * um1
    y = np.empty(N)
    y[0] = y_init
    if N > 1:
        y[1:] = signal.lfilter([1.0], [1.0, -p], k * unit, zi=[p * y_init])[0]
    D = np.zeros((N, len(derivs)))
    if derivs and N > 1:
        forcing = {
            "k": lambda: unit,
            "a": lambda: k * (dc1 * um + dc2 * um1) - T * p * y[:-1],
            "th": lambda: k * e_s * (um1 - um),
        }
        F = np.vstack([forcing[name]() for name in derivs])
        D[1:] = signal.lfilter([1.0], [1.0, -p], F, axis=1).T
    return y, D


@dataclass(frozen=True)
class Param:
    """One free parameter: ``value = x * scale``, with bounds on ``x``."""

    element: str
    name: str
    scale: float
    lower: float
    upper: float


class RowFit:
    """The residual of one CV row as a function of its flagged elements' free parameters.

    Parameters
    ----------
    window : the data and the model in force.
    row : zero-based CV index.
    elements : flagged element names of this row.
    starts : starting parameters per element (model, or a valid hint).
    opts : parsed options (see :data:`COMMON_DEFAULTS`).
    """

    def __init__(
        self,
        window: Window,
        row: int,
        elements: Sequence[str],
        starts: Mapping[str, Element],
        opts: Mapping[str, Any],
    ) -> None:
        self.window, self.row, self.elements = window, row, list(elements)
        self.starts, self.opts = starts, opts
        self.cols = [element_index(n)[1] for n in self.elements]
        self.T = window.sample_time_h
        model = window.model
        others = [c for c in range(model.shape[1]) if c not in self.cols]
        self.baseline: FloatArray = (
            window.y[:, row] - window.y0[row] - window.element_outputs[:, row, others].sum(axis=1)
        )
        self.fixed: dict[str, dict[str, float]] = {}
        self.held: dict[str, list[str]] = {}
        params: list[Param] = []
        x0: list[float] = []
        for name in self.elements:
            el, start = model[name], starts[name]
            self.fixed[name], self.held[name] = start.as_dict(), []
            sign, kscale = (1.0 if el.k >= 0 else -1.0), (abs(el.k) or 1.0)
            lo, hi = (1e-3, 1e3) if el.k != 0 else (-1e3, 1e3)
            params.append(Param(name, "k", sign * kscale, lo, hi))
            x0.append(start.k / (sign * kscale))
            if el.a >= opts["hold_pole_below"] and el.a > 0:
                params.append(Param(name, "a", el.a, 1e-3 / el.a, 1.0 / (self.T * el.a)))
                x0.append(start.a / el.a)
            else:
                self.held[name].append("a")
                self.fixed[name]["a"] = el.a
            if opts["fit_delay"] == "always" or (opts["fit_delay"] == "auto" and el.th > 0):
                params.append(Param(name, "th", self.T, 0.0, opts["max_delay_h"] / self.T))
                x0.append(start.th / self.T)
            else:
                self.held[name].append("th")
                self.fixed[name]["th"] = el.th
        self.params = params
        self.lower = np.array([p.lower for p in params])
        self.upper = np.array([p.upper for p in params])
        self.x0: FloatArray = np.clip(np.array(x0), self.lower, self.upper)
        self.t_h: FloatArray = window.t_h
        self.drop = opts["max_ar_order"] + 1 if opts["noise_model"] == "auto" else 0
        self._prefilter: tuple[FloatArray, FloatArray] = (np.ones(1), np.ones(1))
        self._nuisance: FloatArray = np.zeros((len(self.t_h), 0))
        self._basis: FloatArray | None = None

    @property
    def prefilter(self) -> tuple[FloatArray, FloatArray]:
        """The inverse noise model ``(b, a)``: ``L(q) = b(q) / a(q)``."""
        return self._prefilter

    @prefilter.setter
    def prefilter(self, value: tuple[FloatArray, FloatArray]) -> None:
        self._prefilter, self._basis = value, None

    @property
    def nuisance(self) -> FloatArray:
        """The residual model's deterministic columns (N, m): level and drift, or none."""
        return self._nuisance

    @nuisance.setter
    def nuisance(self, value: FloatArray) -> None:
        self._nuisance, self._basis = value, None

    def _nuisance_basis(self) -> FloatArray:
        """Orthonormal basis of the prefiltered nuisance columns (columns the prefilter
        annihilates, such as a level under differencing, drop out)."""
        if self._basis is None:
            m = self._nuisance.shape[1]
            W = apply_prefilter(self._prefilter, self._nuisance, self.drop) if m else None
            if W is None or not len(W):
                self._basis = np.zeros((len(self.t_h) - self.drop, 0))
            else:
                scale = np.sqrt(np.einsum("ij,ij->j", self._nuisance, self._nuisance))
                U, sv, _ = np.linalg.svd(W / np.where(scale > 0, scale, 1.0), full_matrices=False)
                self._basis = U[:, sv > 1e-8]
        return self._basis

    def nuisance_rank(self) -> int:
        """Number of nuisance columns the prefilter leaves (a level under differencing
        is annihilated: it is no parameter of the prefiltered fit)."""
        return int(self._nuisance_basis().shape[1])

    def nuisance_coef(self, x: FloatArray) -> FloatArray:
        """Least-squares coefficients of the nuisance columns at ``x`` (prefiltered)."""
        if not self._nuisance.shape[1]:
            return np.zeros(0)
        e = apply_prefilter(self._prefilter, self.residual(x)[0], self.drop)
        W = apply_prefilter(self._prefilter, self._nuisance, self.drop)
        return lsq(W, e)

    def scaled_model(self) -> FloatArray:
        """The model's own parameters as scaled free parameters ``x``."""
        model = self.window.model
        return np.array([getattr(model[p.element], p.name) / p.scale for p in self.params])

    def values(self, x: FloatArray) -> dict[str, dict[str, float]]:
        """Element parameters (model units) for scaled parameters ``x``."""
        out = {n: dict(v) for n, v in self.fixed.items()}
        for p, xi in zip(self.params, x, strict=True):
            out[p.element][p.name] = float(xi * p.scale)
        return out

    def predict(self, x: FloatArray, inputs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Flagged elements' summed output on ``inputs`` (N, n_mv) and ``d/dx`` (N, p)."""
        vals, state = self.values(x), self.window.initial_state
        total = np.zeros(inputs.shape[0])
        J = np.zeros((inputs.shape[0], len(self.params)))
        for name, col in zip(self.elements, self.cols, strict=True):
            idx = [i for i, p in enumerate(self.params) if p.element == name]
            v = vals[name]
            y, D = element_response(
                v["k"], v["a"], v["th"], inputs[:, col], float(state.outputs[self.row, col]),
                state.past_inputs[col], self.T, [self.params[i].name for i in idx],
            )  # fmt: skip
            total += y
            J[:, idx] = D * np.array([self.params[i].scale for i in idx])
        return total, J

    def residual(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``e(x)`` on the measured MVs and ``dyhat/dx`` (so ``de/dx = -J``)."""
        yhat, J = self.predict(x, self.window.du)
        return self.baseline - yhat, J

    def whiten(self, z: FloatArray) -> FloatArray:
        """``z`` (N, ...) through the inverse noise model (the first ``drop`` samples
        go), with the prefiltered nuisance columns projected out: the element
        parameters are then fitted jointly with the level and drift (Frisch-Waugh)."""
        w = apply_prefilter(self._prefilter, z, self.drop)
        Q = self._nuisance_basis()
        return w - Q @ (Q.T @ w) if Q.shape[1] else w

    def whitened(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Prefiltered residual and Jacobian."""
        e, J = self.residual(x)
        return self.whiten(e), self.whiten(J)
