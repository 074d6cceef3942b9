"""Built-in excitation check ``setpoint_energy``: is each MV informative enough?

Detection and re-identification need MV movement that the set-points caused, not
movement the controller made to reject noise (that part is correlated with the
residual). Per MV, over the window, from the set-point-driven component ``u^r``
(:mod:`plugins.setpoint_driven`):

* ``setpoint_changes``: set-points that moved in the window (at least one needed);
* ``ur_rms``: rms of ``u^r`` about its mean (MV units), at least ``min_ur_rms``;
* ``explained``: fraction of the MV's variance ``u^r`` explains, at least
  ``min_explained``;
* ``vif``: variance inflation factor of ``u^r_i`` on the other MVs' ``u^r``
  (``1 / (1 - R^2)``): how collinear the MVs' set-point responses are. With one
  set-point step they are all filtered copies of it; reported
  always, failing only above ``max_vif``.

An MV passes when all hold; the thresholds are :class:`ExcitationOptions`
(``[analysis.excitation_checks.setpoint_energy]``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor import hookimpl
from monitor.plugin_options import PluginOptions, given_or_default, number, option
from monitor.types import ExcitationCheckSpec, ExcitationResult, MVExcitation
from monitor.window import Window
from plugins.setpoint_driven import N_TIME_CONSTANTS, project_on_setpoints

__all__ = ["ExcitationOptions", "SetpointEnergyCheck"]


@dataclass(frozen=True)
class ExcitationOptions(PluginOptions):
    """Options of ``setpoint_energy``.

    Attributes
    ----------
    min_ur_rms : float
        Least rms of an MV's set-point-driven component, MV units (m3/h or t/h).
    min_explained : float
        Least fraction of the MV's variance (about its mean) that ``u^r`` explains, in [0, 1].
    max_vif : float
        Largest variance inflation factor of ``u^r_i`` on the other MVs' ``u^r``.
    n_time_constants : int
        Size of the basis ``u^r`` is projected on (:mod:`plugins.setpoint_driven`).
    """

    plugin = "setpoint_energy"
    min_ur_rms: float = option(0.5, number(0.0))
    min_explained: float = option(0.2, number(0.0, 1.0))
    max_vif: float = option(1e6, number(0.0))
    n_time_constants: int = option(N_TIME_CONSTANTS, number(1, integer=True))


class SetpointEnergyCheck:
    """Per-MV excitation from the set-point-driven MV components (module docstring)."""

    name = "setpoint_energy"

    def __init__(self, options: ExcitationOptions | None = None) -> None:
        self.options = given_or_default(ExcitationOptions, options)

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> SetpointEnergyCheck:
        """The check with the options of its configuration table."""
        return cls(ExcitationOptions.parse(table))

    def check(self, window: Window) -> ExcitationResult:
        """Per-MV verdict and figures (module docstring) over ``window``."""
        o = self.options
        proj = project_on_setpoints(window, n_time_constants=o.n_time_constants)
        ur = proj.ur
        rms = np.sqrt(np.mean((ur - ur.mean(axis=0)) ** 2, axis=0))
        vifs = _variance_inflation(ur)
        per_mv = {}
        for i, mv in enumerate(window.model.mv_names):
            reasons = []
            if not proj.changed_setpoints:
                reasons.append("no set-point change in the window")
            if rms[i] < o.min_ur_rms:
                reasons.append(f"set-point-driven rms {rms[i]:.3g} < {o.min_ur_rms:.3g}")
            if proj.explained[i] < o.min_explained:
                reasons.append(
                    f"set-points explain {proj.explained[i]:.2f} < {o.min_explained:.2f}"
                )
            vif = vifs[i]
            if vif is not None and vif > o.max_vif:
                reasons.append(f"collinear with the other MVs (VIF {vif:.3g})")
            per_mv[mv] = MVExcitation(
                ok=not reasons,
                figures={
                    "setpoint_changes": float(len(proj.changed_setpoints)),
                    "ur_rms": float(rms[i]),
                    "explained": float(proj.explained[i]),
                    "vif": vifs[i],
                },
                reason="; ".join(reasons),
            )
        return ExcitationResult(check=self.name, per_mv=per_mv)


def _variance_inflation(x: np.ndarray) -> list[float | None]:
    """VIF of each column of ``x`` on the others (None when the column is constant)."""
    xc = x - x.mean(axis=0)
    out: list[float | None] = []
    for i in range(x.shape[1]):
        target = xc[:, i]
        ss = float(target @ target)
        if ss <= 0:
            out.append(None)
            continue
        others = np.delete(xc, i, axis=1)
        coef, *_ = np.linalg.lstsq(others, target, rcond=None)
        resid = target - others @ coef
        r2 = 1.0 - float(resid @ resid) / ss
        out.append(float(1.0 / max(1.0 - r2, 1e-300)))
    return out


@hookimpl
def mpm_register_excitation_checks(register: Any) -> None:
    """Register ``setpoint_energy``."""
    register(
        ExcitationCheckSpec(
            "setpoint_energy",
            SetpointEnergyCheck.from_config,
            "per-MV set-point-driven energy and collinearity",
        )
    )
