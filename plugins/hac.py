"""HAC long-run covariance of estimating-equation scores, for the element updaters.

:func:`hac_covariance`: Bartlett kernel (statsmodels' ``S_hac_simple``) inside VAR(1)
prewhitening after Andrews & Monahan (1992), with Andrews' (1991) AR(1) plug-in
bandwidth, which statsmodels does not offer: standard errors honest under
autocorrelated residuals. :func:`sandwich` wraps it in an estimator's bread.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from statsmodels.stats.sandwich_covariance import S_hac_simple

from plugins.least_squares import lsq

__all__ = ["hac_covariance", "sandwich"]

FloatArray = NDArray[np.float64]


def _andrews_lags(eta: FloatArray) -> int:
    """Andrews (1991) AR(1) plug-in bandwidth of the Bartlett kernel, samples."""
    num = den = 0.0
    for col in eta.T:
        x0, x1 = col[:-1], col[1:]
        rho = float(np.clip(x0 @ x1 / max(float(x0 @ x0), 1e-300), -0.97, 0.97))
        s2 = float(np.mean((x1 - rho * x0) ** 2))
        num += 4 * rho**2 * s2**2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s2**2 / (1 - rho) ** 4
    alpha = num / den if den > 0 else 0.0
    return int(min(1.1447 * (alpha * len(eta)) ** (1 / 3), len(eta) // 4))


def hac_covariance(
    scores: FloatArray, lags: int | str = "auto", prewhiten: bool = True
) -> tuple[FloatArray, int]:
    """Long-run covariance ``sum_t sum_s g_t g_s^T`` of the scores ``g`` (N, p).

    Bartlett (Newey-West) kernel on VAR(1)-prewhitened scores, recoloured (Andrews &
    Monahan 1992); ``lags="auto"`` is Andrews' AR(1) plug-in bandwidth. ``lags=0,
    prewhiten=False`` gives White's heteroskedasticity-only estimate.

    Returns
    -------
    S : (p, p) covariance (a sum, not a mean, over samples; scaled by
        ``N / (N_eta - p)``, ``N_eta`` the prewhitened samples, for the degrees of
        freedom the VAR(1) used), in the scores' units squared.
    lags : the bandwidth used, samples.
    """
    g = scores - scores.mean(axis=0)
    p = g.shape[1]
    A = np.zeros((p, p))
    eta = g
    if prewhiten and len(g) > 2 * p + 2:
        A = lsq(g[:-1], g[1:])  # g_t = g_{t-1} A + eta_t
        radius = float(max(abs(np.linalg.eigvals(A))))
        if radius > 0.97:  # keep the recolouring finite
            A *= 0.97 / radius
        eta = g[1:] - g[:-1] @ A
    L = _andrews_lags(eta) if lags == "auto" else int(lags)
    # The Bartlett-kernel sum is statsmodels'; the prewhitening and the plug-in
    # bandwidth around it are not offered there.
    S = np.asarray(S_hac_simple(eta, nlags=L), dtype=np.float64)
    S *= len(g) / max(len(eta) - p, 1)
    B = np.linalg.inv(np.eye(p) - A.T)
    return B @ S @ B.T, L


def sandwich(
    bread: FloatArray, scores: FloatArray, opts: Mapping[str, Any]
) -> tuple[FloatArray, int]:
    """``bread^-1 S bread^-T`` with ``S`` the HAC covariance of ``scores``; inf if singular.

    ``opts`` supplies ``hac_lags`` and ``prewhiten`` (the updater's options).
    """
    S, lags = hac_covariance(scores, opts["hac_lags"], opts["prewhiten"])
    try:
        Bi = np.linalg.inv(bread)
    except np.linalg.LinAlgError:
        return np.full_like(bread, np.inf), lags
    return Bi @ S @ Bi.T, lags
