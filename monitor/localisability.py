"""Could any detector have localised a true mismatch in this window? A truth-based oracle.

Used by the randomized benchmark (``mpm compare --random``) to tell avoidable misses
from windows that cannot separate the true element's error from its look-alikes. It
imports nothing of the detectors: its look-alikes come from the scenario distribution.

The oracle knows what no detector does: the exact change of the true element's output,
``c(t)`` (plant element minus model element, driven by the window's own MVs), the true
measurement-noise level, the random walks' sizes (their covariance) and the onsets of
the step and ramp disturbances (their sizes it fits). What it does not know is which
elements of the row changed. An *alternative* is what the distribution could have drawn
instead: one or two of the row's other elements, each changed in one of the parameter
kinds the distribution draws for it (:func:`monitor.random_draws.mismatch_kinds`), to
first order, at unknown size. Since one or two at a time is the distribution's limit,
the pairs contain the singles.

Its statistic is the noncentrality ``lambda = min_A c' W c`` after generalised least
squares projects alternative ``A``'s columns, a level and the disturbances out of ``c``
(``W`` the inverse noise covariance): the squared signal-to-noise ratio of the
matched-filter test of "this element changed by exactly ``c``" against the hardest
alternative. A one-degree-of-freedom test at the 0.1% level (two-sided, ``z = 3.29``)
finds it with probability :func:`oracle_power` ``= Phi(sqrt(lambda) - 3.29)``: 95% at
``lambda >= LOCALISABLE`` (``(3.29 + 1.645)^2 = 24.4``).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import linalg
from scipy.stats import norm

__all__ = [
    "LOCALISABLE",
    "Z_TEST",
    "alternatives",
    "kind_columns",
    "localisability",
    "noncentrality",
    "nuisance_and_noise",
    "oracle_power",
    "true_changes",
]

FloatArray = NDArray[np.float64]

LOCALISABLE = 25.0
"""Noncentrality at which a 1-dof test at 0.1% has 95% power (24.4, rounded up)."""
Z_TEST = float(norm.isf(0.0005))
"""Two-sided 0.1% critical value of the oracle's z test (3.29)."""


def oracle_power(lam: float) -> float:
    """Probability the oracle's 0.1% z test finds a change of noncentrality ``lam``."""
    return float(norm.cdf(np.sqrt(max(lam, 0.0)) - Z_TEST))


def noncentrality(
    change: FloatArray,
    nuisance: FloatArray,
    covariance: FloatArray | float,
) -> float:
    """Noncentrality of the GLS test of ``change`` against ``nuisance`` columns.

    Parameters
    ----------
    change : (n,) the true change of the CV's output (CV units).
    nuisance : (n, m) columns of unknown size the change must be told apart from.
    covariance : (n, n) noise covariance (CV units squared), or a white-noise variance.

    Returns
    -------
    float
        ``lambda`` (dimensionless): the squared signal-to-noise ratio of the change
        after the nuisance is projected out; the mean of the squared z statistic of
        the GLS test of the change's amplitude (known noise) is ``1 + lambda``.
    """
    c, cols = _whiten(covariance, change[:, None], nuisance)
    return _residual_power(c[:, 0], cols)


def _whiten(covariance: FloatArray | float, *blocks: FloatArray) -> list[FloatArray]:
    """Each block times the inverse Cholesky factor of ``covariance``."""
    if np.ndim(covariance) == 0:
        scale = 1.0 / np.sqrt(float(covariance))
        return [b * scale for b in blocks]
    factor = linalg.cholesky(np.asarray(covariance), lower=True)
    return [linalg.solve_triangular(factor, b, lower=True) for b in blocks]


def _residual_power(c: FloatArray, cols: FloatArray) -> float:
    """``|c - P c|^2`` with ``P`` the projection onto ``cols``' span (rank-safe)."""
    norms = np.linalg.norm(cols, axis=0)
    cols = cols[:, norms > 0] / norms[norms > 0]  # the span does not depend on the scales
    if cols.shape[1] == 0:
        return float(c @ c)
    u, s, _ = np.linalg.svd(cols, full_matrices=False)
    keep = s > s[0] * 1e-10 if s.size and s[0] > 0 else np.zeros(s.shape, bool)
    q = u[:, keep]
    rest = c - q @ (q.T @ c)
    return float(rest @ rest)


def true_changes(window: Any, plant: Any, truth: Sequence[str]) -> dict[str, FloatArray]:
    """The change of each true element's output on ``window``'s MVs (CV units).

    ``plant`` is the drawn plant's model matrix: its element output minus the model's,
    both driven from the window's initial state, noise-free.
    """
    from sim.lti import simulate_elements
    from sim.model import element_index

    plant_out = simulate_elements(plant, window.du, window.initial_state)
    out: dict[str, FloatArray] = {}
    for name in truth:
        j, i = element_index(name)
        out[name] = plant_out[:, j, i] - window.element_outputs[:, j, i]
    return out


def kind_columns(window: Any, name: str) -> dict[str, FloatArray]:
    """First-order change of element ``name``'s output per unit log-change of each kind.

    Kinds as the scenario draws them: ``gain`` (``k``), ``pole`` (``a``, static gain
    not kept), ``time_constant`` (``k`` and ``a`` together, static gain kept) and
    ``delay`` (``th``, per hour; the right derivative where the model has no delay).
    Columns in CV units, exact ZOH derivatives on the window's MVs.
    """
    from monitor.random_draws import mismatch_kinds
    from sim.lti import element_response
    from sim.model import element_index

    j, i = element_index(name)
    el = window.model[name]
    state = window.initial_state
    past = state.past_inputs[i] if state.past_inputs.shape[1] else np.zeros(0)
    _, d = element_response(
        el.k, el.a, el.th, window.du[:, i], float(state.outputs[j, i]), past,
        window.sample_time_h, derivs=("k", "a", "th"),
    )  # fmt: skip
    dk, da, dth = el.k * d[:, 0], el.a * d[:, 1], d[:, 2]
    every = {"gain": dk, "pole": da, "time_constant": -(dk + da), "delay": dth}
    return {kind: every[kind] for kind in mismatch_kinds(name)}


def alternatives(window: Any, name: str) -> list[FloatArray]:
    """Every alternative to a change of ``name``: (n, 1 or 2) columns, one per element.

    The row's other elements two at a time (each pair of kinds); with one sibling,
    one at a time.
    """
    from sim.model import element_index

    j, i = element_index(name)
    siblings = [f"g{j + 1}{m + 1}" for m in range(window.model.shape[1]) if m != i]
    per_sibling = [list(kind_columns(window, s).values()) for s in siblings]
    if len(per_sibling) == 1:
        return [c[:, None] for c in per_sibling[0]]
    return [
        np.column_stack(combo)
        for a, b in itertools.combinations(per_sibling, 2)
        for combo in itertools.product(a, b)
    ]


def nuisance_and_noise(window: Any, scenario: Any, name: str) -> tuple[FloatArray, Any]:
    """The columns every alternative shares, and the row's noise covariance.

    Columns: a level and the row's known-onset steps and ramps (CV units per unit
    size). Covariance (CV units squared): white measurement noise plus the row's
    random walks; a scalar variance when there are none.
    """
    from sim.model import CV_NAMES, element_index

    j, _ = element_index(name)
    t_h = window.t_h
    n = len(t_h)
    cols: list[FloatArray] = [np.ones((n, 1))]
    covariance: FloatArray | float = max(float(scenario.noise_std()[j]) ** 2, 1e-300)
    for dist in scenario.disturbances:
        if CV_NAMES.index(dist.cv) != j:
            continue
        if dist.kind == "random_walk":
            since = np.clip(t_h - dist.at_h, 0.0, None)
            if np.ndim(covariance) == 0:
                covariance = float(covariance) * np.eye(n)
            covariance = covariance + dist.size**2 * np.minimum.outer(since, since)
        else:
            cols.append(dist.unit_shape(t_h)[:, None])
    return np.hstack(cols), covariance


def localisability(
    window: Any, scenario: Any, changes: Mapping[str, FloatArray]
) -> dict[str, float]:
    """Oracle noncentrality ``lambda`` of each true mismatch in ``window`` (module docstring).

    ``scenario`` is the draw's :class:`sim.scenario.Scenario` (noise levels and
    disturbances), ``changes`` the true elements' output changes (:func:`true_changes`).
    """
    out = {}
    for name, change in changes.items():
        shared, covariance = nuisance_and_noise(window, scenario, name)
        alts = alternatives(window, name)
        c, base, *cols = _whiten(covariance, change[:, None], shared, *alts)
        out[name] = min(_residual_power(c[:, 0], np.hstack([base, a])) for a in cols)
    return out
