"""The ``"model"`` variant of ``partial_correlation``: its regressors and its power rule.

:func:`model_regressors` gives each element's contribution ``ghat_ji u_i^r`` (the MV
side) and its gain, pole and delay sensitivities (what the row's other elements may
absorb when both sides are partialled); :func:`with_power` turns an "ok" that a
material gain error could not have turned into a flag into "inconclusive".
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from monitor.types import ElementVerdict
from plugins.materiality import material_gain_error, rms
from sim.lti import simulate_elements
from sim.model import Element, ModelMatrix, element_index

__all__ = ["SENSITIVITIES", "model_regressors", "with_power"]

FloatArray = NDArray[np.float64]

SENSITIVITIES = ("gain", "pole", "delay")


def model_regressors(
    model: ModelMatrix, ur: FloatArray, sensitivities: tuple[str, ...] = SENSITIVITIES
) -> dict[tuple[int, int], FloatArray]:
    """Per element ``(j, i)``: ``(N, c)`` columns ``[ghat_ji u_i^r, sensitivities...]``.

    Column 0 is the element's contribution (CV units); then, where asked for in
    ``sensitivities``, ``a d/da`` of it (CV units; only where the pole moves the
    output over the window, ``a N T >= 0.1``, not for near-integrators) and ``d/dth``
    (CV units per h; only where ``th > 0``), by central differences. ``ur``: (N, n_mv)
    set-point-driven MV components; the gain column is column 0 itself.
    """
    T, n = model.sample_time_h, len(ur)
    base = simulate_elements(model, ur)
    cols: dict[tuple[int, int], list[FloatArray]] = {
        (j, i): [base[:, j, i]] for j in range(model.shape[0]) for i in range(model.shape[1])
    }
    steps: dict[str, dict[str, float]] = {"pole": {}, "delay": {}}
    for name, el in model.items():
        if "pole" in sensitivities and el.a * n * T >= 0.1:
            steps["pole"][name] = 1e-3 * el.a
        if "delay" in sensitivities and el.th > 0.0:
            steps["delay"][name] = min(0.05 * T, 0.5 * el.th)
    for kind, step in steps.items():
        if not step:
            continue
        sims = []
        for sign in (1.0, -1.0):
            upd = {
                nm: Element(model[nm].k, model[nm].a + sign * h, model[nm].th)
                if kind == "pole"
                else Element(model[nm].k, model[nm].a, model[nm].th + sign * h)
                for nm, h in step.items()
            }
            sims.append(simulate_elements(model.with_elements(upd), ur))
        for nm, h in step.items():
            j, i = element_index(nm)
            scale = model[nm].a if kind == "pole" else 1.0
            cols[(j, i)].append(scale * (sims[0][:, j, i] - sims[1][:, j, i]) / (2.0 * h))
    return {key: np.column_stack(c) for key, c in cols.items()}


def with_power(
    verdict: ElementVerdict,
    x: FloatArray,
    eps_x: FloatArray,
    eps_e: FloatArray,
    movement: float,
) -> ElementVerdict:
    """An "ok" that a material gain error could not have turned into a flag is
    "inconclusive" (``details.material_correlation``).

    Material: :func:`plugins.materiality.material_gain_error` of the element's
    contribution ``x`` (CV units) and the CV's predicted rms ``movement``. Added to the
    residual side such an error would correlate at about
    ``g |eps_x| / sqrt(g^2 |eps_x|^2 + |w|^2)``, ``eps_x`` the partialled MV side and
    ``w`` the partialled residual side ``eps_e`` without its ``eps_x`` part; at or below
    the threshold, the window cannot show it.
    """
    if verdict.verdict != "ok" or verdict.threshold is None:
        return verdict
    g = material_gain_error(rms(x), movement)
    sx = float(eps_x @ eps_x)
    w = eps_e - (float(eps_e @ eps_x) / sx) * eps_x
    seen = g * np.sqrt(sx)
    rho = float(seen / np.sqrt(seen**2 + float(w @ w))) if seen > 0 else 0.0
    details = {**dict(verdict.details), "material_correlation": rho}
    if rho > verdict.threshold:
        return replace(verdict, details=details)
    reason = f"a material gain error would correlate at {rho:.2f}, under {verdict.threshold}"
    return replace(verdict, verdict="inconclusive", details={**details, "reason": reason})
