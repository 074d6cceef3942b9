"""One element's output and its sensitivities to relative parameter shifts, over a window.

The ``sensitivity`` detector's columns: the derivatives of element ``g_ji``'s output by
``dk/k0``, ``da/a0`` and ``dth/th0`` (``p0`` the model's parameters), or by a delay
added to an element the model has without one (``dth``, samples). All come from one
call of :func:`sim.lti.element_response` (analytic derivatives by gain and pole; the
delay's is the mean slope over a twentieth of a sample either side, as the output's
slope in the delay jumps at whole samples), started from the window's state of the
element when one is given: its output at the window's first sample and the inputs
before it.

A window that starts mid-transient carries the element's output at its first sample,
which itself depends on the parameters through the inputs before the window. Its
dependence on the gain is exact (the output is linear in ``k``); its dependence on
the pole and the delay is not known from the window, and enters the output as a
free response ``p^n y_init`` of unknown size: the ``y0`` column (a relative change of
the initial output), present only when the element starts away from rest and has a
pole column.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from sim.lti import element_response, element_response_and_delays
from sim.model import Element, ModelMatrix, element_index

__all__ = ["ElementStart", "element_output", "element_sensitivities", "rebuilder"]

FloatArray = NDArray[np.float64]

ElementStart = tuple[float, FloatArray]
"""An element's output at the window's first sample (at the model's parameters, CV
units) and its MV's inputs before it (``past[m] = u[-1-m]``, MV units)."""

AT_REST: ElementStart = (0.0, np.zeros(0))

DELAY_STEP = 0.05
"""Half-width (samples) of the interval over which the delay column is the mean slope."""

Rebuild = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


def element_output(
    model: ModelMatrix,
    name: str,
    element: Element,
    u: FloatArray,
    start: ElementStart = AT_REST,
) -> FloatArray:
    """Output of ``element`` in position ``name`` driven by MV deviations ``u`` (N, n_mv).

    From rest by default; from ``start`` otherwise (its initial output scaled by
    ``element``'s gain over the model's: the output is linear in the gain).
    """
    _, j = element_index(name)
    y_init = start[0] * element.k / model[name].k if model[name].k else start[0]
    y, _ = element_response(
        element.k, element.a, element.th, u[:, j], y_init, start[1], model.sample_time_h
    )
    return y


def element_sensitivities(
    model: ModelMatrix,
    name: str,
    u: FloatArray,
    *,
    pole: bool,
    delay: bool,
    at: Element | None = None,
    zero_delay: bool = False,
    start: ElementStart = AT_REST,
    y0_shift: float = 0.0,
) -> dict[str, FloatArray]:
    """Derivatives of element ``name``'s output by its relative parameter shifts.

    Parameters
    ----------
    model : the model in force; its element ``name`` defines ``k0, a0, th0``.
    u : (N, n_mv) MV deviations (MV units).
    pole, delay : whether to return the ``a`` and ``th`` (or ``dth``) columns.
    at : where to evaluate (default the model's element).
    zero_delay : an element without a model delay gets ``dth`` (per sample added).
    start : the element's state at the window's first sample (default rest).
    y0_shift : relative change of the initial output beyond the gain's (see ``y0``).

    Returns
    -------
    dict of (N,) columns (CV units per unit shift): ``k`` (``dk/k0``), ``a``
    (``da/a0``), ``th`` (``dth/th0``) or ``dth`` (samples), and ``y0`` (the free
    response of the initial output) when the element starts away from rest and has
    a pole column.
    """
    return _columns(model, name, u, pole, delay, at, zero_delay, start, y0_shift)[0]


def _columns(
    model: ModelMatrix,
    name: str,
    u: FloatArray,
    pole: bool,
    delay: bool,
    at: Element | None,
    zero_delay: bool,
    start: ElementStart,
    y0_shift: float,
) -> tuple[dict[str, FloatArray], FloatArray]:
    """:func:`element_sensitivities` and the element's output there (one simulation)."""
    base = model[name]
    el = at or base
    T = model.sample_time_h
    _, j = element_index(name)
    derivs = ["k", "a"] if pole else ["k"]
    y_start, past = start
    gain_ratio = el.k / base.k if base.k else 1.0
    y_init = y_start * (gain_ratio + y0_shift)
    d_init = [y_start / base.k if base.k else 0.0] + [0.0] * (len(derivs) - 1)
    # The output's slope in th jumps at whole samples (the model's delays sit within a
    # few thousandths of one): the delay column is its mean slope over DELAY_STEP either
    # side, the central difference of the exact discretisation (one-sided at zero).
    with_delay = delay and (base.th > 0 or zero_delay)
    h = DELAY_STEP * T
    delays = (el.th + h, max(el.th - h, 0.0)) if with_delay else ()
    y, D, at_delays = element_response_and_delays(
        el.k, el.a, el.th, u[:, j], y_init, past, T, derivs, d_init, delays
    )
    out = {"k": D[:, 0] * base.k}
    if pole:
        out["a"] = D[:, 1] * base.a
    if with_delay:
        up, dn = at_delays
        slope = (up - dn) / (h + min(h, el.th))
        out["th" if base.th > 0 else "dth"] = slope * (base.th if base.th > 0 else T)
    if pole and y_start != 0.0:
        out["y0"] = y_start * np.exp(-el.a * T * np.arange(len(u)))
    return out, y


def rebuilder(
    model: ModelMatrix,
    name: str,
    u: FloatArray,
    params: tuple[str, ...],
    warm: int,
    start: ElementStart = AT_REST,
) -> Rebuild:
    """``rebuild(shift)``: the columns ``params`` and the exact output change of element
    ``name`` at relative shifts ``shift`` (for the Gauss-Newton relinearisation)."""
    base = model[name]
    _, j = element_index(name)
    T = model.sample_time_h
    y_ref, _ = element_response(base.k, base.a, base.th, u[:, j], start[0], start[1], T)

    def rebuild(shift: FloatArray) -> tuple[FloatArray, FloatArray]:
        rel = dict(zip(params, shift, strict=True))
        el = Element(
            base.k * (1 + rel.get("k", 0.0)),
            base.a * (1 + rel.get("a", 0.0)),
            base.th * (1 + rel.get("th", 0.0)) + T * rel.get("dth", 0.0),
        )
        pole, delay = "a" in params, "th" in params or "dth" in params
        zero_delay, y0_shift = "dth" in params, rel.get("y0", 0.0)
        sens, y = _columns(model, name, u, pole, delay, el, zero_delay, start, y0_shift)
        X = np.column_stack([sens[p][warm:] for p in params])
        return X, (y - y_ref)[warm:]

    return rebuild
