"""The residual of one CV row as a function of its flagged elements' parameters.

Used by both element updaters through :mod:`plugins.element_fit`:

* :func:`element_response` (from :mod:`sim.lti`, re-exported): a candidate
  ``k/(s+a) exp(-th s)`` simulated from the window's state with its exact derivatives.
* :class:`RowFit`: the residual ``e = y_j - y0_j - sum_l g_jl u_l`` of one row
  (unflagged elements at the model, flagged ones at the candidate, from the window's
  initial state), its Jacobian, the scaled free parameters and bounds, and the noise
  model's two parts: the prefilter (inverse ARIMA model) and the deterministic
  nuisance columns (level, drift), projected out after prefiltering so that the
  element parameters are estimated jointly with them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor.window import Window
from plugins.least_squares import lsq
from plugins.prefilter import apply_prefilter
from sim.lti import element_response
from sim.model import Element, element_index

__all__ = ["FloatArray", "Param", "RowFit", "element_response"]

FloatArray = NDArray[np.float64]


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
        w = self.whiten(np.column_stack([e, J]))  # one pass: the filter is column-wise
        return w[:, 0], w[:, 1:]
