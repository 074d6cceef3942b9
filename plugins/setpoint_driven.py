"""Disturbance-free MV components ``u^r``: the part of each MV the set-points explain.

Under feedback an MV is ``u = u^r + u^v``: ``u^r`` driven by set-point changes, ``u^v``
by the noise and disturbances the controller rejects. Only ``u^r`` is independent of
the residual's noise, so detectors correlate with it and updaters use it as
instrument (the paper's first step; raw MVs carry the noise the controller feeds
back and give false alarms).

``u^r`` is the least-squares projection of each MV onto a bank of first-order
responses to the set-point changes, with :data:`N_TIME_CONSTANTS` time constants
spread log-uniformly from one sample to the window length. A long FIR would do the
same job but, with one set-point step per window, it has as many free taps as
samples after the step and fits the noise too; two dozen smooth basis responses
cannot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from monitor.window import Window

__all__ = ["N_TIME_CONSTANTS", "SetpointProjection", "project_on_setpoints", "setpoint_basis"]

FloatArray = NDArray[np.float64]

N_TIME_CONSTANTS = 24
"""First-order responses per moving set-point in the basis (every plugin's default)."""


@dataclass(frozen=True)
class SetpointProjection:
    """``u^r`` of every MV and how well the set-points explain each MV.

    Attributes
    ----------
    ur : (N, n_mv) set-point-driven MV components, deviations from their pre-window
        level (MV units); zero before the first set-point change.
    basis : (N, n_basis) the regressors (without the constant).
    explained : (n_mv,) fraction of each MV's variance that ``u^r`` explains.
    changed_setpoints : indices of the CVs whose set-point moved in the window.
    """

    ur: FloatArray
    basis: FloatArray
    explained: FloatArray
    changed_setpoints: tuple[int, ...]


def setpoint_basis(
    r: FloatArray,
    sample_time_h: float,
    *,
    n_time_constants: int = N_TIME_CONSTANTS,
    shortest_h: float | None = None,
    longest_h: float | None = None,
) -> tuple[FloatArray, tuple[int, ...]]:
    """Responses of unit-gain first-order filters to each moving set-point.

    Parameters
    ----------
    r : (N, n_cv) set-points (absolute, CV units).
    sample_time_h : sample time, h.
    n_time_constants : filters per moving set-point.
    shortest_h, longest_h : range of time constants, h (default: one sample to the
        window length).

    Returns
    -------
    basis : (N, n_basis) array: per moving set-point, its change from the first
        sample (CV units) and that change through each filter.
    changed : indices of the set-points that move.
    """
    N = r.shape[0]
    dr = r - r[:1]
    changed = tuple(int(j) for j in np.nonzero(np.ptp(r, axis=0) > 0)[0])
    if not changed or N < 2:
        return np.zeros((N, 0)), ()
    shortest = shortest_h or sample_time_h
    longest = longest_h or N * sample_time_h
    taus = np.geomspace(shortest, longest, n_time_constants)
    cols = []
    for j in changed:
        cols.append(dr[:, j])
        for tau in taus:
            p = np.exp(-sample_time_h / tau)
            cols.append(signal.lfilter([1.0 - p], [1.0, -p], dr[:, j]))
    return np.column_stack(cols), changed


def project_on_setpoints(window: Window, **basis_options: float) -> SetpointProjection:
    """Least-squares ``u^r`` of every MV of ``window`` (see module docstring).

    ``basis_options`` go to :func:`setpoint_basis`; with no set-point move in the
    window ``u^r`` is zero and nothing is explained.
    """
    basis, changed = setpoint_basis(window.r, window.sample_time_h, **basis_options)  # type: ignore[arg-type]
    du = window.du
    N, n_mv = du.shape
    if basis.shape[1] == 0:
        return SetpointProjection(np.zeros((N, n_mv)), basis, np.zeros(n_mv), ())
    X = np.column_stack([np.ones(N), basis])
    # Columns scaled to unit norm; the basis is smooth and strongly collinear, so
    # lstsq's SVD cut-off regularises it.
    scale = np.linalg.norm(X, axis=0)
    scale[scale == 0] = 1.0
    coef, *_ = np.linalg.lstsq(X / scale, du, rcond=1e-10)
    coef = coef / scale[:, None]
    ur = basis @ coef[1:]
    total = np.var(du, axis=0)
    explained = np.divide(np.var(ur, axis=0), total, out=np.zeros(n_mv), where=total > 0)
    return SetpointProjection(ur, basis, np.minimum(explained, 1.0), changed)
