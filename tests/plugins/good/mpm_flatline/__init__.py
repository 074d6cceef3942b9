"""mpm-flatline: a tiny out-of-tree plugin, installed for the tests by a hand-made dist-info.

It shows what a third-party distribution needs and nothing more: an entry point in
group ``mpm_monitor`` (``../mpm_flatline-0.1.dist-info/entry_points.txt``) naming this
module, and ``@hookimpl`` registration functions. It registers:

* excitation check ``flatline_std``: an MV is informative when its standard deviation
  over the window exceeds ``min_std`` (MV units); a flat-lined MV is not;
* detector ``flatline``: each CV's residual is regressed by least squares on the
  model's element outputs of the informative MVs of that row. The coefficient of
  element ``ij`` is its relative gain error; it is flagged when it exceeds both
  ``threshold`` and twice its standard error. Elements of uninformative MVs get
  ``insufficient_excitation``.

Both follow the project's constructor convention (:mod:`monitor.plugin_options`): a
frozen options dataclass, ``Plugin(options)`` and ``Plugin.from_config(table)`` as the
registered factory, so unknown keys and bad values raise
:class:`~monitor.errors.ConfigError`, as a real plugin's should.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor import hookimpl
from monitor.plugin_options import PluginOptions, given_or_default, number, option
from monitor.types import (
    DetectionResult,
    DetectorSpec,
    ElementVerdict,
    ExcitationCheckSpec,
    ExcitationResult,
    MVExcitation,
)
from monitor.window import Window


@dataclass(frozen=True)
class StdCheckOptions(PluginOptions):
    plugin = "flatline_std"
    min_std: float = option(1e-3, number(0.0))


@dataclass(frozen=True)
class FlatlineOptions(PluginOptions):
    plugin = "flatline"
    threshold: float = option(0.2, number(0.0))


class StdCheck:
    """Excitation check ``flatline_std``."""

    name = "flatline_std"

    def __init__(self, options: StdCheckOptions | None = None) -> None:
        self.options = given_or_default(StdCheckOptions, options)
        self.min_std = self.options.min_std

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> StdCheck:
        return cls(StdCheckOptions.parse(table))

    def check(self, window: Window) -> ExcitationResult:
        std = window.du.std(axis=0)
        per_mv = {
            mv: MVExcitation(
                ok=bool(s > self.min_std),
                figures={"std": float(s)},
                reason="" if s > self.min_std else f"std {s:.3g} <= {self.min_std:.3g}",
            )
            for mv, s in zip(window.model.mv_names, std, strict=True)
        }
        return ExcitationResult(check=self.name, per_mv=per_mv)


class Flatline:
    """Detector ``flatline``: relative gain error of each element by least squares."""

    name = "flatline"

    def __init__(self, options: FlatlineOptions | None = None) -> None:
        self.options = given_or_default(FlatlineOptions, options)
        self.threshold = self.options.threshold

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> Flatline:
        return cls(FlatlineOptions.parse(table))

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        outputs, residuals = window.element_outputs, window.residuals
        mvs = window.model.mv_names
        informative = [j for j, mv in enumerate(mvs) if excitation.mv_ok(mv)]
        elements: dict[str, ElementVerdict] = {}
        for i in range(len(window.model.cv_names)):
            coef, se = _least_squares(outputs[:, i, informative], residuals[:, i])
            fitted = dict(zip(informative, zip(coef, se, strict=True), strict=True))
            for j in range(len(mvs)):
                name = f"g{i + 1}{j + 1}"
                if j not in fitted:
                    elements[name] = ElementVerdict(
                        "insufficient_excitation", None, None, self.threshold
                    )
                    continue
                score, bound = abs(float(fitted[j][0])), 2.0 * float(fitted[j][1])
                flagged = score > self.threshold and score > bound
                elements[name] = ElementVerdict(
                    "mismatch" if flagged else "ok", score, bound, self.threshold
                )
        return DetectionResult(
            detector=self.name,
            excitation=excitation,
            elements=elements,
            score_meaning="|relative gain error| of the element, least squares on the residual",
        )


def _least_squares(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of ``y ~ x`` and their standard errors (empty for no columns)."""
    n, k = x.shape
    if k == 0:
        return np.zeros(0), np.zeros(0)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    dof = max(n - k, 1)
    sigma2 = float(np.sum((y - x @ coef) ** 2)) / dof
    cov = sigma2 * np.linalg.pinv(x.T @ x)
    return coef, np.sqrt(np.clip(np.diag(cov), 0.0, None))


@hookimpl
def mpm_register_excitation_checks(register: Callable[[ExcitationCheckSpec], None]) -> None:
    register(
        ExcitationCheckSpec(
            "flatline_std",
            StdCheck.from_config,
            "test plugin: an MV is informative when its std exceeds min_std",
        )
    )


@hookimpl
def mpm_register_detectors(register: Callable[[DetectorSpec], None]) -> None:
    register(
        DetectorSpec(
            "flatline",
            Flatline.from_config,
            "test plugin: least-squares relative gain error per element",
        )
    )
