"""Built-in detector ``sensitivity``: a parametric view of the residual (the default).

Beyond the paper (a parametric view of the residual). For small parameter errors the
residual of CV ``j`` is, to first order, ``e_j = sum_i sum_p S_jip dp_ji + v_j``:
``S_jip`` is the sensitivity of element ``g_ji``'s output to parameter ``p`` (relative
gain ``dk/k``, relative pole ``da/a``, delay ``dth`` relative to ``th``), ``v_j`` the
noise and disturbances. Each CV row is one regression (:mod:`plugins.row_regression`):
a random-walk-plus-noise disturbance model with an optional drift fitted with it
(GLS), and the best (BIC) subset of the row's elements whose shifts are all material
and significant.

Why measured MVs drive the sensitivities: the regressors at time t depend on MVs up
to ``t - 1 - d`` only, so once the residual is whitened to innovations they are
predetermined and least squares is consistent even in closed loop. Set
``setpoint_driven_regressors = 1`` to drive them with ``u^r`` instead
(:mod:`plugins.setpoint_driven`), which is blind to disturbance-driven MV moves but
approximates the MVs.

Verdicts: ``score`` is the rms change of the element's contribution to its CV's
prediction that the estimate implies, over the larger of that contribution's rms
and ``movement_fraction`` times the rms of the CV's predicted movement (0.5: the
contribution is 50% off), ``bound`` the score at which its joint Wald (F) test would
just be significant at 99% after Bonferroni over the row's elements and noise-model
variants (infinite when the fit leaves no residual degrees of freedom),
``threshold`` the materiality (0.1). "mismatch": in its row's final model and not
interchangeable with another element of the row; "ok": not flagged and the bound is
below the threshold; otherwise "inconclusive" (the reason is in the
details); significant but immaterial shifts are marked ``significant_immaterial``.
Elements of an MV without excitation get ``insufficient_excitation``. Estimated
parameters go to the updaters as hints.

Rival explanations (:mod:`plugins.row_rivals`): a chosen element is "inconclusive"
("fits about as well with ...") when any rival explanation without it scores within
the margin: another element of its row or two (``swap_rivals``), a drifting
disturbance (``drift_rivals``), one or two steps or a step and a late drift
(``step_rivals``: a load step just after a set-point move looks like a gain change
of the MVs that moved), an element whose MV moved too little for a verdict of its
own (``unexcited_rivals``) or a delay added to an element the model has without one
(``delay_rivals``: in the integrating rows such a delay changes the output by about
``-k dth u``, which a sibling's gain change can mimic). The scored rivals are in the
row's figures.

Columns from the window's start: every element's columns are simulated from its
state at the window's first sample (:mod:`plugins.element_sensitivity`), so a window
that starts mid-transient is judged on the right columns.

Options: :class:`SensitivityOptions` (``[analysis.detectors.sensitivity]``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor import hookimpl
from monitor.plugin_options import PluginOptions, given_or_default, number, option, switch
from monitor.types import DetectionResult, DetectorSpec, ElementVerdict, ExcitationResult
from monitor.window import Window
from plugins.element_sensitivity import (
    AT_REST,
    ElementStart,
    element_output,
    element_sensitivities,
    rebuilder,
)
from plugins.materiality import MATERIALITY, MOVEMENT_FRACTION
from plugins.row_regression import Block, RowSelection, select_row
from plugins.setpoint_driven import N_TIME_CONSTANTS, project_on_setpoints
from sim.model import ModelMatrix

__all__ = ["SensitivityDetector", "SensitivityOptions", "element_output", "element_sensitivities"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SensitivityOptions(PluginOptions):
    """Options of the ``sensitivity`` detector (switches take true/false or 1/0).

    Attributes
    ----------
    threshold : float
        Materiality: the score (relative change of the element's contribution) above
        which a shift matters.
    confidence : float
        Level of each row's joint tests, before Bonferroni over elements and variants.
    ar_order : int
        Order of the AR part of the residual's disturbance model.
    near_integrator_pole : float
        Poles below this (1/h) are not estimated: hours of data do not identify them.
    delay_regressors : bool
        Estimate a delay shift where the model has a delay.
    warmup_samples : int
        Samples dropped from the start of the regression.
    setpoint_driven_regressors : bool
        Drive the sensitivities with ``u^r`` instead of the measured MVs.
    n_time_constants : int
        Basis size of ``u^r`` (:mod:`plugins.setpoint_driven`).
    drift_term : bool
        A straight-line drift is one of the noise-model candidates.
    movement_fraction : float
        Share of the CV's predicted rms movement that floors the score's denominator.
    onset_drift : bool
        A ramp that starts inside the window is a noise-model candidate too.
    swap_rivals, delay_rivals, drift_rivals, unexcited_rivals, step_rivals : bool
        Which rival explanations are scored (module docstring).
    """

    plugin = "sensitivity"
    threshold: float = option(MATERIALITY, number(0.0))
    confidence: float = option(0.99, number(0.0, 1.0, open_lo=True, open_hi=True))
    ar_order: int = option(2, number(0, integer=True))
    near_integrator_pole: float = option(1e-3, number(0.0))
    delay_regressors: bool = option(True, switch())
    warmup_samples: int = option(0, number(0, integer=True))
    setpoint_driven_regressors: bool = option(False, switch())
    n_time_constants: int = option(N_TIME_CONSTANTS, number(1, integer=True))
    drift_term: bool = option(True, switch())
    movement_fraction: float = option(MOVEMENT_FRACTION, number(0.0))
    onset_drift: bool = option(True, switch())
    swap_rivals: bool = option(True, switch())
    delay_rivals: bool = option(True, switch())
    drift_rivals: bool = option(True, switch())
    unexcited_rivals: bool = option(True, switch())
    step_rivals: bool = option(True, switch())


class SensitivityDetector:
    """Regression of each CV's residual on the elements' parameter sensitivities."""

    name = "sensitivity"

    def __init__(self, options: SensitivityOptions | None = None) -> None:
        self.options = given_or_default(SensitivityOptions, options)

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> SensitivityDetector:
        """The detector with the options of its configuration table."""
        return cls(SensitivityOptions.parse(table))

    def row_blocks(
        self, window: Window, row: int, usable_mv: set[int], *, zero_delay: bool = False
    ) -> list[Block]:
        """The regression blocks of CV ``row``: one per element whose MV is usable
        (with ``zero_delay``, only the elements without a model delay, each with a
        ``dth`` column: the rival blocks of :func:`plugins.row_regression.select_row`)."""
        o = self.options
        model = window.model
        warm = int(o["warmup_samples"])
        state = window.initial_state
        if o["setpoint_driven_regressors"]:
            u = project_on_setpoints(window, n_time_constants=int(o["n_time_constants"])).ur
        else:
            u = window.du
        blocks = []
        for i in sorted(usable_mv):
            name = f"g{row + 1}{i + 1}"
            el = model[name]
            start: ElementStart = (
                AT_REST
                if o["setpoint_driven_regressors"]
                else (float(state.outputs[row, i]), state.past_inputs[i])
            )
            sens = element_sensitivities(
                model,
                name,
                u,
                pole=el.a >= o["near_integrator_pole"],
                delay=bool(o["delay_regressors"]) or zero_delay,
                zero_delay=zero_delay,
                start=start,
            )
            if zero_delay and "dth" not in sens:
                continue
            sens = {p: c[warm:] for p, c in sens.items() if np.ptp(c[warm:]) > 0}
            if not sens:
                continue
            params = tuple(sens)
            blocks.append(
                Block(
                    name,
                    params,
                    tuple(1.0 for _ in params),
                    np.column_stack([sens[p] for p in params]),
                    # a gain alone is linear: nothing to relinearise
                    None if params == ("k",) else rebuilder(model, name, u, params, warm, start),
                )
            )
        return blocks

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        o = self.options
        model = window.model
        warm = int(o["warmup_samples"])
        usable = {i for i, mv in enumerate(model.mv_names) if excitation.mv_ok(mv)}
        all_mvs = set(range(len(model.mv_names)))
        elements: dict[str, ElementVerdict] = {}
        estimates: dict[str, dict[str, float]] = {}
        rows: dict[str, Any] = {}
        for j, cv in enumerate(model.cv_names):
            blocks = self.row_blocks(window, j, usable)
            e = (window.residuals[:, j] - window.residuals[0, j])[warm:]
            predicted = window.yhat[warm:, j] - window.yhat[warm, j]
            movement = float(np.sqrt(np.mean(predicted**2))) if len(predicted) else 0.0
            reference = o["movement_fraction"] * movement
            rivals = (
                {b.element: b for b in self.row_blocks(window, j, usable, zero_delay=True)}
                if o["delay_rivals"]
                else {}
            )
            unexcited = (
                {b.element: b for b in self.row_blocks(window, j, all_mvs - usable)}
                if o["unexcited_rivals"]
                else {}
            )
            row = select_row(e, blocks, o, reference, rivals, unexcited) if blocks else None
            rows[cv] = _row_figures(row, blocks)
            for i, mv in enumerate(model.mv_names):
                name = f"g{j + 1}{i + 1}"
                if i not in usable:
                    elements[name] = ElementVerdict(
                        "insufficient_excitation",
                        None,
                        None,
                        o["threshold"],
                        details={"reason": excitation.per_mv[mv].reason},
                    )
                    continue
                elements[name], est = _verdict(model, name, row, o["threshold"])
                if est is not None:
                    estimates[name] = est
        return DetectionResult(
            detector=self.name,
            excitation=excitation,
            elements=elements,
            score_meaning="rms change of the element's contribution to the controller's "
            "prediction of its CV implied by the estimated parameter shifts, relative to the "
            "larger of that contribution's rms and movement_fraction times the rms of the CV's "
            "predicted movement (0.5: the contribution is 50% off)",
            figures={"rows": rows},
            estimates=estimates,
        )


def _row_figures(row: RowSelection | None, blocks: list[Block]) -> dict[str, Any]:
    if row is None:
        return {"selected": [], "regressors": 0}
    return {
        "selected": row.selected,
        "regressors": sum(len(b.parameters) for b in blocks),
        "drift_theta": row.theta,
        "ar_coefficients": [float(v) for v in row.ar],
        "alpha_per_element": row.alpha,
        "drift_term": row.drift,
        "drift_onset_fraction": row.drift_onset,
        "score_reference": row.reference,
        "ambiguous": {k: list(v) for k, v in row.ambiguous.items()},
        "rivals": [dict(r) for r in row.rivals],
    }


def _verdict(
    model: ModelMatrix, name: str, row: RowSelection | None, threshold: float
) -> tuple[ElementVerdict, dict[str, float] | None]:
    """ "mismatch" only when chosen and not interchangeable with another element; "ok"
    only when the window could have shown a material error (bound below threshold);
    else "inconclusive". Significant but immaterial shifts stay "ok" and are marked."""
    st = row.stats.get(name) if row is not None else None
    if st is None or row is None:
        reason = "the element's output does not move in this window"
        return ElementVerdict(
            "inconclusive", None, None, threshold, details={"reason": reason}
        ), None
    details: dict[str, Any] = {
        "wald": st.wald,
        "p_value": st.p_value,
        "shifts": {p: {"relative": v, "se": s} for p, (v, s) in st.shifts.items()},
        "significant_immaterial": bool(st.score > st.bound and st.score <= threshold),
    }
    if name in row.selected and name not in row.ambiguous:
        verdict = "mismatch"
    elif name in row.selected:
        verdict = "inconclusive"
        details["reason"] = "fits about as well with " + ", ".join(row.ambiguous[name])
    elif st.bound < threshold and not (st.score > threshold and st.score > st.bound):
        verdict = "ok"
    else:
        verdict = "inconclusive"
        if st.bound >= threshold:
            details["reason"] = f"a material error could not be seen: bound {st.bound:.3g}"
        elif not st.plausible:
            details["reason"] = "its fit needs an implausible shift (a misfit, not a finding)"
        else:
            details["reason"] = "significant and material, but the row fits better without it"
    el = model[name]
    shift = {p: v for p, (v, _s) in st.shifts.items()}
    estimate = {
        "k": el.k * (1 + shift.get("k", 0.0)),
        "a": el.a * (1 + shift.get("a", 0.0)),
        "th": max(el.th * (1 + shift.get("th", 0.0)), 0.0),
    }
    return ElementVerdict(verdict, st.score, st.bound, threshold, None, details=details), estimate


@hookimpl
def mpm_register_detectors(register: Any) -> None:
    register(
        DetectorSpec(
            "sensitivity",
            SensitivityDetector.from_config,
            "regression of residuals on parameter sensitivities, with a drift model (GLS)",
        )
    )
